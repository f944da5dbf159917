"""The benchmark scripts still start: each is loaded (its imports and module-level code, not
its `main`) in one fresh process. A script that imports a helper an earlier change removed
would otherwise fail only when someone runs it (bench_tune.py did)."""

import argparse
import subprocess
import sys

import pytest

from cdpr_jax.bench import positive_ints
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


def test_a_list_option_is_read_or_refused_by_argparse():
    """The scripts' list options (--block-sizes, --chunk-sizes, --devices, --workers): a
    malformed value is an argparse error naming the option (exit 2), not a traceback."""
    assert positive_ints("128,256,512") == [128, 256, 512]
    assert positive_ints("2") == [2]
    for bad in ("abc", "", "1,,2", "0,2", "-1", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="positive integers"):
            positive_ints(bad)
    out = subprocess.run(
        [sys.executable, "benchmarks/bench_blocks.py", "--block-sizes", "abc"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert "argument --block-sizes: need positive integers" in out.stderr
    assert "Traceback" not in out.stderr
