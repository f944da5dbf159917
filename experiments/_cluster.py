"""Dask clusters for sweeps and certification (``--cluster SPEC``, docs/scaling.md).

SPEC is one of:

* ``local:N``: a `distributed.LocalCluster` of N worker processes of one thread each on
  this machine (each worker process has a nanny, which restarts it if it dies);
* a scheduler address (``tcp://host:8786``, any ``scheme://``): a running Dask cluster;
* a name: the section ``clusters: {NAME: {...}}`` of the study config (`ClusterConfig`),
  a batch-system cluster built with dask-jobqueue (SLURM, PBS, LSF).

Without ``--cluster`` everything runs in the calling process, as before. Every worker runs
`JaxWorkerSetup` once when it starts (and again when its nanny restarts it): float64, the
XLA flags and the persistent compilation cache of the calling process (a local cluster) or
of the worker's own machine, and JAX imported, so that the first point a worker runs pays
the compilation of its programs and nothing else.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable, Iterator
from typing import Any

from distributed import WorkerPlugin

__all__ = [
    "ClusterSpecError",
    "parse_cluster",
    "open_cluster",
    "JaxWorkerSetup",
    "certify_on_cluster",
    "ClientExecutor",
    "check_submit_command",
    "n_workers",
    "n_threads",
]


class ClusterSpecError(ValueError):
    """A --cluster value that names no cluster (the message says what is accepted)."""


def parse_cluster(spec: str, clusters: dict[str, Any] | None = None) -> tuple[str, Any]:
    """(kind, value) of a --cluster SPEC, checked before any work: ("local", N),
    ("address", "tcp://..."), ("jobqueue", (name, ClusterConfig)).

    Raises:
        ClusterSpecError: a malformed ``local:N``, or a name that is not a section of the
            config's ``clusters`` (the known names are listed)."""
    spec = spec.strip()
    if spec.startswith("local:") or spec == "local":
        n = spec.partition(":")[2]
        if not n.isdigit() or int(n) < 1:
            raise ClusterSpecError(
                f"--cluster: local:N needs a number of workers N >= 1, got {spec!r}"
            )
        return "local", int(n)
    if re.match(r"^[a-z][a-z0-9+.-]*://", spec):
        return "address", spec
    clusters = clusters or {}
    if spec in clusters:
        return "jobqueue", (spec, clusters[spec])
    known = ", ".join(sorted(clusters)) or "none in this config"
    raise ClusterSpecError(
        f"--cluster: {spec!r} is not local:N, a scheduler address (tcp://host:port) or a "
        f"section of the config's clusters: ({known})"
    )


class JaxWorkerSetup(WorkerPlugin):
    """A Dask worker plugin: before the worker runs anything, the XLA flags and the JAX
    compilation cache are set, float64 is enabled and JAX (with cdpr_jax) is imported.

    xla_flags: XLA_FLAGS for the worker (None: the worker's own, with one XLA host device
    per core as `cdpr-mc` sets them); cache_dir: the persistent compilation cache
    (None: the worker's own ``JAX_COMPILATION_CACHE_DIR``, if any)."""

    name = "cdpr-jax-setup"
    idempotent = True

    def __init__(self, xla_flags: str | None = None, cache_dir: str | None = None):
        self.xla_flags = xla_flags
        self.cache_dir = cache_dir

    def setup(self, worker=None) -> None:
        import time

        t0 = time.perf_counter()
        from cdpr_jax._xla_flags import disable_ynn_fusions, xla_flags_were_read

        if not xla_flags_were_read():  # XLA_FLAGS counts only before JAX computes
            if self.xla_flags is not None:
                os.environ["XLA_FLAGS"] = self.xla_flags
                # the calling process's flags may lack this one (it had not imported
                # cdpr_jax), and this worker's `import cdpr_jax` may have run before they
                # replaced its own: the worker's programs are those of `cdpr-mc` all the same
                disable_ynn_fusions()
            else:
                from .cli import _cpu_flags

                _cpu_flags()
            if self.cache_dir is not None:
                os.environ["JAX_COMPILATION_CACHE_DIR"] = self.cache_dir
        import jax

        jax.config.update("jax_enable_x64", True)
        folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
        if folder:
            jax.config.update("jax_compilation_cache_dir", folder)
        import cdpr_jax  # noqa: F401  (its import sets float64 as well)

        jax.devices()  # the backend starts here, not in the first point
        self.seconds = time.perf_counter() - t0

    def teardown(self, worker=None) -> None:
        pass


# the command each batch system submits jobs with
SUBMIT_COMMANDS = {"slurm": "sbatch", "pbs": "qsub", "lsf": "bsub"}


def check_submit_command(name: str, cfg) -> None:
    """Raise `ClusterSpecError` if the batch system of section ``name`` cannot be reached
    from here: its submit command (sbatch, qsub, bsub) is not on PATH."""
    import shutil

    command = SUBMIT_COMMANDS[cfg.kind]
    if shutil.which(command) is None:
        raise ClusterSpecError(
            f"--cluster {name}: clusters.{name}.kind is {cfg.kind}, but its submit command "
            f"{command!r} is not on PATH: run from a {cfg.kind} login node, or use "
            "--cluster local:N or a scheduler address"
        )


def _lsf_walltime(walltime: str) -> str:
    """HH:MM:SS as LSF's ``bsub -W`` takes it: [hours:]minutes (seconds rounded up to a
    minute); other forms are passed as written."""
    parts = walltime.split(":")
    if len(parts) != 3:
        return walltime
    hours, minutes, seconds = (int(p) for p in parts)
    minutes += hours * 60 + (seconds > 0)
    return f"{minutes // 60:02d}:{minutes % 60:02d}"


def _jobqueue_cluster(name: str, cfg, *, submit: bool = True) -> Any:
    """The dask-jobqueue cluster of the config section ``name`` (`ClusterConfig`); with
    ``submit``, its ``jobs`` jobs are asked for (the batch system's submit command must be on
    PATH: checked first, so that a machine without it fails at once, not after a wait for
    workers). ``submit=False`` builds the cluster only (its ``job_script()`` is what would be
    submitted)."""
    try:
        import dask_jobqueue
    except ImportError:  # pragma: no cover - a declared dependency
        raise ClusterSpecError(
            f"--cluster {name}: needs dask-jobqueue (pip install dask-jobqueue)"
        ) from None
    if submit:
        check_submit_command(name, cfg)
    local = _here_has_interface(cfg.interface)
    if submit and not local:
        raise ClusterSpecError(
            f"--cluster {name}: clusters.{name}.interface is {cfg.interface!r}, which this "
            f"machine does not have ({', '.join(_interfaces())}); dask-jobqueue starts the "
            "scheduler here on that interface for the workers to reach: name one both have"
        )
    cls = {
        "slurm": dask_jobqueue.SLURMCluster,
        "pbs": dask_jobqueue.PBSCluster,
        "lsf": dask_jobqueue.LSFCluster,
    }[cfg.kind]
    kw: dict[str, Any] = {
        "cores": cfg.cores,
        "memory": cfg.memory,
        "processes": cfg.processes,
        "walltime": _lsf_walltime(cfg.walltime) if cfg.kind == "lsf" else cfg.walltime,
        "job_extra_directives": list(cfg.job_extra_directives),
        "job_script_prologue": list(cfg.job_script_prologue),
        # one thread per worker process: JAX uses the cores of its process itself
        "worker_extra_args": ["--nthreads", "1"],
    }
    for field in ("queue", "account", "local_directory", "interface"):
        value = getattr(cfg, field)
        if value is not None:
            # LSF names the account a project (bsub -P)
            kw["project" if (field, cfg.kind) == ("account", "lsf") else field] = value
    if not local:
        # only reading the job script: the scheduler on this machine's default interface,
        # the workers' command still names theirs
        kw["scheduler_options"] = {"interface": None}
    cluster = cls(**kw)
    if submit:
        cluster.scale(jobs=cfg.jobs)
    return cluster


def _interfaces() -> list[str]:
    """The network interfaces of this machine (psutil, a dependency of distributed)."""
    import psutil

    return sorted(psutil.net_if_addrs())


def _here_has_interface(interface: str | None) -> bool:
    return interface is None or interface in _interfaces()


@contextlib.contextmanager
def open_cluster(
    spec: str,
    clusters: dict[str, Any] | None = None,
    *,
    echo: Callable[[str], None] | None = None,
    timeout_s: float = 600.0,
    connect_timeout_s: float = 30.0,
    cache_dir: str | None = None,
    jax_workers: bool = True,
) -> Iterator[Any]:
    """A `distributed.Client` on the cluster of SPEC (see the module doc) with
    `JaxWorkerSetup` registered (``jax_workers``; certification alone needs no JAX on the
    workers); the cluster this made is closed on exit (its workers stopped), a cluster given
    by address is left running. A scheduler address must answer within
    ``connect_timeout_s`` (ConnectionError naming it); then waits for the first worker (at
    most ``timeout_s``). ``local:N`` has at most one worker per CPU core (more only compete
    for the cores; said by ``echo``). ``cache_dir``: the workers' persistent compilation
    cache (default: that of this process for a local cluster, the workers' own
    otherwise)."""
    from distributed import Client, LocalCluster

    kind, value = parse_cluster(spec, clusters)
    echo = echo or (lambda s: None)
    cluster = None
    if kind == "local":
        cpus = os.cpu_count() or 1
        if value > cpus:
            echo(
                f"--cluster local:{value}: more workers than the {cpus} CPU cores of this "
                f"machine; {cpus} are started"
            )
            value = cpus
        cluster = LocalCluster(
            n_workers=value,
            threads_per_worker=1,
            processes=True,
            # a free port: never a clash with another cluster's (the default 8787)
            dashboard_address=":0",
        )
        # local workers run this process's flags: the same devices, so the same programs
        # and bit-identical results
        plugin = JaxWorkerSetup(
            os.environ.get("XLA_FLAGS", ""),
            cache_dir or os.environ.get("JAX_COMPILATION_CACHE_DIR"),
        )
        client = Client(cluster)
        echo(f"started a local Dask cluster of {value} worker process(es)")
    elif kind == "address":
        echo(f"connecting to the Dask scheduler at {value} (up to {connect_timeout_s:g} s) ...")
        try:
            client = Client(value, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(
                f"--cluster {value}: no Dask scheduler answered within {connect_timeout_s:g} s "
                f"({type(exc).__name__}: {exc}); is it running, and is the address right?"
            ) from None
        plugin = JaxWorkerSetup(cache_dir=cache_dir)
        echo(f"connected to the Dask scheduler at {value}")
    else:
        name, cfg = value
        cluster = _jobqueue_cluster(name, cfg)
        client = Client(cluster)
        plugin = JaxWorkerSetup(cache_dir=cache_dir)
        echo(f"asked {cfg.kind} for {cfg.jobs} job(s) of {cfg.processes} worker(s) ({name})")
    try:
        if jax_workers:
            client.register_plugin(plugin)
        client.wait_for_workers(1, timeout=timeout_s)
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def n_workers(client) -> int:
    """The workers the scheduler knows now (at least 1)."""
    return max(1, len(client.scheduler_info(n_workers=-1).get("workers", {})))


def n_threads(client) -> int:
    """The tasks the cluster runs at once now: its workers' threads (at least 1)."""
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


class ClientExecutor:
    """A Dask client as the executor of a `certify.StreamCertifier`: the flagged steps of a
    run certified as futures on the cluster's workers while the simulation goes on (the
    client stays the caller's)."""

    def __init__(self, client):
        self.client = client

    def submit(self, fn, *args):
        # pure=False: no hashing of the records, each chunk its own task
        return self.client.submit(fn, *args, pure=False)

    def workers(self) -> int:
        return n_threads(self.client)


def _certify_chunk(chunk, opts):
    import certify

    return certify.certify_chunk(chunk, **opts)


def certify_on_cluster(client, batch, opts: dict[str, Any], *, chunk_size: int | None = None):
    """`certify.certify_batch` of the `certify.RecordBatch` ``batch`` (the fast pass, the
    ball-arithmetic path for what it leaves) as futures over chunks of ``chunk_size``
    consecutive records (at most; default `certify.CHUNK_SIZE`; as few chunks as that allows,
    of equal sizes, and at least one per worker): the same `certify.BatchResult`, in record
    order, as in one process (except the per-record times). ``opts``:
    `certify.certify_chunk` options."""
    import certify

    size = certify.CHUNK_SIZE if chunk_size is None else chunk_size
    chunks = batch.tasks(size, n_workers(client))
    if not chunks:
        return certify.certify_chunk(batch, **opts)
    futures = [client.submit(_certify_chunk, c, opts, pure=False) for c in chunks]
    return certify.BatchResult.concat(client.gather(futures))
