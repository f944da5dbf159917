"""Real flagged-step records from a small run of the main job's study, for the certify tests.

    python tests/certify/make_records.py [--n 48] [--out tests/data/certify_case2_records.npz]
    python tests/certify/make_records.py --jumps 12 [--out tests/data/certify_case2_jumps.npz]
    python tests/certify/make_records.py --n 48 --out tests/data/certify_case2_main_job.npz

Runs configs/study_case2_quick.yaml with fewer samples, a shorter duration and short time
chunks (the engine, its jumps of the real rest lengths and its flags unchanged), keeps the
flagged records (the engine keeps up to 256 per block and chunk),
drops those of samples lost before the step (NaN start pose), draws `n` of them at random
(seed 0) and stores them as a `certify.RecordBatch` (.npz). The default test run reads the
stored files; the slow test draws 1,000 records with `real_records`.
tests/data/certify_case2_records.npz was made before the engine wrote the jump fields: its
records are the periods alone. tests/data/certify_case2_main_job.npz (the third command) holds
48 records as the main job certifies them, each with its real jump of the rest lengths.

--jumps: jump records made from the stored records (stored before the engine wrote the jump
fields; `real_records` now gives records with their real jump): the rest lengths before the
jump are l0_start + U(-1.1, 1.1) mm per cable (the difference of two fresh measurement
errors of the study, U(-0.1, 1) mm each) and the pose and
configuration before it are reached from the record's start by continuation in l0 backwards
(`certify._float_fk.continue_in_l0`); the model's continuation from there leads back to the
record's start.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "study_case2_quick.yaml"
DATA = ROOT / "tests" / "data" / "certify_case2_records.npz"
JUMPS = ROOT / "tests" / "data" / "certify_case2_jumps.npz"
MAIN_JOB = ROOT / "tests" / "data" / "certify_case2_main_job.npz"


def real_records(n: int, samples: int = 64, duration: float = 1.0, seed: int = 0):
    """`n` flagged records (a RecordBatch) of the main job's study at `samples` samples and
    `duration` s, drawn at random (numpy seed `seed`) from all its flagged records."""
    import certify
    from experiments._config import validate_data
    from experiments._run import run_mc

    data = yaml.safe_load(CONFIG.read_text())
    data["controller"]["duration"] = duration
    # short chunks: the engine records at most 256 flagged steps per (block, chunk)
    data["montecarlo"].update(
        samples=samples, record_capacity=100_000, trace_samples=[], chunk_steps=50
    )
    data["certification"] = {"enabled": False}
    config = validate_data(data, str(CONFIG), workspace=False)
    with tempfile.TemporaryDirectory() as tmp:
        run_mc(config, Path(tmp) / "run", progress=False)
        lines = (Path(tmp) / "run" / "records.jsonl").read_text().splitlines()
    records = [certify.StepRecord.from_dict(json.loads(x)) for x in lines if x.strip()]
    records = [r for r in records if np.all(np.isfinite(r.position_start))]
    if len(records) < n:
        raise RuntimeError(f"the study flagged {len(records)} usable steps, fewer than {n}")
    idx = np.sort(np.random.default_rng(seed).choice(len(records), size=n, replace=False))
    return certify.RecordBatch.from_records([records[i] for i in idx])


def jump_records(batch, n: int, seed: int = 0):
    """The first n records of `batch` with jump fields (see the module docstring)."""
    import dataclasses

    import certify
    from certify._float_fk import Robot, continue_in_l0

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        r = batch.record(i)
        robot = Robot(
            r.exit_points, r.platform_points, r.stiffness, r.mass, r.gravity, r.centre_of_mass
        )
        before = r.l0_start + rng.uniform(-1.1e-3, 1.1e-3, r.n_cables)
        p, rot, taut, _ = continue_in_l0(
            robot, r.position_start, r.rotation_start, r.taut_start, r.l0_start, before
        )
        out.append(
            dataclasses.replace(
                r, l0_before=before, position_before=p, rotation_before=rot, taut_before=taut
            )
        )
    return certify.RecordBatch.from_records(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=48)
    ap.add_argument("--jumps", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.jumps:
        import certify

        batch = jump_records(certify.RecordBatch.load(DATA), args.jumps)
        out = args.out or JUMPS
        batch.save(out)
        changes = int(np.sum(np.any(batch.taut_before != batch.taut_start, axis=1)))
        print(f"{out}: {len(batch)} jump records, {changes} with a configuration change")
        return
    args.out = args.out or DATA
    batch = real_records(args.n)
    batch.save(args.out)
    n_samples = np.unique(batch.sample_id).size
    print(f"{args.out}: {len(batch)} records of {n_samples} samples")


if __name__ == "__main__":
    main()
