"""The golden run: a fixed-seed study of the main job's reading whose stored results must not
change when the code is reorganised.

`tests/data/golden/config.yaml` (case 2, errors in cm drawn fresh at every measurement, 8
samples x 0.2 s, every flagged step certified) is run through the CLI; its per_sample table, its
bands and its certification counts are compared with those stored beside the config.

Integer, boolean and text columns and the counts must be equal; a new metric may add
columns. Floating-point columns must agree to 1e-12 relative. On one machine the results are
bit-identical from run to run, but XLA compiles for the host CPU, and another vector
instruction set changes the last bits, which the 200 periods of solves carry on: on an
AVX-512 machine the run differs from the stored one (made with AVX2 code) by up to 1.2e-11
relative in per_sample and 2.4e-11 in a band quantile, and the same machine with XLA held to
AVX2 (`--xla_cpu_max_isa=AVX2`) reproduces the stored results bit for bit. So the run is made
in a process of its own, with XLA held to AVX2 on every x86-64 machine that has it (the
stored results then hold to the last bit wherever the suite runs); elsewhere (another
architecture, an x86-64 CPU without AVX2, or XLA_FLAGS that name an instruction set of their
own) the floats are compared to 1e-9 relative instead, 40 times that measured spread between
instruction sets and still far below any physical difference (the figures are millimetres
and newtons).

Regenerate the stored results only for an intended change of results, and say so in the
commit: `python -m tests.test_golden` (in the same kind of process: AVX2 where it can).
`python -m tests.test_golden --run DIR` makes the run into DIR in this process, as the test's
process does.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
CONFIG = GOLDEN / "config.yaml"
# what a run's certification.json holds that does not depend on the machine's speed
COUNTS = ("flagged_steps", "verified", "certified", "refuted", "undecided", "by_flag")
# the instruction set the stored results were computed with (x86-64)
ISA = "AVX2"
RTOL = 1e-12  # the run compiled for ISA
RTOL_OTHER_ISA = 1e-9  # elsewhere (module docstring)


def pinned_isa() -> str | None:
    """ISA where XLA can be held to it on this machine (x86-64 with AVX2 and FMA), else None."""
    from cdpr_jax._xla_flags import cpuinfo_lines  # imports no JAX

    lines = cpuinfo_lines("flags")
    if platform.machine().lower() not in ("x86_64", "amd64") or not lines:
        return None
    return ISA if {"avx2", "fma"} <= set(lines[0].partition(":")[2].split()) else None


def _run_env() -> dict[str, str]:
    """The golden process's environment: this one's (XLA's flags, certify's time budget),
    XLA held to ISA where it can be, and this process's compilation cache folder if any."""
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "")
    if pinned_isa() and "--xla_cpu_max_isa" not in flags:
        flags = f"{flags} --xla_cpu_max_isa={ISA}".strip()
    env["XLA_FLAGS"] = flags
    if "jax" in sys.modules:
        import jax

        folder = jax.config.jax_compilation_cache_dir
        if folder and "JAX_COMPILATION_CACHE_DIR" not in env:
            env["JAX_COMPILATION_CACHE_DIR"] = str(folder)
            env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    return env


def _run_here(out: Path) -> None:
    """The golden config run through the CLI into `out` (which must not exist), in this
    process."""
    from typer.testing import CliRunner

    from experiments.cli import app

    result = CliRunner().invoke(app, ["run", str(CONFIG), "--out", str(out), "--no-progress"])
    if result.exit_code != 0:
        raise RuntimeError(result.output)


def run_golden(out: Path) -> dict:
    """Run the golden config into `out` (which must not exist) in a process of its own
    (`_run_env`); return its comparable parts."""
    import experiments

    done = subprocess.run(
        [sys.executable, "-m", "tests.test_golden", "--run", str(out)],
        cwd=REPO,
        env=_run_env(),
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the golden run failed:\n{done.stdout}\n{done.stderr}")
    res = experiments.load(out)
    cert = res.certification
    return {
        "per_sample": res["per_sample"],
        "bands": res["bands"],
        "certification": {k: cert[k] for k in COUNTS},
    }


def _assert_frames_match(got: pd.DataFrame, want: pd.DataFrame, name: str, rtol: float) -> None:
    # a new metric may add columns; every stored one must be there, with the same values
    missing = set(want.columns) - set(got.columns)
    assert not missing, f"{name}: columns gone: {sorted(missing)}"
    assert len(got) == len(want), name
    for col in want.columns:
        g, w = got[col].to_numpy(), want[col].to_numpy()
        if w.dtype.kind in "fc":
            np.testing.assert_allclose(g, w, rtol=rtol, atol=0, err_msg=f"{name}.{col}")
        else:
            assert (g == w).all(), f"{name}.{col}"


def held_to_isa(env: dict[str, str]) -> bool:
    """Whether the golden process of `env` compiles for ISA (an ISA of the caller's own
    choice in XLA_FLAGS is left alone: then the floats are compared to RTOL_OTHER_ISA)."""
    return f"--xla_cpu_max_isa={ISA}" in env.get("XLA_FLAGS", "").split()


def test_golden_run_is_unchanged(tmp_path):
    got = run_golden(tmp_path / "golden")
    rtol = RTOL if held_to_isa(_run_env()) else RTOL_OTHER_ISA
    for name in ("per_sample", "bands"):
        _assert_frames_match(got[name], pd.read_parquet(GOLDEN / f"{name}.parquet"), name, rtol)
    want = json.loads((GOLDEN / "certification.json").read_text())
    assert got["certification"] == want
    # the golden run is not a trivial one: it has jumps, flagged steps, and loses nothing
    assert want["flagged_steps"] > 0 and want["verified"] == want["flagged_steps"]
    assert not got["per_sample"]["lost"].any()


def test_the_golden_process_is_held_to_the_stored_instruction_set():
    env = _run_env()
    if pinned_isa() and "--xla_cpu_max_isa" not in os.environ.get("XLA_FLAGS", ""):
        assert held_to_isa(env)
    # the flags this process runs with (YNNPACK fusions off) go on to the golden process
    assert set(os.environ.get("XLA_FLAGS", "").split()) <= set(env["XLA_FLAGS"].split())


def _regenerate() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        got = run_golden(Path(tmp) / "golden")
        got["per_sample"].to_parquet(GOLDEN / "per_sample.parquet")
        got["bands"].to_parquet(GOLDEN / "bands.parquet")
        (GOLDEN / "certification.json").write_text(
            json.dumps(got["certification"], indent=1) + "\n"
        )
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"golden results written to {GOLDEN} (XLA_FLAGS: {_run_env()['XLA_FLAGS']})",
          file=sys.stderr)  # fmt: skip


if __name__ == "__main__":
    if sys.argv[1:2] == ["--run"] and len(sys.argv) == 3:
        _run_here(Path(sys.argv[2]))
    elif len(sys.argv) == 1:
        _regenerate()
    else:
        sys.exit("usage: python -m tests.test_golden [--run DIR]")
