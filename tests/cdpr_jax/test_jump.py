"""The shipped case-2 reading (l0 error in cm, drawn fresh at every measurement, entering
between encoder and cable): the real rest lengths jump at every period. The solve after a
jump follows the equilibrium continuously (continuation in the rest lengths); no sample of
the shipped study is lost to the solver; a real loss is reported with its reason."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cdpr_jax as cj
from cdpr_jax.control.schedule import command_schedule
from cdpr_jax.engine import montecarlo as mc
from cdpr_jax.engine import step as _step
from cdpr_jax.physics.kinematics import Pose
from experiments._config import build, load_config
from tests.helpers import ROOT

# the README's main job: configs/study_case2_quick.yaml (2048 samples x 3 s), as it runs
_BUILT = build(load_config(ROOT / "configs" / "study_case2_quick.yaml"))
ROBOT, CIRCLE, SETTINGS, ERRORS = (
    _BUILT.robot,
    _BUILT.trajectory,
    _BUILT.settings,
    _BUILT.error_model,
)
STUDY = cj.Study(
    ROBOT,
    CIRCLE,
    SETTINGS,
    _BUILT.stiffness_model,
    ERRORS,
    gains=_BUILT.gains,
    thresholds=_BUILT.thresholds,
    stiffness_assumed=_BUILT.stiffness_assumed,
)
# The samples the engine lost before the solve path followed the jump (seed 0), and the
# period each was lost in.
LOST_BEFORE = {8: 1133, 31: 1596, 35: 2021, 38: 1393, 50: 2298, 64: 2397}
DAMPED_STEP = 1e-3  # m, trust region of the independent damped solves


@functools.cache
def _replay():
    """The engine's start and step for the samples LOST_BEFORE of the main job, jitted once
    for the tests that replay them: (params, init(params), run(params, state, l))."""
    ids = np.array(sorted(LOST_BEFORE))
    keys = mc.sample_keys(jax.random.key(0), int(ids.max()) + 1)[ids]
    params = mc._params_for(STUDY, keys, SETTINGS)
    schedule = command_schedule(ROBOT, CIRCLE, SETTINGS, STUDY.stiffness_assumed)
    init = jax.jit(lambda p: _step.init_batch(ROBOT, schedule, p, ERRORS, SETTINGS)[0])
    run = jax.jit(
        lambda p, st, l: _step.step(ROBOT, schedule, SETTINGS, ERRORS, STUDY.thresholds, p, st, l)
    )
    return params, init, run


@jax.jit
def _independent(l0, k, position, rotation):
    """The damped, energy-decreasing FK from a pose, with a small trust region and a tight
    tolerance: an independent solve of the nearest equilibrium."""
    return jax.vmap(
        lambda a, b, p, r: cj.solve_equilibrium(
            ROBOT,
            a,
            Pose(p, r),
            b,
            tol=1e-11,
            rtol=0.0,
            max_iter=400,
            max_translation=DAMPED_STEP,
        )
    )(l0, k, position, rotation)


def test_a_jump_that_slackens_every_cable_drops_to_the_near_equilibrium():
    """Mechanism (b): after the jump every cable is slack at the old pose (zero stiffness
    matrix). The solve still finds the equilibrium the continuation reaches, about the
    length of the jump lower, within 1e-9 m of an independent damped solve and of a fine
    continuation (100 pieces, each by Newton from the last)."""
    pose0 = cj.make_pose([0.2, -0.1, 2.0])
    tau = cj.optimal_tensions(ROBOT, pose0).tensions
    l0_before = cj.rest_length_command(ROBOT, pose0, tau)
    k = ROBOT.stiffness
    eq0 = cj.solve_equilibrium(ROBOT, l0_before, pose0, tol=1e-12, rtol=0.0)
    stretch = np.asarray(eq0.lengths - l0_before)
    assert bool(eq0.taut.all()) and stretch.max() < 1e-3
    l0_after = l0_before + 2.0 * stretch.max() + jnp.linspace(0.0, 2e-4, 8)
    at_old = cj.static_terms(ROBOT, l0_after, k, eq0.pose)
    assert not bool(at_old.taut.any())  # every cable slack at the old pose

    batch = lambda x: jnp.asarray(x)[None]  # noqa: E731
    solved, reason, _, _ = jax.jit(
        lambda a, b, p, r, lb, tb: _step._solve_batch(
            ROBOT, a, b, Pose(p, r), SETTINGS, jump_from=(lb, tb)
        )
    )(
        batch(l0_after),
        batch(k),
        batch(eq0.position),
        batch(eq0.rotation),
        batch(l0_before),
        batch(eq0.taut),
    )
    assert bool(solved.converged[0]) and int(reason[0]) == 0
    ref = _independent(batch(l0_after), batch(k), batch(eq0.position), batch(eq0.rotation))
    assert bool(ref.converged[0]) and bool(ref.stable[0])
    gap = float(jnp.linalg.norm(solved.pose.position[0] - ref.position[0]))
    assert gap <= 1e-9, gap
    drop = float(eq0.position[2] - solved.pose.position[0, 2])
    assert 0.5 * stretch.max() < drop < 0.05, drop

    def piece(pose, lam):
        l0 = l0_before + lam * (l0_after - l0_before)
        p = cj.solve_equilibrium(ROBOT, l0, pose, tol=1e-11, rtol=0.0, max_translation=1e-4)
        return p.pose, p.converged

    fine, ok = jax.lax.scan(jax.jit(piece), eq0.pose, jnp.linspace(0.01, 1.0, 100))
    assert bool(ok.all())
    gap_fine = float(jnp.linalg.norm(solved.pose.position[0] - fine.position))
    assert gap_fine <= 1e-9, gap_fine


def test_the_lost_samples_of_the_quick_study_keep_their_branch():
    """Mechanism (a): the samples of the README's main job (seed 0) that the engine used to
    lose (ids 8, 31, 35, 38, 50, 64), replayed through the engine's step past the period
    each was lost in: every period converges, and both its equilibria (after the jump at the
    measurement, at the end of the period) are within 1e-9 m of the independent damped FK
    from the pose before (the equilibrium the platform settles in, on its branch)."""
    params, init, run = _replay()
    state = init(params)
    k = params.stiffness
    worst_jump, worst_end, checked = 0.0, 0.0, 0
    last = max(LOST_BEFORE.values()) + 5
    for l in range(last):
        state, out = run(params, state, jnp.asarray(l))
        assert bool(out.converged.all()), f"period {l}: not converged"
        near_loss = any(abs(l - v) <= 3 for v in LOST_BEFORE.values())
        if not (near_loss or bool(out.rescued.any()) or l % 97 == 0):
            continue
        jump = _independent(out.l0_start, k, out.before.position, out.before.rotation)
        end = _independent(out.l0, k, out.start.position, out.start.rotation)
        assert bool(jump.converged.all()) and bool(end.converged.all())
        worst_jump = max(
            worst_jump, float(jnp.max(jnp.linalg.norm(out.start.position - jump.position, axis=-1)))
        )
        worst_end = max(
            worst_end, float(jnp.max(jnp.linalg.norm(out.position - end.position, axis=-1)))
        )
        checked += 1
    assert checked > 40
    assert worst_jump <= 1e-9, worst_jump
    assert worst_end <= 1e-9, worst_end
    assert np.isfinite(np.asarray(state.position)).all()


@pytest.fixture(scope="module")
def quick_256():
    return cj.run_montecarlo(
        STUDY, 256, jax.random.key(0), chunk_steps=500, progress=False, trace_samples=()
    )


def test_256_samples_of_the_shipped_reading_lose_none(quick_256):
    """256 samples x 3 s of the shipped case-2 reading: no sample lost, every FK solve
    converged, the bands count every sample alive at every instant."""
    r = quick_256
    p = r.per_sample
    assert int(p.lost.sum()) == 0 and int(p.lost_steps.sum()) == 0
    assert (p.loss_reason == "").all() and p.lost_at_s.isna().all()
    assert int(p.not_converged_steps.sum()) == 0 and r.flag_counts["not_converged"] == 0
    assert np.isfinite(p.max_position_error_m).all()
    assert (r.bands.n_alive == 256).all()
    # the physics of the reading: the jumps make cables go slack and taut many times
    assert float(p.configuration_changes.mean()) > 100


def test_a_real_loss_is_reported_with_when_why_and_how_far():
    """Rest lengths that jump by up to 1.5 m at the first measurement: the platform would
    have to fall far beyond `branch_radius`. The sample is lost at the end of that period
    (t = 2 dt2), with the reason, and never continued on a far branch."""
    errors = dataclasses.replace(ERRORS, low=0.5, high=1.5, unit="m")
    settings = SETTINGS.replace(duration=0.01)
    study = dataclasses.replace(STUDY, settings=settings, error_model=errors)
    r = cj.run_montecarlo(study, 4, jax.random.key(1), chunk_steps=10, progress=False)
    p = r.per_sample
    assert p.lost.all()
    np.testing.assert_allclose(p.lost_at_s, 2 * settings.timing.dt2, rtol=1e-12)
    assert set(p.loss_reason) <= {"fold", "no_equilibrium"}
    folds = p[p.loss_reason == "fold"]
    assert (folds.loss_distance_m > settings.solver.branch_radius).all()
    assert p.max_position_error_m.isna().all()  # its figures are not silently finite
    assert (r.bands.n_alive == 0).all() or (r.bands.groupby("t_s").n_alive.max().iloc[-1] == 0)


def test_the_carried_factor_gives_the_jumps_of_a_freshly_formed_matrix():
    """The jump's tangent predictor reuses the Cholesky factor of the stiffness matrix the
    previous period's last Newton iteration formed (`SimState.factor`) instead of forming the
    matrix again at the pose before the jump. That factor is the stiffness matrix of the
    pose before the jump up to the last Newton step, which is small (relative difference
    under 1e-6; 9e-11 measured), and the equilibria after the jumps are those the predictor
    of a freshly formed matrix reaches: within 1e-11 m (both are equilibria to `newton_tol`,
    whose poses differ by at most about the residual over the smallest stiffness eigenvalue,
    1e-9 N / 300 N/m), with the same cable configurations, over 300 periods of the 6
    samples of LOST_BEFORE (the step program shared with the test above)."""
    from cdpr_jax.physics.newton_rows import unpack_factor

    params, init, run = _replay()
    state = init(params)
    n = params.stiffness.shape[0]
    fresh = jax.jit(
        lambda a, b, p, r, lb, tb: _step._solve_batch(
            ROBOT, a, b, Pose(p, r), SETTINGS, jump_from=(lb, tb)
        )
    )
    k = params.stiffness
    hessian = jax.jit(jax.vmap(lambda a, b, p, r: cj.static_terms(ROBOT, a, b, Pose(p, r)).hessian))
    worst_gap, worst_matrix, changes = 0.0, 0.0, 0
    for l in range(300):
        state, out = run(params, state, jnp.asarray(l))
        assert bool(out.converged.all()), f"period {l}: not converged"
        # the factor the next jump will use, against the matrix at the pose it starts from
        low = unpack_factor(np.asarray(state.factor))
        lower = np.zeros((n, 6, 6))
        for i in range(6):
            for j in range(i + 1):
                lower[:, i, j] = low[i][j]
        carried = lower @ np.swapaxes(lower, 1, 2)
        h = np.asarray(hessian(out.l0, k, state.position, state.rotation))
        h = 0.5 * (h + np.swapaxes(h, 1, 2))
        rel = np.linalg.norm(carried - h, axis=(1, 2)) / np.linalg.norm(h, axis=(1, 2))
        worst_matrix = max(worst_matrix, float(rel.max()))
        if l == 0:
            continue
        # the jump at the start of period l, solved again with the matrix formed afresh
        before = out.before
        again, reason, _, _ = fresh(
            out.l0_start, k, before.position, before.rotation, out.l0_before, before.taut
        )
        assert bool(again.converged.all()) and not bool(reason.any())
        gap = jnp.linalg.norm(again.pose.position - out.start.position, axis=-1)
        worst_gap = max(worst_gap, float(gap.max()))
        np.testing.assert_array_equal(np.asarray(again.terms.taut), np.asarray(out.start.taut))
        changes += int(np.sum(np.asarray(out.start.taut) != np.asarray(before.taut)))
    assert changes > 50  # the jumps change cable configurations: the hard case is there
    assert worst_matrix <= 1e-6, worst_matrix
    assert worst_gap <= 1e-11, worst_gap
