"""The benchmark scripts still start: each is loaded (its imports and module-level code, not
its `main`) in one fresh process. A script that imports a helper an earlier change removed
would otherwise fail only when someone runs it (bench_tune.py did)."""

import subprocess
import sys

from tests.helpers import ROOT

_LOAD_ALL = r"""
import runpy, sys, warnings
warnings.simplefilter("ignore")  # the scripts' XLA flags come too late after the first one
for path in sys.argv[1:]:
    module = runpy.run_path(path, run_name="benchmark_check")
    assert callable(module.get("main")), f"{path}: no main()"
    print("loaded", path)
"""


def test_every_benchmark_script_loads():
    scripts = sorted(str(p) for p in (ROOT / "benchmarks").glob("*.py"))
    assert len(scripts) >= 10
    out = subprocess.run(
        [sys.executable, "-c", _LOAD_ALL, *scripts],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.count("loaded ") == len(scripts)
