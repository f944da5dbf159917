"""Vmapped FK solves per second on CoGiRo (1, 1024, 8192 problems) next to a NumPy loop.

Run: python benchmarks/bench_fk.py
"""

import argparse
import time
from pathlib import Path

import cdpr_jax as cj

cj.disable_ynn_fusions()  # before jax is imported: jaxlib reads XLA_FLAGS when it loads

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cdpr_jax.baseline.numpy_step import terms  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main():
    robot = cj.load_robot(ROOT / "configs" / "robots" / "cogiro.yaml")
    pose = cj.make_pose([0.0, 0.0, 2.0])
    tau = cj.optimal_tensions(robot, pose).tensions
    l0 = cj.rest_length_command(robot, pose, tau)
    solve = jax.jit(jax.vmap(lambda a, p: cj.solve_equilibrium(robot, a, p)))
    print(
        f"jax {jax.__version__}, device {jax.devices()[0].device_kind} x{jax.local_device_count()}"
    )
    rng = np.random.default_rng(0)
    for n in (1, 1024, 8192):
        l0s = l0[None, :] + jnp.asarray(rng.uniform(-1e-4, 1e-4, (n, 8)))
        starts = cj.Pose(jnp.tile(pose.position, (n, 1)), jnp.tile(pose.rotation, (n, 1, 1)))
        jax.block_until_ready(solve(l0s, starts))
        t = time.perf_counter()
        eq = jax.block_until_ready(solve(l0s, starts))
        dt = time.perf_counter() - t
        assert bool(jnp.all(eq.converged))
        print(
            f"  JAX damped Newton FK, {n:>5} problems: {n / dt:10.4g} solves/s "
            f"(mean {float(eq.iterations.mean()):.1f} iterations)"
        )
    a, b = np.asarray(robot.exit_points), np.asarray(robot.platform_points)
    mg = float(robot.mass * robot.gravity)
    k = np.asarray(robot.stiffness)[None]
    t = time.perf_counter()
    n = 200
    for _ in range(n):
        p, rot = np.array([[0.0, 0.0, 2.0]]), np.eye(3)[None]
        l0i = np.asarray(l0)[None] + rng.uniform(-1e-4, 1e-4, (1, 8))
        for _ in range(4):
            res, h, _ = terms(a, b, mg, l0i, k, p, rot)
            dx = np.linalg.solve(h, res[..., None])[..., 0]
            p = p + dx[:, :3]
            from cdpr_jax.baseline.numpy_step import _expm

            rot = _expm(dx[:, 3:]) @ rot
    print(
        f"  NumPy loop, same Newton (4 iterations): {n / (time.perf_counter() - t):10.4g} solves/s"
    )


if __name__ == "__main__":
    argparse.ArgumentParser(description=__doc__.split("\n")[0]).parse_args()  # --help; no options
    main()
