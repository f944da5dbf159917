"""The golden run: a fixed-seed study of the main job's reading whose stored results must not
change when the code is reorganised.

`tests/data/golden/config.yaml` (case 2, errors in cm drawn fresh at every measurement, 8
samples x 0.2 s, every flagged step certified) is run through the CLI; its per_sample table, its
bands and its certification counts are compared with those stored beside the config.

Integer, boolean and text columns and the counts must be equal; a new metric may add
columns. Floating-point columns must agree to 1e-12
relative: on one machine the results are bit-identical from run to run, but another CPU can
lower the same program with other vector widths or fused multiply-adds and change the last
bits. 1e-12 is far below any physical difference (the figures are millimetres and newtons).

Regenerate the stored results only for an intended change of results, and say so in the
commit: `python -m tests.test_golden`.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
CONFIG = GOLDEN / "config.yaml"
# what a run's certification.json holds that does not depend on the machine's speed
COUNTS = ("flagged_steps", "verified", "certified", "refuted", "undecided", "by_flag")


def run_golden(out: Path) -> dict:
    """Run the golden config into `out` (which must not exist); return its comparable parts."""
    from typer.testing import CliRunner

    import experiments
    from experiments.cli import app

    result = CliRunner().invoke(app, ["run", str(CONFIG), "--out", str(out), "--no-progress"])
    if result.exit_code != 0:
        raise RuntimeError(result.output)
    res = experiments.load(out)
    cert = res.certification
    return {
        "per_sample": res["per_sample"],
        "bands": res["bands"],
        "certification": {k: cert[k] for k in COUNTS},
    }


def _assert_frames_match(got: pd.DataFrame, want: pd.DataFrame, name: str) -> None:
    # a new metric may add columns; every stored one must be there, with the same values
    missing = set(want.columns) - set(got.columns)
    assert not missing, f"{name}: columns gone: {sorted(missing)}"
    assert len(got) == len(want), name
    for col in want.columns:
        g, w = got[col].to_numpy(), want[col].to_numpy()
        if w.dtype.kind in "fc":
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=0, err_msg=f"{name}.{col}")
        else:
            assert (g == w).all(), f"{name}.{col}"


def test_golden_run_is_unchanged(tmp_path):
    got = run_golden(tmp_path / "golden")
    _assert_frames_match(
        got["per_sample"], pd.read_parquet(GOLDEN / "per_sample.parquet"), "per_sample"
    )
    _assert_frames_match(got["bands"], pd.read_parquet(GOLDEN / "bands.parquet"), "bands")
    want = json.loads((GOLDEN / "certification.json").read_text())
    assert got["certification"] == want
    # the golden run is not a trivial one: it has jumps, flagged steps, and loses nothing
    assert want["flagged_steps"] > 0 and want["verified"] == want["flagged_steps"]
    assert not got["per_sample"]["lost"].any()


def _regenerate() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        got = run_golden(Path(tmp) / "golden")
        got["per_sample"].to_parquet(GOLDEN / "per_sample.parquet")
        got["bands"].to_parquet(GOLDEN / "bands.parquet")
        (GOLDEN / "certification.json").write_text(
            json.dumps(got["certification"], indent=1) + "\n"
        )
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"golden results written to {GOLDEN}", file=sys.stderr)


if __name__ == "__main__":
    _regenerate()
