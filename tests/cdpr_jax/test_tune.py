"""Robust tuning and sensitivity: forward-mode gradients through the whole step against
central finite differences of the same figures, the risk measures, the optimiser loop, the
draws of the samples, Sobol indices (SALib) on a function with known indices."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.design import objective as ob
from cdpr_jax.design import sensitivity as sens
from cdpr_jax.design import tune as _tune
from tests.helpers import ROBOTS

ROBOT = cj.load_robot(ROBOTS / "cogiro_paper.yaml")
# a short line at constant speed (0.27 m/s) from the first period on: the commands move
LINE = cj.Line(start=(0.0, 0.0, 2.0), end=(0.05, 0.02, 2.01), duration=0.2, time_law="constant")
# two Newton iterations per solve: the residual is at round-off after them, so that the
# computed figures are smooth functions of the settings (no tolerance-driven extra
# iterations switching on and off between two nearby settings)
SETTINGS = cj.ControllerSettings.build(
    duration=0.1,
    law="velocity",
    measure_every="inner",
    locate_events=False,
    newton_iterations=2,
)
# the case-2 error: fresh at every measurement, between encoder and cable (the real rest
# length jumps at every measurement), with bounds that are variables of the evaluation
ERRORS = cj.MeasurementErrorModel(
    "uniform", low=-0.01, high=0.1, unit="cm", mode="fresh", location="encoder"
)
STUDY = cj.Study(
    ROBOT,
    LINE,
    SETTINGS,
    cj.stiffness_model("uniform_pct", fraction=0.05),
    ERRORS,
    gains=(100.0, 2.0),
    stiffness_assumed=1000.0,
)
NAMES = ("velocity_gain", "tau_min", "stiffness_assumed", "error_low", "error_high")
# tau_min above the smallest optimal tension on the line (0.390 N, feasible to 0.405 N), so
# that it is active; errors of at most 10 micrometres: every cable stays taut
SMOOTH = np.array([2.0, 0.4, 1000.0, -1e-4, 1e-3])
# the paper's error range (cm): cables go slack and taut again
CASE2 = np.array([2.0, 0.4, 1000.0, -0.01, 0.1])
# central-difference steps: small against each variable's scale, large against round-off.
# The optimal tensions have a kink in tau_min wherever one of them meets it at one of the
# instants of the schedule: at tau_min = 0.4 N cable 1 is at the bound at every instant and
# no other cable's tension meets it within +-2e-4 N (0.391 .. 0.401 N: the same active set
# at every instant), so the step 1e-4 N straddles no kink
STEPS = np.array([1e-3, 1e-4, 1e-1, 1e-6, 1e-6])
COL = {name: i for i, name in enumerate(ob.FIGURE_NAMES)}


# The forward-mode program of the step takes minutes to compile on 2 cores (the plain one
# about a minute): the default run compiles one, of the study without measurement error (no
# jump solve), at XLA's lowest backend optimisation (compiles about 2.5x faster).
FAST_COMPILE = {"xla_backend_optimization_level": 0}
SMOOTH_STUDY = dataclasses.replace(STUDY, error_model=cj.MeasurementErrorModel())
SMOOTH_NAMES = NAMES[:3]


# the default test's small problem: 2 samples x 100 inner periods, and no extra Newton
# iterations (never needed here: the two iterations reach round-off), a stage less to compile
# (the cost of the test is the compile). Over 20 periods the orientation figures moved with
# the gain by too little for the central differences (2e-3 off).
TINY_STUDY = dataclasses.replace(SMOOTH_STUDY, settings=SETTINGS.replace(newton_extra_iterations=0))


@pytest.fixture(scope="module")
def tiny_evaluator():
    params = cj.draw_samples(TINY_STUDY, 2, jax.random.key(3))
    temps = ob.temperatures_for(())
    return cj.Evaluator(TINY_STUDY, params, SMOOTH_NAMES, temps, compiler_options=FAST_COMPILE)


@pytest.fixture(scope="module")
def smooth_evaluator():
    params = cj.draw_samples(SMOOTH_STUDY, 4, jax.random.key(3))
    temps = ob.temperatures_for(())
    return cj.Evaluator(SMOOTH_STUDY, params, SMOOTH_NAMES, temps, compiler_options=FAST_COMPILE)


@pytest.fixture(scope="module")
def evaluator():
    params = cj.draw_samples(STUDY, 4, jax.random.key(3))
    temps = ob.temperatures_for(())
    return cj.Evaluator(STUDY, params, NAMES, temps, compiler_options=FAST_COMPILE)


def _central_difference(ev, x, i, h):
    xp, xm = x.copy(), x.copy()
    xp[i] += h
    xm[i] -= h
    # the Jacobian program (values and tangents) serves the differences too: one compile
    fp = ev.figures_and_jacobian(xp)
    fm = ev.figures_and_jacobian(xm)
    return (fp[1] - fm[1]) / (2 * h), fp[2], fm[2]


def test_gradient_matches_central_differences_smooth(tiny_evaluator):
    """No measurement error, tau_min active, every cable taut: the figures are smooth in
    the settings, and forward mode gives their derivative to the accuracy of the central
    differences (relative 1e-4 of the largest derivative of each figure over the samples).
    A small problem (2 samples x 100 inner periods); the slow test below runs 4 samples with
    the extra Newton iterations."""
    _check_smooth(tiny_evaluator, SMOOTH[:3], SMOOTH_NAMES)


@pytest.mark.slow
def test_gradient_matches_central_differences_smooth_longer(smooth_evaluator):
    """As above over 4 samples, with the extra Newton iterations compiled in."""
    _check_smooth(smooth_evaluator, SMOOTH[:3], SMOOTH_NAMES)


@pytest.mark.slow
def test_gradient_matches_central_differences_smooth_with_jumps(evaluator):
    """As above, with the case-2 error model at bounds of a few micrometres: the real rest
    lengths jump at every measurement (the jump solve), and the error bounds are variables.
    The fresh errors move the tensions by up to 10 mN around the optimal ones, so |tau - tau*|
    passes through 0 (a kink) in some periods: the step of tau_min, which moves tau* of the
    cable at the bound one for one, is 1e-5 N here (at 1e-4 N one sample's mean tension
    deviation straddled such kinks: 6e-4 off)."""
    _check_smooth(evaluator, SMOOTH, NAMES, steps=np.where(np.arange(5) == 1, 1e-5, STEPS))


def _check_smooth(evaluator, x, names, steps=STEPS):
    exact, smooth, counts, jac = evaluator.figures_and_jacobian(x)
    # the smooth setting: no configuration change, no sample lost
    assert counts.sum() == 0
    # a smoothed maximum lies between the maximum and the maximum plus T log(terms)
    n_inner = evaluator.study.settings.timing.n_inner
    for f, signal in (("max_position_error_m", 0), ("max_tension_deviation_pct", 3)):
        t = ob.temperatures_for(())[signal]
        terms = n_inner * (ROBOT.n_cables if signal >= 2 else 1)
        assert np.all(smooth[:, COL[f]] >= exact[:, COL[f]])
        assert np.all(smooth[:, COL[f]] <= exact[:, COL[f]] + t * math.log(terms))
    for i, name in enumerate(names):
        fd, cp, cm = _central_difference(evaluator, x, i, steps[i])
        assert cp.sum() == 0 and cm.sum() == 0, name
        ad = jac[:, :, i]
        # the figures that depend on the variable (a derivative not at round-off)
        scale = np.abs(ad).max(axis=0)
        used = scale > 1e-9 * np.abs(smooth).max(axis=0) / max(abs(x[i]), 1e-3)
        assert used.any(), name
        err = np.abs(fd - ad)[:, used] / scale[used]
        assert err.max() <= 1e-4, (name, err.max(axis=0))


@pytest.mark.slow
def test_gradient_across_configuration_changes(evaluator):
    """With the paper's error range, cables go slack and taut again: the tension of a cable
    is K max(rho - l0, 0), so the figures are continuous in the settings but their
    derivative jumps wherever a configuration change crosses the end of a period (and the
    deviation |tau - tau*| has a kink at tau = tau*). A central difference over [x - h,
    x + h] averages the derivative over the jumps inside it, and the forward-mode derivative
    is the one at x; they agree to within the derivative's change over the interval, which
    is O(h) times the density of such switches. The bound: 5 % of the derivative of the mean
    over the samples, the quantity the optimiser uses, at steps 10x those of the smooth
    test (the smaller steps of that test land between kinks as often as across them)."""
    exact, smooth, counts, jac = evaluator.figures_and_jacobian(CASE2)
    assert counts[:, 0].sum() > 0  # configuration changes happen
    assert counts[:, 1].sum() == 0
    for name in ("velocity_gain", "error_high"):
        j = NAMES.index(name)
        fd, _, _ = _central_difference(evaluator, CASE2, j, 10 * STEPS[j])
        for f in ("mean_tension_deviation_N", "mean_position_error_m"):
            ad = jac[:, COL[f], j].mean()
            rel = abs(fd[:, COL[f]].mean() - ad) / abs(ad)
            print(name, f, ad, fd[:, COL[f]].mean(), rel)
            assert rel <= 0.05, (name, f, rel)


def test_programs_call_no_lapack_kernel(key):
    """The forward-mode program of a study with a perturbed start (the start's tension
    distribution inside the program) calls no LAPACK kernel: batched LAPACK kernels on CPU
    wait on XLA's thread pool, and two SVDs deadlocked such a program. Lowered only (no
    compile); the LAPACK variant of the same tension distribution shows what is looked for."""
    lapack = jax.jit(lambda p: cj.optimal_tensions(ROBOT, cj.make_pose(p), 0.3)).lower(
        jnp.array([0.0, 0.0, 2.0])
    )
    assert "lapack" in lapack.as_text()
    study = dataclasses.replace(
        TINY_STUDY, initial_pose_error=cj.InitialPoseErrorModel("uniform", 1e-3, 1e-3)
    )
    ev = cj.Evaluator(study, cj.draw_samples(study, 2, key), SMOOTH_NAMES, ob.temperatures_for(()))
    # the values' program (the tangents of its operations call what they call)
    text = ev.lower(SMOOTH[:3], jacobian=False).as_text()
    assert "stablehlo.while" in text  # the step's loops are in it
    assert "lapack" not in text


def test_risk_measures(rng):
    x = rng.normal(size=40)
    assert float(cj.risk(x, "mean")) == pytest.approx(x.mean(), rel=1e-14)
    for q in (0.5, 0.9, 0.95):
        assert float(cj.risk(x, "quantile", q)) == pytest.approx(np.quantile(x, q), rel=1e-14)
    # CVaR at 0.9 of 40 values: the mean of the 4 largest; at 0.95 of the 2 largest
    top = np.sort(x)[::-1]
    assert float(cj.risk(x, "cvar", 0.9)) == pytest.approx(top[:4].mean(), rel=1e-14)
    assert float(cj.risk(x, "cvar", 0.95)) == pytest.approx(top[:2].mean(), rel=1e-14)
    # between order statistics: a tail of 0.0875 x 40 = 3.5 samples, the fourth at weight 1/2
    assert float(cj.risk(x, "cvar", 0.9125)) == pytest.approx(
        (top[0] + top[1] + top[2] + 0.5 * top[3]) / 3.5, rel=1e-14
    )
    g = np.asarray(jax.grad(lambda v: cj.risk(v, "cvar", 0.9))(jnp.asarray(x)))
    expected = np.where(x >= top[3], 0.25, 0.0)
    np.testing.assert_allclose(g, expected, atol=1e-15)
    assert math.isnan(float(cj.risk(np.array([1.0, np.nan, 2.0]), "cvar", 0.5)))


def test_draws_are_the_engines(key):
    """The tuner's samples are those of `run_montecarlo` for the same key."""
    from cdpr_jax.engine import montecarlo as _montecarlo

    study = dataclasses.replace(
        STUDY, initial_pose_error=cj.InitialPoseErrorModel("uniform", 1e-3, 1e-3)
    )
    mine = cj.draw_samples(study, 6, key)
    engine = _montecarlo._params_for(study, _montecarlo.sample_keys(key, 6), study.settings)
    np.testing.assert_array_equal(mine.stiffness, engine.stiffness)
    np.testing.assert_array_equal(mine.initial_offset, engine.initial_offset)
    np.testing.assert_array_equal(
        jax.random.key_data(mine.error_key), jax.random.key_data(engine.error_key)
    )
    np.testing.assert_array_equal(mine.law.gain, engine.law.gain)


def test_variables_are_checked():
    with pytest.raises(ValueError, match="lower < upper"):
        cj.Variable("tau_min", 0.3, 0.1)
    with pytest.raises(ValueError, match="unknown decision variable"):
        cj.Variable("gain", 1.0, 2.0)
    with pytest.raises(ValueError, match="log scale needs lower > 0"):
        cj.Variable("tau_min", 0.0, 0.3, scale="log")
    with pytest.raises(ValueError, match="inner law is 'velocity'"):
        _tune.check_variables(STUDY, [cj.Variable("proportional_gain", 10.0, 200.0)])
    with pytest.raises(ValueError, match="tau_min: upper bound 0.5 N is infeasible"):
        _tune.check_variables(STUDY, [cj.Variable("tau_min", 0.0, 0.5)])
    perturbed = dataclasses.replace(
        STUDY, initial_pose_error=cj.InitialPoseErrorModel("uniform", 1e-3, 0.0)
    )
    with pytest.raises(ValueError, match="tau_min: not a variable of a study with a start-pose"):
        _tune.check_variables(perturbed, [cj.Variable("tau_min", 0.0, 0.3)])
    with pytest.raises(ValueError, match="velocity_limit: the study has no value"):
        _tune.check_variables(STUDY, [cj.Variable("velocity_limit", 0.1, 1.0)])
    v = cj.Variable("velocity_gain", 0.5, 8.0, scale="log")
    assert v.from_unit(v.to_unit(3.0)) == pytest.approx(3.0, rel=1e-14)
    assert v.dx_du(0.3) == pytest.approx(
        (v.from_unit(0.3 + 1e-7) - v.from_unit(0.3)) / 1e-7, rel=1e-6
    )


def test_tuned_assumed_stiffness_keeps_the_real_cables(key):
    """A tuned controller's K is the controller's only: the held-out study draws the same
    real stiffness as the study (its nominal is kept as `stiffness_nominal`), and its
    schedule commands with the tuned K."""
    _tune.check_variables(STUDY, [cj.Variable("stiffness_assumed", 500.0, 1500.0)])
    tuned = cj.tuned_study(STUDY, {"stiffness_assumed": 700.0, "velocity_limit": 0.3})
    np.testing.assert_array_equal(tuned.stiffness_assumed, np.full(8, 700.0))
    np.testing.assert_array_equal(tuned.stiffness_nominal, np.full(8, 1000.0))
    before, after = cj.draw_samples(STUDY, 5, key), cj.draw_samples(tuned, 5, key)
    np.testing.assert_array_equal(before.stiffness, after.stiffness)
    assert np.all(np.abs(np.asarray(after.stiffness) / 1000.0 - 1.0) <= 0.05)
    base = cj.command_schedule(ROBOT, LINE, STUDY.settings, STUDY.stiffness_assumed)
    moved = cj.command_schedule(ROBOT, LINE, tuned.settings, tuned.stiffness_assumed)
    np.testing.assert_array_equal(moved.velocity_limit, np.full(8, 0.3))
    assert np.all(np.isinf(base.velocity_limit))
    # l0 = rho - tau / K at the start: the commanded elongation scales as 1 / K
    np.testing.assert_allclose(
        np.asarray(moved.initial_l0 - base.initial_l0),
        np.asarray(base.optimal_tension[0]) * (1 / 1000.0 - 1 / 700.0),
        rtol=1e-9,
        atol=1e-15,
    )


def _quadratic(a, b):
    """Figures of 5 samples: figure 0 (max_position_error_m) is (x0 - a_s)^2 + (x1 - b)^2
    and figure 1 (mean_position_error_m) is x0 + x1, per sample; derivatives exact."""
    a = np.asarray(a, float)

    def evaluate(x):
        s = a.shape[0]
        f = np.zeros((s, 8))
        f[:, 0] = (x[0] - a) ** 2 + (x[1] - b) ** 2
        f[:, 1] = x[0] + x[1]
        jac = np.zeros((s, 8, 2))
        jac[:, 0, 0] = 2 * (x[0] - a)
        jac[:, 0, 1] = 2 * (x[1] - b)
        jac[:, 1, :] = 1.0
        return f, f, np.zeros((s, 2)), jac

    return evaluate


def test_optimiser_finds_the_minimum_and_respects_bounds():
    a = [0.8, 1.0, 1.2, 0.9, 1.1]  # the mean objective's minimum: x0 = mean(a) = 1, x1 = b
    variables = [cj.Variable("velocity_gain", 0.1, 3.0), cj.Variable("tau_min", 0.0, 0.3)]
    objective = cj.Objective("max_position_error_m", "mean")
    res = _tune.optimise(
        _quadratic(a, b=0.5),
        variables,
        {"velocity_gain": 2.5, "tau_min": 0.0},
        objective,
        learning_rate=0.02,
        steps=400,
        patience=400,
        tolerance=0.0,
    )
    # x1's minimum b = 0.5 lies above its upper bound 0.3: the projection holds it there
    assert res.best["velocity_gain"] == pytest.approx(1.0, abs=1e-3)
    assert res.best["tau_min"] == pytest.approx(0.3, abs=1e-12)
    h = res.history
    assert h["tau_min"].between(0.0, 0.3).all() and h["velocity_gain"].between(0.1, 3.0).all()
    assert h["objective_exact"].iloc[res.best_step] == h["objective_exact"].min()
    # d objective / d x0 at the start: 2 (x0 - mean(a))
    assert h["grad_velocity_gain"].iloc[0] == pytest.approx(2 * (2.5 - 1.0), rel=1e-12)


def test_constraint_penalty_moves_the_optimum():
    """Penalty w (max(0, c / limit - 1))^2 on c = x0 + x1 (figure 1), limit 1, x1 fixed
    at its bound 0.3: the optimum of (x0 - 1)^2 + w (x0 + 0.3 - 1)^2 is x0 = (1 + 0.7 w) /
    (1 + w) for x0 > 0.7."""
    w = 4.0
    variables = [cj.Variable("velocity_gain", 0.1, 3.0), cj.Variable("tau_min", 0.3, 0.31)]
    res = _tune.optimise(
        _quadratic([1.0] * 5, b=0.3),
        variables,
        {"velocity_gain": 2.0, "tau_min": 0.3},
        cj.Objective("max_position_error_m", "mean"),
        [cj.Constraint("mean_position_error_m", limit=1.0, measure="mean", weight=w)],
        learning_rate=0.01,
        steps=600,
        patience=600,
        tolerance=0.0,
    )
    assert res.best["velocity_gain"] == pytest.approx((1 + 0.7 * w) / (1 + w), abs=2e-3)
    assert "constraint_1_exact" in res.history


def test_early_stopping():
    variables = [cj.Variable("velocity_gain", 0.1, 3.0), cj.Variable("tau_min", 0.0, 0.3)]

    def flat(x):
        f = np.ones((3, 8))
        return f, f, np.zeros((3, 2)), np.zeros((3, 8, 2))

    res = _tune.optimise(
        flat,
        variables,
        {"velocity_gain": 1.0, "tau_min": 0.1},
        cj.Objective("max_position_error_m"),
        steps=50,
        patience=5,
    )
    assert len(res.history) == 6 and res.best_step == 0
    assert "no improvement" in res.stop_reason


def _ishigami(u, a=7.0, b=0.1):
    x = 2 * np.pi * u - np.pi
    return (np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0]))[
        :, None
    ]


def test_sobol_estimators_on_the_ishigami_function():
    """Known indices (Sobol', Ishigami-Homma): V = a^2/8 + b pi^4/5 + b^2 pi^8/18 + 1/2,
    V1 = (1 + b pi^4/5)^2 / 2, V2 = a^2/8, V13 = b^2 pi^8 (1/18 - 1/50)."""
    a, b = 7.0, 0.1
    var = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    v1, v2 = 0.5 * (1 + b * np.pi**4 / 5) ** 2, a**2 / 8
    v13 = b**2 * np.pi**8 * (1 / 18 - 1 / 50)
    s1 = np.array([v1, v2, 0.0]) / var
    st = np.array([v1 + v13, v2, v13]) / var
    res = sens.sobol_analyze(["x1", "x2", "x3"], 4096, _ishigami, seed=2)[0]
    np.testing.assert_allclose(res[0], s1, atol=0.03)
    np.testing.assert_allclose(res[2], st, atol=0.03)
    assert np.all(res[1] > 0) and np.all(res[3] > 0)  # bootstrap half-widths
    assert res[4] == 0

    def with_lost_runs(u):  # a lost run (NaN) in 1 of 4 base rows: those rows are left out
        y = _ishigami(u)
        y[::20] = np.nan  # rows 0, 20, 40, ...: blocks of 5 rows, one in four
        return y

    lossy = sens.sobol_analyze(["x1", "x2", "x3"], 4096, with_lost_runs, seed=2)[0]
    assert lossy[4] == 1024
    np.testing.assert_allclose(lossy[0], s1, atol=0.04)
    np.testing.assert_allclose(lossy[2], st, atol=0.04)


def test_stiffness_inverse_cdf():
    from scipy import stats

    u = np.linspace(0.01, 0.99, 7)[:, None]
    k0 = 1000.0
    got = cj.stiffness_model("uniform_pct", fraction=0.1).from_unit(u, k0)
    np.testing.assert_allclose(got, stats.uniform(900.0, 200.0).ppf(u), rtol=1e-14)
    f = 0.6  # a spread at which the truncation at K = 0 matters
    got = cj.stiffness_model("normal", fraction=f).from_unit(u, k0)
    ref = stats.truncnorm(-1 / f, np.inf, loc=k0, scale=f * k0).ppf(u)
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    got = cj.stiffness_model("lognormal", sigma_log=0.2).from_unit(u, k0)
    np.testing.assert_allclose(got, stats.lognorm(0.2, scale=k0).ppf(u), rtol=1e-12)
    assert sens.sobol_inputs(STUDY) == [f"stiffness_{i + 1}" for i in range(8)] + [
        "measurement_error"
    ]


@pytest.mark.slow
def test_exact_figures_are_the_engines():
    """At the study's own settings, the evaluator's exact figures are `run_montecarlo`'s
    per-sample metrics of the same samples (the same step, the same draws)."""
    n, key = 6, jax.random.key(11)
    ev = cj.Evaluator(STUDY, cj.draw_samples(STUDY, n, key), (), ob.temperatures_for(()))
    exact, _, counts = ev.figures(np.zeros(0))
    mc = cj.run_montecarlo(STUDY, n, key, chunk_steps=50, block_size=n, progress=False)
    for f in ob.FIGURE_NAMES:
        np.testing.assert_allclose(exact[:, COL[f]], mc.per_sample[f], rtol=1e-9, err_msg=f)
    np.testing.assert_array_equal(counts[:, 0], mc.per_sample["configuration_changes"])


@pytest.mark.slow
def test_tune_lowers_the_objective_and_the_heldout_check_runs():
    variables = [
        cj.Variable("velocity_gain", 0.5, 8.0, scale="log"),
        cj.Variable("tau_min", 0.0, 0.4),
    ]
    objective = cj.Objective("mean_tension_deviation_pct", "mean")
    res = cj.tune(
        STUDY,
        variables,
        objective,
        n_samples=4,
        key=jax.random.key(1),
        learning_rate=0.1,
        steps=4,
        patience=4,
        progress=False,
    )
    h = res.history
    assert h["objective_exact"].iloc[res.best_step] < h["objective_exact"].iloc[0]
    tuned = cj.tuned_study(STUDY, res.best)
    assert tuned.gains[1] == res.best["velocity_gain"]
    assert tuned.settings.laws.tau_min == res.best["tau_min"]


@pytest.mark.slow
def test_gradient_sensitivity_matches_differences():
    """d mean figure / d K_i against central differences of the engine's runs with cable i's
    real stiffness moved by +-h in every sample."""
    n, key, h, cable = 4, jax.random.key(4), 0.5, 3
    grads = cj.gradient_sensitivity(STUDY, n, key, ["mean_position_error_m"])
    row = grads[grads.input == f"stiffness_{cable}"].iloc[0]
    params = cj.draw_samples(STUDY, n, key)
    means = []
    for sign in (1.0, -1.0):
        moved = params._replace(stiffness=params.stiffness.at[:, cable - 1].add(sign * h))
        ev = cj.Evaluator(STUDY, moved, (), ob.temperatures_for(()))
        means.append(ev.figures(np.zeros(0))[0][:, COL["mean_position_error_m"]].mean())
    fd = (means[0] - means[1]) / (2 * h)
    assert row.derivative == pytest.approx(fd, rel=1e-3)
    assert set(grads.input) == {f"stiffness_{i + 1}" for i in range(8)} | {
        "error_low",
        "error_high",
    }
    sob = cj.sobol_indices(STUDY, 8, key, ["mean_tension_deviation_N"])
    assert set(sob.input) == set(sens.sobol_inputs(STUDY))
    assert np.all(np.isfinite(sob.ST))


@pytest.mark.slow
def test_velocity_limit_gradient():
    """The velocity limit as a variable: where the limit clips the orders (the line needs
    cable speeds up to about 0.2 m/s), a tighter limit tracks worse. The clipping switches
    on and off at instants that move with the limit (kinks, as for configuration changes):
    central differences agree to 5 %."""
    params = cj.draw_samples(SMOOTH_STUDY, 2, jax.random.key(3))
    ev = cj.Evaluator(SMOOTH_STUDY, params, ("velocity_limit",), ob.temperatures_for(()))
    x = np.array([0.15])
    _, smooth, _, jac = ev.figures_and_jacobian(x)
    f = COL["mean_position_error_m"]
    ad = jac[:, f, 0].mean()
    assert ad < 0
    fd = (ev.figures(x + 1e-4)[1][:, f].mean() - ev.figures(x - 1e-4)[1][:, f].mean()) / 2e-4
    assert abs(fd - ad) <= 0.05 * abs(ad)


def test_samples_lost_at_the_start_are_left_out():
    """A training sample whose figures are NaN at the start (lost) is dropped and counted;
    the optimum is that of the others (mean(a) over the finite samples)."""
    quad = _quadratic([0.8, 1.0, 1.2, 5.0], b=0.2)

    def evaluate(x):
        exact, smooth, counts, jac = quad(x)
        exact[3], smooth[3], counts[3, 1] = np.nan, np.nan, 7
        return exact, smooth, counts, jac

    variables = [cj.Variable("velocity_gain", 0.1, 3.0), cj.Variable("tau_min", 0.0, 0.3)]
    res = _tune.optimise(
        evaluate,
        variables,
        {"velocity_gain": 2.0, "tau_min": 0.1},
        cj.Objective("max_position_error_m"),
        learning_rate=0.02,
        steps=300,
        patience=300,
        tolerance=0.0,
    )
    assert res.dropped_samples == 1
    assert res.best["velocity_gain"] == pytest.approx(1.0, abs=2e-3)
    assert res.best["tau_min"] == pytest.approx(0.2, abs=2e-3)
