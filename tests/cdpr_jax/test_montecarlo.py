"""The batched Monte-Carlo engine: equality with simulate, invariances, flags and records."""

import json
import os
import subprocess
import sys
import warnings

import jax
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.engine import montecarlo
from cdpr_jax.engine.montecarlo import real_stiffness_nominal, sample_keys
from tests.helpers import ROBOTS, ROOT, solve

ROBOT = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
CIRCLE = cj.Circle(centre=(0.0, 0.0, 2.0), radius=1.0, period=10.0, time_law="quintic")
SETTINGS = cj.ControllerSettings.build(duration=0.1, locate_events=False)
ERRORS = cj.MeasurementErrorModel(
    distribution="uniform", low=-2.0, high=2.0, unit="mm", mode="bias"
)
STUDY = cj.Study(ROBOT, CIRCLE, SETTINGS, cj.stiffness_model("uniform_pct", fraction=0.05), ERRORS)
SCALARS = [
    "max_position_error_m",
    "mean_position_error_m",
    "max_tension_deviation_N",
    "mean_tension_deviation_N",
    "max_tension_deviation_pct",
    "configuration_changes",
]


def _numbers(per_sample):
    """The per-sample table as floats, the loss reason (a string) as its code."""
    codes = {"": 0.0, "no_equilibrium": 1.0, "fold": 2.0}
    reason = per_sample["loss_reason"].map(codes).to_numpy(float)
    return np.column_stack([per_sample.drop(columns="loss_reason").to_numpy(float), reason])


def _run_base():
    return cj.run_montecarlo(
        STUDY,
        40,
        jax.random.key(3),
        chunk_steps=50,
        block_size=16,
        trace_samples=(0, 5),
        progress=False,
    )


@pytest.fixture(scope="module")
def base():
    return _run_base()


def test_one_sample_equals_simulate(base):
    i = 5
    sample_key = jax.random.fold_in(jax.random.key(3), i)
    stiffness = base.per_sample.filter(like="stiffness_").to_numpy()[i]
    res = cj.simulate(
        ROBOT,
        CIRCLE,
        SETTINGS,
        stiffness=stiffness,
        error_model=ERRORS,
        key=jax.random.fold_in(sample_key, 1),
    )
    for name in SCALARS:
        np.testing.assert_allclose(
            base.per_sample[name][i], res.metrics[name], rtol=1e-12, atol=1e-15, err_msg=name
        )
    np.testing.assert_allclose(
        base.per_sample.filter(like="slack_fraction_").to_numpy()[i],
        res.metrics["slack_fraction"],
        atol=1e-12,
    )
    # every per-cable metric reaches per_sample, one column per cable
    m = ROBOT.n_cables
    per_cable = base.per_sample.iloc[i]
    np.testing.assert_allclose(
        [per_cable[f"max_tension_deviation_{c + 1}_N"] for c in range(m)],
        res.metrics["max_tension_deviation_per_cable_N"],
        rtol=1e-12,
        atol=1e-15,
    )
    np.testing.assert_array_equal(
        [per_cable[f"configuration_changes_{c + 1}"] for c in range(m)],
        res.metrics["configuration_changes_per_cable"],
    )
    trace = base.traces[base.traces.sample_id == i]
    np.testing.assert_allclose(
        trace["position_error_m"], res.timeseries["position_error_m"], atol=1e-12
    )


@pytest.mark.heavy
def test_chunk_and_block_invariance(base):
    other = cj.run_montecarlo(
        STUDY,
        40,
        jax.random.key(3),
        chunk_steps=30,
        block_size=16,
        trace_samples=(0, 5),
        progress=False,
    )
    np.testing.assert_array_equal(_numbers(other.per_sample), _numbers(base.per_sample))

    def bands(r):
        return r.bands.sort_values(["signal", "t_s"]).filter(like="q").to_numpy()

    np.testing.assert_array_equal(bands(other), bands(base))
    # Another block size changes XLA's vectorisation of the batch, hence rounding: a tension
    # K (rho - l0) with rho ~ 9.5 m and rho - l0 ~ 4e-4 m carries a relative round-off of
    # about eps rho / (rho - l0) ~ 5e-12, which bounds the differences.
    blocks = cj.run_montecarlo(
        STUDY, 40, jax.random.key(3), chunk_steps=50, block_size=8, progress=False
    )
    np.testing.assert_allclose(
        _numbers(blocks.per_sample), _numbers(base.per_sample), rtol=2e-11, atol=1e-15
    )
    # a subset of samples is the same whatever the number of samples
    few = cj.run_montecarlo(
        STUDY, 7, jax.random.key(3), chunk_steps=50, block_size=16, progress=False
    )
    np.testing.assert_allclose(
        _numbers(few.per_sample), _numbers(base.per_sample)[:7], rtol=2e-11, atol=1e-15
    )


_TWO_DEVICES = """
import json, jax, numpy as np, cdpr_jax as cj
from tests.cdpr_jax.test_montecarlo import STUDY
assert jax.local_device_count() == 2
r = cj.run_montecarlo(STUDY, 40, jax.random.key(3), chunk_steps=50, block_size=16,
                      progress=False)
print(json.dumps(r.per_sample.drop(columns="loss_reason").to_numpy(float).tolist()))
"""


@pytest.mark.heavy
def test_two_host_devices_give_the_same_numbers(base, tmp_path):
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "JAX_ENABLE_X64": "1",
        "JAX_DUMP_IR_TO": str(tmp_path),
    }
    out = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICES],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    two = np.array(json.loads(out.stdout.strip().splitlines()[-1]))
    # the same 16 samples per device and block: the same program per device, identical bits
    np.testing.assert_array_equal(two, base.per_sample.drop(columns="loss_reason").to_numpy(float))
    # The sharded programs call no LAPACK kernel: batched LAPACK calls on CPU wait for XLA's
    # intra-op thread pool while every pool thread runs a device's program, a deadlock seen
    # with 256 samples per device (see cdpr_jax.physics.linalg.sym_eig). A hang cannot be tested
    # reliably; the absence of its cause can.
    programs = [*tmp_path.glob("*_run_chunk_*.mlir"), *tmp_path.glob("*_init_block_*.mlir")]
    assert len(programs) >= 2
    for path in programs:
        assert "lapack" not in path.read_text(), path.name


def test_flags_and_replay_records(base):
    counts = base.flag_counts
    assert counts["cc_change"] > 0 and counts["near_slack"] > 0
    assert counts["flagged_steps"] >= counts["cc_change"]
    assert counts["records_kept"] == len(base.records) > 0
    for rec in base.records[:5]:
        l0_end = rec.l0_at(rec.dt)
        start = cj.make_pose(rec.position_start, rec.rotation_start)
        eq = solve(
            cj.Robot(
                rec.exit_points,
                rec.platform_points,
                rec.mass,
                rec.stiffness,
                rec.centre_of_mass,
                rec.gravity,
            ),
            l0_end,
            start,
        )
        np.testing.assert_allclose(eq.position, rec.position_end, atol=1e-10)
        np.testing.assert_allclose(eq.rotation, rec.rotation_end, atol=1e-10)
        np.testing.assert_array_equal(np.asarray(eq.taut), rec.taut_end)


def test_record_buffer_is_bounded_but_counts_are_complete(base):
    small = cj.run_montecarlo(
        STUDY,
        40,
        jax.random.key(3),
        chunk_steps=50,
        block_size=16,
        record_capacity=3,
        progress=False,
    )
    assert len(small.records) == 3
    assert small.flag_counts["flagged_steps"] == base.flag_counts["flagged_steps"]
    assert small.flag_counts["records_dropped"] == base.flag_counts["flagged_steps"] - 3


@pytest.mark.heavy
def test_memory_does_not_grow_with_the_trajectory():
    """A compiled chunk holds the per-sample state and one chunk of signals: a trajectory three
    times longer needs the same temporaries and outputs; only the (sample-independent) command
    schedule among the arguments grows with the duration."""
    longer = cj.Study(ROBOT, CIRCLE, SETTINGS.replace(duration=0.3), STUDY.stiffness_model, ERRORS)
    runs = [
        cj.run_montecarlo(s, 16, jax.random.key(0), chunk_steps=50, block_size=16, progress=False)
        for s in (STUDY, longer)
    ]
    short_mem, long_mem = (r.timings["chunk_memory_bytes"] for r in runs)
    assert short_mem["temporaries"] == long_mem["temporaries"] > 0
    assert short_mem["outputs"] == long_mem["outputs"] > 0
    # the arguments grow by at most the schedule's growth (XLA drops the arrays a law does not
    # read, e.g. the target times of the proportional law)
    schedules = [cj.command_schedule(ROBOT, CIRCLE, s.settings) for s in (STUDY, longer)]
    sizes = [sum(x.nbytes for x in sch) for sch in schedules]
    assert 0 < long_mem["arguments"] - short_mem["arguments"] <= sizes[1] - sizes[0]
    assert (
        runs[1].per_sample.shape[0] == 16 and len(runs[1].traces) == longer.settings.timing.n_inner
    )


def test_standard_error_falls_like_inverse_sqrt_n(base):
    """Means over independent groups of n samples scatter like n^-1/2."""
    r = cj.run_montecarlo(
        STUDY, 1024, jax.random.key(11), chunk_steps=50, block_size=16, progress=False
    )
    v = r.per_sample["mean_tension_deviation_N"].to_numpy()
    ns = np.array([4, 16, 64])
    spread = [v.reshape(-1, n).mean(axis=1).std(ddof=1) for n in ns]
    slope = np.polyfit(np.log(ns), np.log(spread), 1)[0]
    assert -0.7 < slope < -0.3, (spread, slope)
    s = r.summary().set_index("metric").loc["mean_tension_deviation_N"]
    half = (s["ci_high"] - s["ci_low"]) / 2
    np.testing.assert_allclose(half, 1.959964 * v.std(ddof=1) / np.sqrt(v.size), rtol=1e-5)


def test_summary_leaves_lost_samples_out_of_every_row_but_the_loss_ones():
    """A lost sample's counts and slack fractions stop where it was lost (finite, unlike its
    maxima): the summary's rows are over the samples not lost, lost_steps and the loss
    probability over all; a study whose samples are all lost gives NaN, not an error."""
    import pandas as pd

    rng = np.random.default_rng(2)
    n, lost = 40, np.zeros(40, bool)
    lost[[3, 17, 30]] = True
    table = pd.DataFrame(
        {
            "sample_id": np.arange(n),
            "max_position_error_m": np.where(lost, np.nan, rng.uniform(1e-3, 3e-3, n)),
            "configuration_changes": np.where(lost, 400, rng.integers(60, 90, n)),
            "lost_steps": np.where(lost, 5, 0),
            "slack_fraction_1": np.where(lost, 0.5, np.r_[np.zeros(20), np.full(20, 0.1)]),
            "lost": lost,
        }
    )
    s = cj.summarize(table).set_index("metric")
    alive = table[~lost]
    for col in ("max_position_error_m", "configuration_changes"):
        assert s.loc[col, "n"] == 37
        assert s.loc[col, "mean"] == pytest.approx(alive[col].mean(), rel=1e-14)
        assert s.loc[col, "q95"] == pytest.approx(np.quantile(alive[col], 0.95), rel=1e-14)
    assert s.loc["slack_probability_1", "n"] == 37
    assert s.loc["slack_probability_1", "mean"] == pytest.approx(19 / 37)  # 20 of 40 minus 1
    assert s.loc["lost_steps", "n"] == 40 and s.loc["lost_steps", "mean"] == 15 / 40
    assert s.loc["lost_probability", "n"] == 40 and s.loc["lost_probability", "mean"] == 3 / 40
    gone = cj.summarize(table.assign(lost=True)).set_index("metric")
    assert np.isnan(gone.loc["slack_probability_1", "mean"])
    assert gone.loc["lost_probability", "mean"] == 1.0


def test_clopper_pearson_reference_values():
    lo, hi = cj.clopper_pearson(0, 10)
    assert lo == 0.0 and abs(hi - 0.3084971) < 1e-6  # 1 - 0.025**(1/10)
    lo, hi = cj.clopper_pearson(5, 10)
    assert abs(lo - 0.1870860) < 1e-6 and abs(hi - 0.8129140) < 1e-6


def test_clopper_pearson_equals_the_beta_quantiles_up_to_certification_counts():
    """The bounds are the Beta quantiles of the textbook form (scipy's, independent), also for
    the hundreds of thousands of steps a certification counts, on both sides of n / 2."""
    from scipy.stats import beta

    for k, n in [
        (1, 7),
        (3, 50),
        (7, 10),
        (37, 5000),
        (0, 480_000),
        (7, 480_000),
        (240_001, 480_000),
    ]:
        lo, hi = cj.clopper_pearson(k, n)
        ref_lo = 0.0 if k == 0 else beta.ppf(0.025, k, n - k + 1)
        ref_hi = 1.0 if k == n else beta.ppf(0.975, k + 1, n - k)
        np.testing.assert_allclose([lo, hi], [ref_lo, ref_hi], rtol=1e-10, atol=0)


def test_band_quantiles_equal_numpy_quantile():
    """The bands' sorted-row quantiles are np.quantile's values, bit for bit; where a sample is
    lost (NaN) they are the quantiles of the alive samples (np.nanquantile's), with the alive
    count, and the means are those of the alive samples."""
    from cdpr_jax.engine.montecarlo import QUANTILES, band_means, band_quantiles

    x = np.random.default_rng(0).normal(size=(5, 301, 9))
    x[2, 17, 4] = np.nan
    x[3, 5:9, 6] = np.nan
    x[4, :, 8] = np.nan  # no sample alive
    x[3, :, 1] = 7.0  # ties
    got, alive = band_quantiles(x)
    assert got.shape == (4, 5, 9) and alive.shape == (5, 9)
    expected_alive = np.full((5, 9), 301)
    expected_alive[2, 4], expected_alive[3, 6], expected_alive[4, 8] = 300, 297, 0
    np.testing.assert_array_equal(alive, expected_alive)
    clean = np.isfinite(x).all(axis=1)  # (rows, signals) without a lost sample
    np.testing.assert_array_equal(got[:, clean], np.quantile(x, QUANTILES, axis=1)[:, clean])
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the all-NaN row
        expected = np.nanquantile(x, QUANTILES, axis=1)
        expected_mean = np.nanmean(x, axis=1)
    np.testing.assert_array_equal(got[:, 2, 4], expected[:, 2, 4])
    np.testing.assert_array_equal(got[:, 3, 6], expected[:, 3, 6])
    assert np.isnan(got[:, 4, 8]).all()
    np.testing.assert_allclose(band_means(x, alive), expected_mean, rtol=1e-13, atol=1e-15)


def test_a_repeated_run_reuses_the_compiled_program(base):
    """A second run with the same settings compiles nothing (compile_s 0: its memory figures
    come from the first compile) and gives the same numbers."""
    again = _run_base()
    assert again.timings["compile_s"] == 0.0
    assert again.timings["chunk_memory_bytes"] == base.timings["chunk_memory_bytes"]
    assert base.timings["chunk_memory_bytes"]["temporaries"] > 0
    np.testing.assert_array_equal(_numbers(again.per_sample), _numbers(base.per_sample))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"stiffness_nominal": np.full(8, np.nan)}, "stiffness_nominal"),
        ({"stiffness_nominal": -1000.0}, "stiffness_nominal"),
        ({"stiffness_nominal": 0.0}, "stiffness_nominal"),
        ({"stiffness_nominal": np.ones(3)}, "stiffness_nominal"),
        ({"stiffness_assumed": np.full(8, np.nan)}, "stiffness_assumed"),
        ({"stiffness_assumed": np.full(8, -1000.0)}, "stiffness_assumed"),
    ],
)
def test_a_study_with_a_bad_stiffness_is_refused(kwargs, name):
    """A NaN, zero, negative or misshapen stiffness is refused when the Study is made (the
    run would lose every sample), naming the field; a good one gives the nominal."""
    with pytest.raises(ValueError, match=rf"^{name}: need 8 finite positive values"):
        cj.Study(ROBOT, CIRCLE, SETTINGS, **kwargs)
    good = cj.Study(ROBOT, CIRCLE, SETTINGS, **{name: 900.0})
    np.testing.assert_array_equal(real_stiffness_nominal(good), np.full(8, 900.0))


class _NoWork(Exception):
    """Raised where a run would start its work (the command schedule)."""


@pytest.fixture
def no_work(monkeypatch):
    def refuse(*args, **kw):
        raise _NoWork

    monkeypatch.setattr(montecarlo, "command_schedule", refuse)


@pytest.mark.parametrize(
    ("n_samples", "kwargs", "name"),
    [
        (2.5, {}, "n_samples"),
        (True, {}, "n_samples"),
        (0, {}, "n_samples"),
        (3, {"block_size": 0}, "block_size"),
        (3, {"block_size": -1}, "block_size"),
        (3, {"block_size": 2.0}, "block_size"),
        (3, {"trace_samples": (7,)}, "trace_samples"),
        (3, {"trace_samples": (3,)}, "trace_samples"),
        (3, {"trace_samples": (-1,)}, "trace_samples"),
        (3, {"trace_samples": (0.5,)}, "trace_samples"),
        (3, {"record_capacity": -1}, "record_capacity"),
        (3, {"chunk_steps": 20.0}, "chunk_steps"),
        (3, {"band_stride": 0}, "band_stride"),
        (3, {"record_sink": print, "sink_capacity": 0}, "sink_capacity"),
    ],
)
def test_bad_options_are_refused_before_any_work(no_work, n_samples, kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}: "):
        cj.run_montecarlo(STUDY, n_samples, jax.random.key(0), progress=False, **kwargs)


@pytest.mark.parametrize(
    "key",
    [0, np.uint32(7), jax.random.split(jax.random.key(0), 2), "0"],
    ids=["int", "uint32", "two keys", "str"],
)
def test_a_key_that_is_no_jax_key_is_refused_before_any_work(no_work, key):
    """An integer seed, a batch of keys: refused naming `key` (JAX's own error named a
    vmap), before the schedule is computed."""
    with pytest.raises(ValueError, match=r"^key: need (one key \()?a jax.random.key"):
        cj.run_montecarlo(STUDY, 3, key, progress=False)


def test_a_legacy_raw_key_draws_what_the_typed_key_draws():
    """jax.random.PRNGKey(s) is jax.random.key(s)'s data: wrapped, the same samples."""
    typed = sample_keys(jax.random.key(3), 4)
    raw = sample_keys(jax.random.PRNGKey(3), 4)
    np.testing.assert_array_equal(jax.random.key_data(raw), jax.random.key_data(typed))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"record_capacity": 0, "trace_samples": (), "block_size": None},
        {"trace_samples": (0, 2), "block_size": 1},
        # a slice of a study traces global ids, beyond the slice's samples
        {"trace_samples": (7,), "first_sample": 0, "band_gather": lambda rows: rows},
        {"trace_samples": (0,), "first_sample": 5},
    ],
)
def test_good_options_pass_the_checks(no_work, kwargs):
    with pytest.raises(_NoWork):
        cj.run_montecarlo(STUDY, 3, jax.random.key(0), progress=False, **kwargs)


def test_compile_s_counts_the_program_of_a_shorter_last_chunk(monkeypatch):
    """Where chunk_steps does not divide the periods (100 = 60 + 40), the last chunk runs
    another program: its compile counts in compile_s beside the first's, and both are
    made before the run's first chunk (so sample_steps_per_s is the run's rate)."""
    made = []
    real = montecarlo.programs_for

    def watch(fn, args, devices):
        programs, seconds = real(fn, args, devices)
        n_steps = fn.__wrapped__.keywords.get("n_steps")  # None: the init program
        made.append((n_steps, seconds))
        return programs, seconds

    monkeypatch.setattr(montecarlo, "programs_for", watch)
    res = cj.run_montecarlo(
        STUDY, 2, jax.random.key(1), chunk_steps=60, trace_samples=(), progress=False
    )
    chunk = [(n, s) for n, s in made if n is not None]
    fresh = [n for n, s in chunk if s > 0]
    assert fresh[:2] == [60, 40], chunk  # both made, first the first chunk's, ahead of the run
    assert [n for n, _ in chunk[2:]] == [60, 40], chunk  # the run's chunks find them made
    assert res.timings["compile_s"] == pytest.approx(sum(s for _, s in chunk), rel=1e-12)
    assert res.timings["compile_s"] < res.timings["run_s"]
    steps = 2 * SETTINGS.timing.n_inner
    rate = steps / (res.timings["run_s"] - res.timings["compile_s"])
    assert res.timings["sample_steps_per_s"] == pytest.approx(rate, rel=1e-12)
