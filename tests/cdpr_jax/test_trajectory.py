"""Desired trajectories: geometry, time laws, via points, orientation interpolation."""

import numpy as np
import pytest

from cdpr_jax.control.trajectory import (
    TRAJECTORIES,
    Circle,
    Line,
    ViaPoints,
    make_trajectory,
    matrix_to_rotvec,
    rotvec_to_matrix,
    time_law_progress,
)


def _rot(axis, angle):
    axis = np.asarray(axis, dtype=float)
    return rotvec_to_matrix((angle * axis / np.linalg.norm(axis))[None, :])[0]


def _speed(traj, t, h=1e-6):
    return np.linalg.norm(traj.position(t + h) - traj.position(t - h), axis=1) / (2 * h)


def _assert_rotations(r):
    eye = np.broadcast_to(np.eye(3), r.shape)
    np.testing.assert_allclose(np.swapaxes(r, 1, 2) @ r, eye, atol=1e-13, err_msg="R^T R")
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-13, err_msg="det")


@pytest.mark.parametrize("time_law", ["constant", "quintic"])
@pytest.mark.parametrize("normal", [(0, 0, 1), (1, 0, 0), (1, 2, -0.5)])
def test_circle_points_lie_on_the_circle(time_law, normal):
    c = Circle(centre=(0.3, -0.2, 2.0), radius=1.2, period=8.0, normal=normal, time_law=time_law)
    t = np.linspace(0.0, c.duration, 101)
    p = c.position(t)
    assert p.shape == (101, 3)
    d = p - c.centre[None, :]
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.2, rtol=1e-14, err_msg="radius")
    np.testing.assert_allclose(d @ n, 0.0, atol=1e-14, err_msg="plane")
    np.testing.assert_allclose(p[0], p[-1], atol=1e-14, err_msg="closed after 1 revolution")


def test_paper_circle_start_and_direction():
    c = make_trajectory("circle", centre=(0, 0, 2), radius=1.0, period=10.0)
    p = c.position(np.array([0.0, 2.5, 5.0]))
    np.testing.assert_allclose(p, [[1, 0, 2], [0, 1, 2], [-1, 0, 2]], atol=1e-14)
    c = Circle(centre=(0, 0, 2), radius=1.0, period=10.0, start_angle=np.pi / 2)
    np.testing.assert_allclose(c.position(np.array([0.0])), [[0, 1, 2]], atol=1e-14)


def test_circle_in_plane_axis_option():
    c = Circle(centre=(0, 0, 0), radius=2.0, period=1.0, in_plane_axis=(0, 1, 0.3))
    np.testing.assert_allclose(c.position(np.array([0.0])), [[0, 2, 0]], atol=1e-14)


def test_constant_circle_is_periodic_at_constant_speed():
    c = Circle(centre=(0, 0, 2), radius=1.0, period=4.0, revolutions=2.5)
    assert c.duration == pytest.approx(10.0)
    t = np.linspace(0.1, 5.9, 50)
    np.testing.assert_allclose(c.position(t + c.period), c.position(t), atol=1e-13)
    np.testing.assert_allclose(_speed(c, t), 2 * np.pi / 4.0, rtol=1e-8)
    # "constant" starts at full speed (documented): one-sided difference at t = 0.
    h = 1e-7
    v0 = np.linalg.norm(c.position(np.array([h])) - c.position(np.array([0.0]))) / h
    assert v0 == pytest.approx(2 * np.pi / 4.0, rel=1e-6)


def test_quintic_circle_is_rest_to_rest():
    c = Circle(centre=(0, 0, 2), radius=1.0, period=4.0, time_law="quintic")
    h = 1e-6
    ends = np.array([h, c.duration - h])
    assert np.all(_speed(c, ends, h) < 1e-8)
    mid = np.array([c.duration / 2])
    # Peak angular speed of the quintic is 15/8 times the mean.
    assert _speed(c, mid)[0] == pytest.approx(15 / 8 * 2 * np.pi / 4.0, rel=1e-8)


def test_time_law_progress():
    tau = np.linspace(0.0, 1.0, 11)
    np.testing.assert_array_equal(time_law_progress("constant", tau), tau)
    s = time_law_progress("quintic", tau)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.diff(s) > 0)
    np.testing.assert_array_equal(time_law_progress("quintic", np.array([-1.0, 2.0])), [0, 1])
    with pytest.raises(ValueError, match="time_law"):
        time_law_progress("cubic", tau)


@pytest.mark.parametrize("time_law", ["constant", "quintic"])
def test_line_endpoints_and_straightness(time_law):
    line = Line(start=(0, 0, 1), end=(1, 2, 2), duration=3.0, time_law=time_law)
    t = np.linspace(0.0, 3.0, 31)
    p = line.position(t)
    np.testing.assert_allclose(p[0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(p[-1], [1, 2, 2], atol=1e-15)
    direction = np.array([1.0, 2.0, 1.0]) / np.sqrt(6.0)
    off_line = (p - line.start) - ((p - line.start) @ direction)[:, None] * direction[None, :]
    np.testing.assert_allclose(off_line, 0.0, atol=1e-14)
    # Outside [0, duration] the end poses are held.
    np.testing.assert_allclose(line.position(np.array([-1.0, 4.0])), p[[0, -1]], atol=0)


def test_quintic_line_is_rest_to_rest():
    line = Line(start=(0, 0, 1), end=(1, 2, 2), duration=3.0)
    assert np.all(_speed(line, np.array([1e-6, 3.0 - 1e-6])) < 1e-8)


@pytest.mark.parametrize("interpolation", ["quintic", "cubic"])
def test_via_points_are_hit_at_their_times(interpolation):
    pts = np.array([[0, 0, 2], [1, 0, 2], [1, 1, 2.5], [0, 1, 2], [0, 0, 2]], dtype=float)
    times = np.array([0.5, 1.5, 2.0, 3.5, 4.0])
    v = ViaPoints(points=pts, times=times, interpolation=interpolation)
    assert v.duration == 4.0
    np.testing.assert_allclose(v.position(times), pts, atol=1e-14)
    np.testing.assert_allclose(v.position(np.array([0.0, 0.2])), pts[[0, 0]], atol=0)
    # Zero velocity at both ends: one-sided differences ~ acceleration * h / 2.
    h = 1e-7
    assert np.linalg.norm(v.position(np.array([0.5 + h]))[0] - pts[0]) / h < 1e-5
    assert np.linalg.norm(v.position(np.array([4.0 - h]))[0] - pts[-1]) / h < 1e-5


def test_quintic_via_points_stop_at_each_point_cubic_does_not():
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    times = np.array([0.0, 1.0, 2.0])
    quintic = ViaPoints(points=pts, times=times, interpolation="quintic")
    cubic = ViaPoints(points=pts, times=times, interpolation="cubic")
    assert _speed(quintic, np.array([1.0]))[0] < 1e-6
    assert _speed(cubic, np.array([1.0]))[0] == pytest.approx(1.5, rel=1e-6)


def test_cubic_via_points_are_c2():
    pts = np.array([[0, 0, 2], [1, 0, 2], [1, 1, 2.5], [0, 1, 2]], dtype=float)
    v = ViaPoints(points=pts, times=np.array([0.0, 1.0, 1.5, 3.0]), interpolation="cubic")
    h = 1e-4
    for tk in (1.0, 1.5):
        left = v.position(np.array([tk - 2 * h, tk - h, tk]))
        right = v.position(np.array([tk, tk + h, tk + 2 * h]))
        acc_left = (left[2] - 2 * left[1] + left[0]) / h**2
        acc_right = (right[2] - 2 * right[1] + right[0]) / h**2
        np.testing.assert_allclose(acc_left, acc_right, atol=1e-2, err_msg=f"C2 at {tk}")


def test_rotations_constant_and_interpolated():
    r0 = _rot((0, 0, 1), 0.3)
    r1 = _rot((1, 1, 0), 0.8) @ r0
    line = Line(start=(0, 0, 1), end=(1, 0, 1), duration=2.0, orientation=r0, orientation_end=r1)
    t = np.linspace(0.0, 2.0, 21)
    r = line.rotation(t)
    assert r.shape == (21, 3, 3)
    _assert_rotations(r)
    np.testing.assert_allclose(r[0], r0, atol=1e-14)
    np.testing.assert_allclose(r[-1], r1, atol=1e-14)
    # Halfway in progress, the rotation is the geodesic midpoint.
    mid = Line((0, 0, 0), (1, 0, 0), 2.0, "constant", r0, r1).rotation(np.array([1.0]))[0]
    np.testing.assert_allclose(r0.T @ mid @ (r0.T @ mid), r0.T @ r1, atol=1e-14)
    c = Circle(centre=(0, 0, 2), radius=1.0, period=5.0, orientation=r0)
    rc = c.rotation(t)
    _assert_rotations(rc)
    np.testing.assert_allclose(rc, np.broadcast_to(r0, rc.shape), atol=0)
    v = ViaPoints(points=np.zeros((2, 3)), times=[0.0, 1.0], orientation=r0, orientation_end=r1)
    _assert_rotations(v.rotation(t / 2))
    np.testing.assert_allclose(v.rotation(np.array([1.0]))[0], r1, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 0.5, np.pi - 1e-7, np.pi])
def test_rotvec_round_trip(angle):
    axis = np.array([0.2, -0.7, 0.4]) / np.linalg.norm([0.2, -0.7, 0.4])
    r = rotvec_to_matrix((angle * axis)[None, :])[0]
    w = matrix_to_rotvec(r)
    np.testing.assert_allclose(rotvec_to_matrix(w[None, :])[0], r, atol=1e-12)
    assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-12)


def test_registry_and_validation():
    assert set(TRAJECTORIES) == {"circle", "line", "via_points"}
    line = make_trajectory("line", start=(0, 0, 0), end=(0, 0, 1), duration=1.0)
    assert isinstance(line, Line)
    with pytest.raises(ValueError, match="kind"):
        make_trajectory("spiral", radius=1.0)
    with pytest.raises(ValueError, match="radius"):
        make_trajectory("circle", centre=(0, 0, 2), radius=0.0, period=1.0)
    with pytest.raises(ValueError, match="speed"):
        make_trajectory("circle", centre=(0, 0, 2), radius=1.0, period=1.0, speed=2.0)
    with pytest.raises(ValueError, match="period"):
        make_trajectory("circle", centre=(0, 0, 2), radius=1.0)
    bad = [
        (lambda: Circle((0, 0, 2), 1.0, -1.0), "period"),
        (lambda: Circle((0, 0, 2), 1.0, 1.0, time_law="linear"), "time_law"),
        (lambda: Circle((0, 0), 1.0, 1.0), "centre"),
        (lambda: Circle((0, 0, 2), 1.0, 1.0, normal=(0, 0, 0)), "normal"),
        (lambda: Circle((0, 0, 2), 1.0, 1.0, in_plane_axis=(0, 0, 1)), "in_plane_axis"),
        (lambda: Circle((0, 0, 2), 1.0, 1.0, revolutions=0), "revolutions"),
        (lambda: Circle((0, 0, 2), 1.0, 1.0, orientation=2 * np.eye(3)), "orientation"),
        (lambda: Line((0, 0, 0), (1, 0, 0), 1.0, orientation_end=-np.eye(3)), "orientation_end"),
        (lambda: Line((0, 0, 0), (1, 0, 0), 0.0), "duration"),
        (lambda: ViaPoints(np.zeros((3, 3)), [0.0, 1.0, 1.0]), "times"),
        (lambda: ViaPoints(np.zeros((3, 3)), [0.0, 1.0]), "times"),
        (lambda: ViaPoints(np.zeros((1, 3)), [0.0]), "points"),
        (lambda: ViaPoints(np.zeros((2, 3)), [0.0, 1.0], interpolation="linear"), "interpolation"),
    ]
    for build, name in bad:
        with pytest.raises(ValueError, match=name):
            build()
