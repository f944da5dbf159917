"""Certification benchmark on CoGiRo steps like the paper's case 2 (prints figures; no asserts).

    python benchmarks/bench_certify.py [--n 20] [--jobs 2] [--fast-n 4096] [--fast-only]
    python benchmarks/bench_certify.py --main-job 256 [--jobs 2] [--records FILE.npz]

First, the two passes side by side on the same records: the fast float64 interval pass
(`certify.fast_pass`, whole batches) and the ball-arithmetic path (`certify.verify_step`),
first on real flagged steps of the main job as it certifies them, each with its jump of the
rest lengths (tests/data/certify_case2_main_job.npz, tiled to 1024 records for the fast
pass), then on the same study's steps without their jump (certify_case2_records.npz, tiled
to --fast-n) and on synthetic ones: time per step in one process and with --jobs worker
processes, the ratio, and whether the statuses agree.

--main-job S: the main job (configs/study_case2_quick.yaml) scaled down to S samples (3 s),
run with its streamed certification (every flagged step, beside the simulation, --jobs
workers) into a temporary folder (--keep DIR: into DIR/out, kept); prints the simulation's
time and the certification's (wall, after the simulation, summed per step), and the per-step
figures. --records FILE: the
fast pass alone on the records of a `RecordBatch.save` file (real flagged steps of such a run).

--floor S: what a certificate's primitives cost against what the simulation spends: the
main job at S samples run twice (the second timed: process CPU time per flagged step, the
budget a certification that finishes with the simulation may spend), then on the first 4096
of its flagged steps the CPU time per record of one interval evaluation of the residual and
its Jacobian over boxes (the core of every Krawczyk test of the fast pass), the same in
floats, and the fast pass itself; then the parts of a Krawczyk test at a point (no box: the
least that any test of this kind computes) and their sum.

--chunk-sizes 1024,4096 [--chunk-samples 256] [--chunk-records 12288]: every flagged step of
the main job at --chunk-samples samples (the engine's record sink, no certification), then
the fast pass on the first --chunk-records of them in chunks of each size (one process, CPU
time per step; `certify.CHUNK_SIZE` is the default), and whether the results agree. Run it
with OPENBLAS_NUM_THREADS=1 for a certification worker's figures (workers run with one).

Then (unless --fast-only) the ball-arithmetic path alone: median / p90 time per step without
and with events, the certified / refuted / undecided fractions on a set that includes
deliberately wrong records, and the largest time interval [t0, t0 + T] that the Kantorovich
test and the Krawczyk test each validate from the same start (T found by halving / doubling
dt; the paper halves dt until Kantorovich passes).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import resource
import tempfile
import time
from collections import Counter
from pathlib import Path

import flint
import mpmath
import numpy as np
from flint import arb

import certify
from cdpr_jax._xla_flags import cpu_model
from cdpr_jax.bench import positive_ints
from certify._actuator import l0_ball
from certify._float_fk import Robot, cogiro_record, solve_fk
from certify._intervals import ball, precision
from certify._kantorovich import kantorovich_test
from certify._krawczyk import verify_root
from certify._mpnewton import float_newton
from certify._system import System


def _records(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    plain = [cogiro_record(rng, step_index=i, sample_id=i)[0] for i in range(n)]
    events = []
    for k, kind in [(1, "taut->slack"), (6, "taut->slack"), (7, "taut->slack")] + [
        (1, "slack->taut"),
        (6, "slack->taut"),
    ]:
        rec, evs = cogiro_record(np.random.default_rng(5), event=kind, slack_cable=k)
        if len(evs) == 1 and evs[0][1] > 0:
            events.append(rec)
    wrong = []
    for i, rec in enumerate(plain[:4]):
        shift = np.array([0.0, 0.0, 1e-7 * (i + 1)])
        wrong.append(dataclasses.replace(rec, position_end=rec.position_end + shift))
    taut = plain[4].taut_end.copy()
    taut[2] = False
    wrong.append(dataclasses.replace(plain[4], taut_end=taut))
    for rec in events[:2]:  # a float engine that missed the event
        robot = Robot(rec.exit_points, rec.platform_points, rec.stiffness, rec.mass)
        p, r = solve_fk(
            robot, rec.l0_at(rec.dt), rec.taut_start, rec.position_start, rec.rotation_start
        )
        wrong.append(
            dataclasses.replace(rec, position_end=p, rotation_end=r, taut_end=rec.taut_start)
        )
    return plain, events, wrong


def _largest_dt(rec, test: str, max_doublings: int = 12) -> tuple[float, int]:
    """Largest T = dt * 2^k (k in [-12, max_doublings]) validated from the start; (T, k)."""
    sysm = System(rec, range(8))
    with precision(128):
        z0 = float_newton(sysm, rec.l0_at(0.0), sysm.start_point())
        x0 = [arb(float(x)) for x in z0]

        def ok(T: float) -> bool:
            if test == "kantorovich":
                return kantorovich_test(sysm, x0, l0_ball(rec, ball(0.0, T))).valid
            zm = float_newton(sysm, rec.l0_at(T / 2), z0)
            zt = float_newton(sysm, rec.l0_at(T), zm)
            spread = 1.5 * np.maximum(np.abs(zt - zm), np.abs(z0 - zm))
            res = verify_root(
                sysm, [arb(float(x)) for x in zm], zm, l0_ball(rec, ball(0.0, T)),
                rec.l0_at(T / 2), spread,
            )  # fmt: skip
            return res.success and all(b.contains(x) for b, x in zip(res.box, x0, strict=True))

        k = 0
        if ok(rec.dt):
            while k < max_doublings and ok(rec.dt * 2 ** (k + 1)):
                k += 1
        else:
            while k > -12 and not ok(rec.dt * 2 ** (k - 1)):
                k -= 1
            k -= 1
        return rec.dt * 2.0**k, k


REAL = Path(__file__).resolve().parents[1] / "tests" / "data" / "certify_case2_records.npz"
JUMPS = REAL.with_name("certify_case2_jumps.npz")
MAIN_JOB = REAL.with_name("certify_case2_main_job.npz")


def _best(fn, repeat: int = 3, clock=time.perf_counter) -> float:
    best = math.inf
    for _ in range(repeat):
        t = clock()
        fn()
        best = min(best, clock() - t)
    return best


def _side_by_side(name: str, batch, n_fast: int, n_arb: int, jobs: int, arb_rows=None) -> None:
    """The fast pass and the arb path on the same records (the fast pass on the batch tiled
    to n_fast records: the same steps repeated, the same work)."""
    reps = max(1, math.ceil(n_fast / len(batch)))
    big = certify.RecordBatch.concat([batch] * reps).take(slice(0, n_fast))
    fr = certify.fast_pass(batch)
    t_fast = _best(lambda: certify.fast_pass(big)) / len(big)
    cpu_fast = _best(lambda: certify.fast_pass(big), clock=time.process_time) / len(big)
    chunk = math.ceil(len(big) / jobs)
    certify.certify_batch(big, n_jobs=jobs, arb=False, chunk_size=chunk)  # start the workers
    t_fast_j = _best(
        lambda: certify.certify_batch(big, n_jobs=jobs, arb=False, chunk_size=chunk)
    ) / len(big)
    idx = list(range(min(n_arb, len(batch)))) if arb_rows is None else list(arb_rows)
    recs = [batch.record(i) for i in idx]
    opts = {"kantorovich": False, "time_budget": 60.0}
    t, c = time.perf_counter(), time.process_time()
    certs = [certify.verify_step(r, **opts) for r in recs]
    t_arb = (time.perf_counter() - t) / len(recs)
    cpu_arb = (time.process_time() - c) / len(recs)
    t = time.perf_counter()
    certify.verify_steps(recs, n_jobs=jobs, **opts)
    t_arb_j = (time.perf_counter() - t) / len(recs)
    fast_status = [certify.STATUS_NAMES[s] for s in fr.status[idx]]
    agree = sum(fr.decided[i] and fast_status[k] == certs[k].status for k, i in enumerate(idx))
    decided = int(fr.decided.sum())
    print(f"\n{name}: {len(batch)} records; fast pass decides {decided} "
          f"({Counter(certify.STATUS_NAMES[s] for s in fr.status[fr.decided])}), "
          f"hands {len(batch) - decided} to arb")  # fmt: skip
    print(f"  {'':28s} {'fast pass':>14s} {'arb path':>14s} {'ratio':>8s}")
    print(f"  {'per step, 1 process':28s} {t_fast * 1e6:11.1f} us {t_arb * 1e3:11.2f} ms "
          f"{t_arb / t_fast:8.0f}")  # fmt: skip
    print(f"  {'  its CPU time':28s} {cpu_fast * 1e6:11.1f} us {cpu_arb * 1e3:11.2f} ms "
          f"{cpu_arb / cpu_fast:8.0f}")  # fmt: skip
    print(f"  {f'per step, {jobs} processes':28s} {t_fast_j * 1e6:11.1f} us {t_arb_j * 1e3:11.2f}"
          f" ms {t_arb_j / t_fast_j:8.0f}")  # fmt: skip
    print(
        f"  (fast pass on {len(big)} records, chunks of {chunk}; arb on {len(recs)} of the "
        f"same records, Kantorovich figures off; statuses agree on {agree}/{len(recs)})"
    )


def _main_job_config(samples: int, folder: Path, certification: dict | None = None):
    """The main job's config (configs/study_case2_quick.yaml) at `samples` samples, written
    to `folder` and loaded (its robot is a shipped name: found from anywhere)."""
    import yaml

    from experiments import load_config
    from experiments._shipped import config_path

    raw = yaml.safe_load(config_path("study_case2_quick").read_text())
    raw["montecarlo"]["samples"] = samples
    if certification is not None:
        raw["certification"] = certification
    cfg = Path(folder) / "main_job.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    return load_config(cfg, workspace=False)


def _main_job(samples: int, jobs: int, keep: str | None = None) -> None:
    """The main job scaled down to `samples`, certification streamed; both times printed."""
    import json

    from cdpr_jax._xla_flags import use_host_devices
    from experiments._run import run_into, run_study
    from experiments.cli import _compilation_cache

    # as `cdpr-mc run` does: one XLA host device per core, the compilation cache
    use_host_devices()
    _compilation_cache()

    cert = {"enabled": True, "stream": True, "n_jobs": jobs}
    with tempfile.TemporaryDirectory() as tmp:
        if keep:
            tmp = keep
            Path(tmp).mkdir(parents=True, exist_ok=True)
        config = _main_job_config(samples, Path(tmp), cert)
        out = Path(tmp) / "out"
        t = time.perf_counter()
        run_into(out, lambda f: run_study(config, f, progress=False, status=print))
        total = time.perf_counter() - t
        man = json.loads((out / "manifest.json").read_text())
        cert = json.loads((out / "certification.json").read_text())
        if keep:
            print(f"  result folder kept: {out}")
    tm, fc = man["timings"], man["flag_counts"]
    sim = tm["run_s"] - tm["compile_s"]
    print(f"\n== main job scaled down: {samples} samples x 3 s, certification streamed ==")
    print(f"  flagged steps {fc['flagged_steps']}, verified {cert['verified']} "
          f"(all: {cert['all_verified']}): {cert['certified']} certified, {cert['refuted']} "
          f"refuted, {cert['undecided']} undecided; by method in certificates.parquet")  # fmt: skip
    print(f"  simulation (run less compilation) {sim:8.1f} s   (compilation {tm['compile_s']:.1f}"
          f" s, whole command {total:.1f} s)")  # fmt: skip
    per = 1e6 * cert["worker_seconds"] / max(1, cert["verified"])
    print(f"  certification wall {cert['seconds']:8.1f} s, of it after the simulation "
          f"{cert['seconds_after_simulation']:.1f} s; summed per step "
          f"{cert['worker_seconds']:.1f} s = {per:.0f} us per step "
          f"({cert['n_jobs']} workers)")  # fmt: skip


def _flagged_steps(samples: int, runs: int = 1):
    """Every flagged step of the main job scaled down to `samples` (3 s), as the engine's
    record sink hands them to certification: (RecordBatch, process CPU seconds of the last
    of `runs` runs; the first compiles). No certification is run."""
    from cdpr_jax._xla_flags import use_host_devices

    use_host_devices()  # before JAX is imported: one XLA host device per core, as cdpr-mc
    import jax

    from cdpr_jax import run_montecarlo
    from experiments._config import build

    with tempfile.TemporaryDirectory() as tmp:
        config = _main_job_config(samples, Path(tmp))
    mc = config.montecarlo
    study = build(config).study()
    for _ in range(runs):
        got: list = []
        c = time.process_time()
        run_montecarlo(
            study, samples, jax.random.key(mc.seed), chunk_steps=mc.chunk_steps,
            record_capacity=0, band_stride=mc.band_stride, progress=False,
            record_sink=got.append,
        )  # fmt: skip
        cpu = time.process_time() - c
    return certify.RecordBatch.concat(got), cpu


def _floor(samples: int, n_max: int = 4096, repeat: int = 5) -> None:
    """What a certificate's primitives cost against what the simulation spends per flagged
    step: the main job at `samples` samples (3 s) run twice in this process (the second run
    timed, compiled programs reused; process CPU time, the record sink included), then, on
    the first `n_max` of its flagged steps in one batch (the least user time of `repeat`
    calls, the system time beside it): one
    evaluation of the residual and of its Jacobian over interval boxes (the core of every
    Krawczyk test and slope enclosure of the fast pass), the same in floats, the residual
    alone over boxes, and the fast pass itself; then the parts of the cheapest test of this
    kind, a Krawczyk test at a point (no box: the least any such certificate computes,
    however it encloses the Jacobian over its box) and their sum."""
    from certify._fastiv import Iv, eye_minus_point_times, matmul_enclose
    from certify._fastsys import make_consts, pose_point, residual, residual_jacobian

    everything, cpu = _flagged_steps(samples, runs=2)  # the second run timed
    n_flagged = len(everything)
    b = everything.take(slice(0, min(n_flagged, n_max)))
    n = len(b)
    cons = make_consts(b.exit_points, b.platform_points, b.centre_of_mass, b.mass, b.gravity,
                       b.stiffness, b.rotation_start)  # fmt: skip
    z = pose_point(cons, b.position_end, b.rotation_end, b.taut_end)
    rad = 1e-9 * np.maximum(1.0, np.abs(z))  # the width does not change the work
    zb, l0b = Iv(z - rad, z + rad), Iv(b.l0_start - 1e-12, b.l0_start + 1e-12)
    taut = b.taut_end
    certify.fast_pass(b.take(slice(0, 64)))  # imports, allocator
    prims = [
        ("residual and Jacobian over interval boxes",
         lambda: residual_jacobian(cons, zb, l0b, taut)),
        ("residual over interval boxes", lambda: residual(cons, zb, l0b, taut)),
        ("residual and Jacobian in floats", lambda: residual_jacobian(cons, z, b.l0_start, taut)),
        ("the fast pass (whole certificates)", lambda: certify.fast_pass(b)),
    ]  # fmt: skip
    # A Krawczyk test at the point z: F(z) enclosed, J(z) in floats, Y ~ J(z)^-1, then
    # I - Y J(z) and Y F(z) enclosed (BLAS with the a-priori bound).
    f_z, jac_z = residual_jacobian(cons, z, b.l0_start, taut)
    y = np.linalg.inv(jac_z)
    zp, l0p = Iv(z), Iv(b.l0_start)
    point = [
        ("the residual at the point, enclosed", lambda: residual(cons, zp, l0p, taut)),
        prims[2],  # the residual and Jacobian in floats
        ("an approximate inverse Y (LAPACK, n x n)", lambda: np.linalg.inv(jac_z)),
        ("I - Y J and Y F enclosed",
         lambda: (eye_minus_point_times(y, Iv(jac_z)), matmul_enclose(y, f_z[..., None]))),
    ]  # fmt: skip
    budget = 1e6 * cpu / n_flagged
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"\n== certification's floor: the main job at {samples} samples x 3 s, "
          f"OPENBLAS_NUM_THREADS={blas} ==")  # fmt: skip
    print(f"  simulation (second run, CPU time of this process): {cpu:.1f} s for "
          f"{n_flagged} flagged steps = {budget:.1f} us of CPU per flagged step "
          "(what certification may spend to finish with it)")  # fmt: skip
    print(f"  on {n} of those steps, one batch, per record (the call with the least user time "
          f"of {repeat}; the system time is the allocator's page faults, which vary with the "
          "state of the heap):")  # fmt: skip

    def show(name, fn) -> float:
        fn()
        best = (math.inf, math.inf)
        for _ in range(repeat):
            r0 = resource.getrusage(resource.RUSAGE_SELF)
            fn()
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            best = min(best, (r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime))
        user, system = (1e6 * x / n for x in best)
        print(f"    {name:42s} user {user:7.1f} us ({user / budget:5.2f} x the budget), "
              f"system {system:5.1f} us")  # fmt: skip
        return user

    for name, fn in prims:
        show(name, fn)
    print("  a Krawczyk test at a point (no box), its parts:")
    total = sum(show(name, fn) for name, fn in point)
    print(f"    {'together':42s} user {total:7.1f} us ({total / budget:5.2f} x the budget)")


def _chunk_sizes(samples: int, sizes: list[int], n_max: int) -> None:
    """The fast pass on the main job's real flagged steps in chunks of each size (one
    process, CPU time per step), and whether the results are the same for every size."""
    everything, _ = _flagged_steps(samples)
    n = min(len(everything), n_max)
    batch = everything.take(slice(0, n))
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"\n== fast pass by chunk size: the first {n} of {len(everything)} flagged steps of "
          f"the main job at {samples} samples x 3 s, one process, OPENBLAS_NUM_THREADS={blas} "
          "(a worker runs with 1) ==")  # fmt: skip
    certify.fast_pass(batch.take(slice(0, 64)))  # imports, allocator
    ref = None
    for size in sizes:
        c = time.process_time()
        parts = [certify.fast_pass(ch) for ch in batch.chunks(size, balanced=True)]
        cpu = time.process_time() - c
        status = np.concatenate([p.status for p in parts])
        boxes = np.concatenate([p.pose_lower for p in parts])
        same = ref is None or (
            np.array_equal(status, ref[0]) and np.array_equal(boxes, ref[1], equal_nan=True)
        )
        if ref is None:
            ref = (status, boxes)
        counts = Counter(certify.STATUS_NAMES[s] for s in status)
        print(f"  chunks of at most {size:6d}: {1e6 * cpu / n:6.0f} us per step (CPU), "
              f"{dict(counts)}, same results as the first size: {same}")  # fmt: skip


def _monotone(samples: int, n_max: int, rounds: int = 2) -> None:
    """The fast pass on the main job's real flagged steps with and without the jump's
    monotone fallback (in turn, chunks of CHUNK_SIZE, one process, CPU time), and the two
    proofs of the jump alone on the first 4096 of them."""
    from certify import _fast, _fastmono
    from certify._fastpaths import JumpPathV
    from certify._fastsys import make_consts, pose_point

    everything, _ = _flagged_steps(samples)
    batch = everything.take(slice(0, min(len(everything), n_max)))
    n = len(batch)
    print(f"\n== the jump's monotone fallback: {n} flagged steps of the main job at {samples} "
          "samples x 3 s, one process ==")  # fmt: skip
    certify.fast_pass(batch.take(slice(0, 64)))  # imports, allocator
    first_pass = _fast._fast_pass
    for rnd in range(rounds):
        for mono in (True, False):
            calls: list[tuple[bool, int, int]] = []  # (first run, records, left by it)

            def counting(b, tol, opts, calls=calls):
                out = first_pass(b, tol, opts)
                first = opts["max_contraction"] == _fast.DEFAULT_FAST["max_contraction"]
                calls.append((first, len(b), int(np.sum(~out.decided))))
                return out

            _fast._fast_pass = counting
            try:
                c = time.process_time()
                parts = [
                    certify.fast_pass(ch, monotone_jumps=mono)
                    for ch in batch.chunks(certify.CHUNK_SIZE, balanced=True)
                ]
                cpu = time.process_time() - c
            finally:
                _fast._fast_pass = first_pass
            status = np.concatenate([p.status for p in parts])
            handed = int(np.sum(~np.concatenate([p.decided for p in parts])))
            by_mono = int(np.sum(np.concatenate([p.jump_monotone for p in parts])))
            left = sum(k for first, _, k in calls if first)
            retried = sum(r for first, r, _ in calls if not first)
            print(f"  round {rnd + 1}, monotone_jumps={mono!s:5}: {1e6 * cpu / n:5.0f} us per "
                  f"step (CPU); left by the first run {left}, records run again {retried}; "
                  f"to the arb path {handed}; jumps proven by monotonicity {by_mono}; "
                  f"{dict(Counter(certify.STATUS_NAMES[x] for x in status))}")  # fmt: skip
    jr = np.flatnonzero(batch.has_jump)[:4096]
    b = batch.take(jr)
    cons = make_consts(b.exit_points, b.platform_points, b.centre_of_mass, b.mass, b.gravity,
                       b.stiffness, b.rotation_start)  # fmt: skip
    path = JumpPathV(b.l0_before, b.l0_start)
    guess = pose_point(cons, b.position_before, b.rotation_before, b.taut_before)
    c = time.process_time()
    fj = _fast._follow(cons, path, b.taut_before, guess, None, dict(_fast.DEFAULT_FAST))
    t_cover = time.process_time() - c
    c = time.process_time()
    mono = _fastmono.prove_jumps(cons, path, guess[:, :6], b.taut_before)
    t_mono = time.process_time() - c
    both = fj.ok & mono.ok
    same = np.array_equal(fj.taut_end[both], mono.taut_end[both])
    print(f"  the jumps alone ({len(jr)}): the event-locating cover proves {int(fj.ok.sum())} "
          f"({1e6 * t_cover / len(jr):.0f} us each, before retries), monotonicity "
          f"{int(mono.ok.sum())} ({1e6 * t_mono / len(jr):.0f} us each, "
          f"{mono.pieces.mean():.1f} pieces); the same configuration after the jump where "
          f"both prove it: {same}")  # fmt: skip


def _records_file(path: str, jobs: int) -> None:
    batch = certify.RecordBatch.load(path)
    fr = certify.fast_pass(batch.take(slice(0, 16)))
    t, c = time.perf_counter(), time.process_time()
    fr = certify.fast_pass(batch)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    chunk = math.ceil(len(batch) / jobs)
    t = time.perf_counter()
    certify.certify_batch(batch, n_jobs=jobs, arb=False, chunk_size=chunk)
    par = time.perf_counter() - t
    print(f"\n{path}: {len(batch)} records (jumps: {int(batch.has_jump.sum())}); fast pass "
          f"decides {int(fr.decided.sum())} "
          f"({Counter(certify.STATUS_NAMES[s] for s in fr.status[fr.decided])})")  # fmt: skip
    n = len(batch)
    print(f"  per step: 1 process {1e6 * wall / n:.0f} us (CPU {1e6 * cpu / n:.0f} us); "
          f"{jobs} processes {1e6 * par / n:.0f} us (worker start included)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fast-n", type=int, default=4096)
    ap.add_argument("--fast-only", action="store_true")
    ap.add_argument("--main-job", type=int, default=0, metavar="SAMPLES")
    ap.add_argument("--records", default=None, metavar="FILE.npz")
    ap.add_argument("--keep", default=None, metavar="DIR", help="--main-job: keep its folder")
    ap.add_argument("--chunk-sizes", type=positive_ints, default=None, metavar="N,N,...")
    ap.add_argument("--chunk-samples", type=int, default=256, metavar="SAMPLES")
    ap.add_argument("--chunk-records", type=int, default=12288, metavar="N")
    ap.add_argument(
        "--monotone",
        type=int,
        default=0,
        metavar="SAMPLES",
        help="the jump's monotone fallback on the main job's steps at SAMPLES",
    )
    ap.add_argument(
        "--floor",
        type=int,
        default=0,
        metavar="SAMPLES",
        help="a certificate's primitives against the simulation's CPU per flagged step",
    )
    args = ap.parse_args()
    print(
        f"certify benchmark: python {platform.python_version()}, python-flint {flint.__version__},"
        f" mpmath {mpmath.__version__}, numpy {np.__version__}, {cpu_model()},"
        f" {os.cpu_count()} CPUs (load average {os.getloadavg()[0]:.1f})"
    )
    if args.chunk_sizes:
        _chunk_sizes(args.chunk_samples, args.chunk_sizes, args.chunk_records)
        return
    if args.records:
        _records_file(args.records, args.jobs)
        return
    if args.monotone:
        _monotone(args.monotone, args.chunk_records)
        return
    if args.floor:
        _floor(args.floor, min(args.chunk_records, 4096))
        return
    if args.main_job:
        _main_job(args.main_job, args.jobs, args.keep)
        return
    plain, events, wrong = _records(args.n)
    print("\n== fast pass vs arb path, same records ==")
    if MAIN_JOB.exists():
        _side_by_side(
            "the main job's flagged steps as it certifies them (case 2, each with its real "
            "jump of the rest lengths at the measurement, continuation certified)",
            certify.RecordBatch.load(MAIN_JOB), min(args.fast_n, 1024), 4, args.jobs,
        )  # fmt: skip
    if REAL.exists():
        _side_by_side(
            "main job's flagged steps, their period alone (stored without their jump)",
            certify.RecordBatch.load(REAL), args.fast_n, 20, args.jobs,
        )  # fmt: skip
    _side_by_side(
        "synthetic CoGiRo steps without event",
        certify.RecordBatch.from_records(plain), args.fast_n, args.n, args.jobs,
    )  # fmt: skip
    if JUMPS.exists():
        jumps = certify.RecordBatch.load(JUMPS)
        _side_by_side(
            "the same steps with their jump (~1 mm, continuation certified; most with "
            "configuration changes on the way)",
            jumps, min(args.fast_n, 1024), 4, args.jobs, arb_rows=range(4),
        )  # fmt: skip
    if args.fast_only:
        return
    certify.verify_step(plain[0])  # warm imports / caches

    def timed(recs, **opts):
        out = []
        for r in recs:
            t = time.perf_counter()
            c = certify.verify_step(r, **opts)
            out.append((c, time.perf_counter() - t))
        return out

    res_plain = timed(plain, kantorovich=False)
    res_plain_k = timed(plain, kantorovich=True)
    res_events = timed(events, kantorovich=False)
    res_wrong = timed(wrong, kantorovich=False)

    def stats(rs):
        ts = np.array([t for _, t in rs])
        return f"median {1e3 * np.median(ts):7.1f} ms   p90 {1e3 * np.quantile(ts, 0.9):7.1f} ms"

    print(f"\nsteps without event ({len(plain)}), Krawczyk only:      {stats(res_plain)}")
    print(f"steps without event, + Kantorovich figures:  {stats(res_plain_k)}")
    print(f"steps with an event ({len(events)}), event search:      {stats(res_events)}")
    print(f"deliberately wrong records ({len(wrong)}):            {stats(res_wrong)}")

    everything = res_plain + res_events + res_wrong
    counts = Counter(c.status for c, _ in everything)
    total = len(everything)
    print(f"\nstatus over {total} records ({len(wrong)} deliberately wrong):")
    for s in (certify.CERTIFIED, certify.REFUTED, certify.UNDECIDED):
        print(f"  {s:10s} {counts[s]:3d}  ({counts[s] / total:5.1%})")
    wrong_ok = sum(c.status == certify.REFUTED for c, _ in res_wrong)
    good_ok = sum(c.status == certify.CERTIFIED for c, _ in res_plain + res_events)
    print(f"  wrong records refuted: {wrong_ok}/{len(wrong)};  correct records certified: "
          f"{good_ok}/{len(plain) + len(events)}")  # fmt: skip
    for c, _ in res_wrong:
        print(f"    refuted? {c.status:9s} gap {c.gap:9.3g}  {c.reason}")
    widths = [np.max(c.pose_upper - c.pose_lower) for c, _ in res_plain if c.pose_upper is not None]
    gaps = [c.gap for c, _ in res_plain]
    print(f"  end-pose enclosure width (max comp.): median {np.median(widths):.2g}; "
          f"float gap median {np.median(gaps):.2g}")  # fmt: skip
    ev_w = [e.t_hi - e.t_lo for c, _ in res_events for e in c.events]
    if ev_w:
        print(f"  event time enclosure width: median {np.median(ev_w):.2g} s")

    print("\nKantorovich vs Krawczyk on the same steps (dt = 1 ms; in-step figures):")
    hk = [c.kantorovich["halvings"] for c, _ in res_plain_k]
    prod = [c.kantorovich["product"] for c, _ in res_plain_k]
    hw = [c.krawczyk["halvings"] for c, _ in res_plain_k]
    print(f"  halvings needed: Kantorovich {Counter(hk)}  Krawczyk {Counter(hw)}")
    print(f"  Kantorovich product 2nA0B0C at the dt used: median {np.median(prod):.3g}")
    ks, ws = [], []
    for rec in plain[: min(8, len(plain))]:
        ks.append(_largest_dt(rec, "kantorovich")[0])
        ws.append(_largest_dt(rec, "krawczyk")[0])
    cap = plain[0].dt * 4096
    print(f"  largest interval validated from t0: Kantorovich median {np.median(ks) * 1e3:.3g} ms,"
          f" Krawczyk median {np.median(ws) * 1e3:.3g} ms (capped at {cap:.3g} s)")  # fmt: skip
    print(f"  ratio Krawczyk / Kantorovich: {np.median(np.array(ws) / np.array(ks)):.3g}")

    if args.jobs > 1:
        batch = plain + events + wrong
        t = time.perf_counter()
        par = certify.verify_steps(batch, n_jobs=args.jobs, kantorovich=False)
        t_par = time.perf_counter() - t
        same = [c.status for c in par] == [c.status for c, _ in everything]
        print(f"\nbatch of {len(batch)} with n_jobs={args.jobs} (loky): {t_par:.2f} s wall,"
              f" statuses identical to serial: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
