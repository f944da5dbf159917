"""The square system F(z, l0) = 0 of a cable configuration, in three number backends.

Unknowns z, shape (6 + i,) for a configuration with i taut cables (indices `taut`):

    z = (p_x, p_y, p_z, g_1, g_2, g_3, rho_k for k in taut)      [m, 1, m]

p is the platform origin (world frame). The orientation is an increment on a base rotation
R0 close to the start rotation: R = C(g) R0, with C the Cayley map of the Gibbs (Rodrigues)
vector g (world frame, g = tan(phi/2) * axis):

    C(g) = I + 2 / (1 + g.g) * ([g]x + [g]x^2)

C is rational (no transcendental function, exactly orthogonal for every real g) and regular
at g = 0, so boxes around the start pose have no parametrisation singularity. R0 is the
rotation of the unit quaternion nearest the record's float `rotation_start`, evaluated in
ball arithmetic, so every R in an enclosure is a true rotation.

Equations, shape (6 + i,): force (3, N), moment about p (3, N m), inverse kinematics (i, m^2):

    sum_k t_k d_k + w = 0,  sum_k t_k (R b_k) x (A_k - p) + (R c) x w = 0,  rho_k^2 - |d_k|^2 = 0

with d_k = A_k - p - R b_k, t_k = K_k (rho_k - l0_k) / rho_k and w = (0, 0, -mass g).
((R b) x d = (R b) x (A - p) since (R b) x (R b) = 0; the short form is tighter in intervals.)

The event function of cable j is psi_j = |d_j|^2 - l0_j^2 (m^2): same sign and same zeros as
|A_j B_j| - l0_j (taut while positive), without a square root.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mpmath
import numpy as np
from flint import arb, ctx

from ._intervals import Jet, value
from ._record import StepRecord


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a (near-)rotation matrix (3, 3), Shepperd's method."""
    tr = np.trace(r)
    cands = [tr, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        w = np.sqrt(1 + tr) / 2
        q = [
            w,
            (r[2, 1] - r[1, 2]) / (4 * w),
            (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w),
        ]
    elif k == 1:
        x = np.sqrt(1 + 2 * r[0, 0] - tr) / 2
        q = [
            (r[2, 1] - r[1, 2]) / (4 * x),
            x,
            (r[0, 1] + r[1, 0]) / (4 * x),
            (r[0, 2] + r[2, 0]) / (4 * x),
        ]
    elif k == 2:
        y = np.sqrt(1 + 2 * r[1, 1] - tr) / 2
        q = [
            (r[0, 2] - r[2, 0]) / (4 * y),
            (r[0, 1] + r[1, 0]) / (4 * y),
            y,
            (r[1, 2] + r[2, 1]) / (4 * y),
        ]
    else:
        z = np.sqrt(1 + 2 * r[2, 2] - tr) / 2
        q = [
            (r[1, 0] - r[0, 1]) / (4 * z),
            (r[0, 2] + r[2, 0]) / (4 * z),
            (r[1, 2] + r[2, 1]) / (4 * z),
            z,
        ]
    q = np.array(q, dtype=float)
    return q / np.linalg.norm(q)


def quaternion_matrix(q: Sequence, one) -> list[list]:
    """Rotation matrix (3x3 nested lists) of the quaternion q / |q| in q's number type."""
    w, x, y, z = q
    n = w * w + x * x + y * y + z * z
    s = (one + one) / n
    return [
        [one - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), one - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), one - s * (x * x + y * y)],
    ]


def cayley(g: Sequence, one) -> list[list]:
    """C(g) (3x3 nested lists) for a Gibbs vector g (3,) of any number / Jet type."""
    g1, g2, g3 = g
    gg = g1 * g1 + g2 * g2 + g3 * g3
    f = (one + one) / (gg + one)
    # [g]x + [g]x^2 = [g]x + g g^T - (g.g) I
    m = [
        [g1 * g1 - gg, g1 * g2 - g3, g1 * g3 + g2],
        [g1 * g2 + g3, g2 * g2 - gg, g2 * g3 - g1],
        [g1 * g3 - g2, g2 * g3 + g1, g3 * g3 - gg],
    ]
    return [[(m[i][j] * f + one) if i == j else m[i][j] * f for j in range(3)] for i in range(3)]


def matvec(m, v):
    return [m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)]


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


@dataclasses.dataclass
class _Constants:
    one: object
    a: list  # (m, 3)
    b0: list  # (m, 3) R0 b_k
    c0: list  # (3,) R0 c
    k: list  # (m,)
    weight: object  # mass * g, N
    r0: list  # (3, 3)


class System:
    """F(z, l0) = 0 for one record's robot, base rotation and a cable configuration.

    `taut` is a tuple of cable indices; `n = 6 + len(taut)` is the number of unknowns.
    """

    def __init__(self, record: StepRecord, taut: Sequence[int], path=None):
        from ._paths import TimePath

        self.record = record
        self.taut = tuple(int(k) for k in taut)
        self.m = record.n_cables
        self.n = 6 + len(self.taut)
        self.quat = quaternion_from_matrix(np.asarray(record.rotation_start))
        self.path = TimePath(record) if path is None else path
        self._cache: dict = {}

    def with_taut(self, taut: Sequence[int]) -> System:
        other = System.__new__(System)
        other.record, other.m, other.quat = self.record, self.m, self.quat
        other.taut = tuple(int(k) for k in taut)
        other.n = 6 + len(other.taut)
        other.path = self.path
        other._cache = self._cache
        return other

    def with_path(self, path) -> System:
        """The same configuration and chart with another rest-length path (`_paths`)."""
        other = self.with_taut(self.taut)
        other.path = path
        return other

    def pose_point(self, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """z (n,) at a float pose (position (3,) m, rotation (3, 3)) in this system's chart."""
        rel = np.asarray(rotation) @ self.rotation_base_float().T
        return self.point_from_pose(np.asarray(position, dtype=float), gibbs_from_matrix(rel))

    def constants(self, kind: str) -> _Constants:
        """Constants in a backend: 'float', 'arb' (at the current ctx.prec) or 'mp'."""
        key = (kind, ctx.prec if kind == "arb" else mpmath.mp.prec if kind == "mp" else 0)
        if key in self._cache:
            return self._cache[key]
        conv = {"float": float, "arb": arb, "mp": mpmath.mpf}[kind]
        rec = self.record
        one = conv(1.0)
        r0 = quaternion_matrix([conv(float(q)) for q in self.quat], one)
        a = [[conv(float(x)) for x in row] for row in rec.exit_points]
        b0 = [matvec(r0, [conv(float(x)) for x in row]) for row in rec.platform_points]
        c0 = matvec(r0, [conv(float(x)) for x in rec.centre_of_mass])
        k = [conv(float(x)) for x in rec.stiffness]
        weight = conv(float(rec.mass)) * conv(float(rec.gravity))
        out = _Constants(one, a, b0, c0, k, weight, r0)
        self._cache[key] = out
        return out

    def start_point(self) -> np.ndarray:
        """z (n,) at the record's float start pose (g = 0 up to the R0 rounding)."""
        return self.pose_point(self.record.position_start, self.record.rotation_start)

    def point_from_pose(self, p: np.ndarray, g: np.ndarray) -> np.ndarray:
        c = self.constants("float")
        r = matmul(cayley(list(g), 1.0), c.r0)
        rho = []
        for k in self.taut:
            rb = matvec(r, list(self.record.platform_points[k]))
            d = np.asarray(self.record.exit_points[k]) - p - np.asarray(rb)
            rho.append(float(np.linalg.norm(d)))
        return np.concatenate([p, g, rho])

    def rotation_base_float(self) -> np.ndarray:
        return np.array(self.constants("float").r0)

    def residual(self, z: Sequence, l0: Sequence, kind: str) -> list:
        """F (n,) at z (n,) and rest lengths l0 (m,); entries numbers or Jets."""
        c = self.constants(kind)
        p = z[0:3]
        rot = cayley(z[3:6], c.one)
        zero = c.one * 0
        force = [zero, zero, zero - c.weight]
        rc = matvec(rot, c.c0)
        # (R c) x w with w = (0, 0, -W)
        moment = [rc[1] * (zero - c.weight), rc[0] * c.weight, zero]
        ik = []
        for idx, k in enumerate(self.taut):
            rho = z[6 + idx]
            rb = matvec(rot, c.b0[k])
            ap = [c.a[k][0] - p[0], c.a[k][1] - p[1], c.a[k][2] - p[2]]
            d = [ap[0] - rb[0], ap[1] - rb[1], ap[2] - rb[2]]
            t = (rho - l0[k]) * c.k[k] / rho
            mo = cross(rb, ap)
            for i in range(3):
                force[i] = force[i] + d[i] * t
                moment[i] = moment[i] + mo[i] * t
            ik.append(rho * rho - (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))
        return force + moment + ik

    def psi(self, z: Sequence, l0: Sequence, j: int, kind: str):
        """Event function psi_j = |A_j - B_j|^2 - l0_j^2 (m^2) at z for cable j."""
        c = self.constants(kind)
        p = z[0:3]
        rot = cayley(z[3:6], c.one)
        rb = matvec(rot, c.b0[j])
        d = [c.a[j][i] - p[i] - rb[i] for i in range(3)]
        return d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - l0[j] * l0[j]

    def rotation(self, g: Sequence, kind: str) -> list[list]:
        """R = C(g) R0 (3x3 nested lists) in a backend."""
        c = self.constants(kind)
        return matmul(cayley(g, c.one), c.r0)

    # -- float backend -----------------------------------------------------------------
    def float_residual_jacobian(self, z: np.ndarray, l0: np.ndarray):
        """(F (n,), J (n, n)) in float64 at z (n,), l0 (m,)."""
        jets = Jet.variables([float(x) for x in z])
        out = self.residual(jets, [float(x) for x in l0], "float")
        f = np.array([value(e) for e in out])
        jac = np.array([e.g if isinstance(e, Jet) else np.zeros(self.n) for e in out])
        return f, jac


def matmul(a, b):
    return [
        [a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
        for i in range(3)
    ]


def gibbs_from_matrix(r: np.ndarray) -> np.ndarray:
    """Gibbs vector g (3,) of a rotation matrix with trace > -1 (float)."""
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v / (1.0 + np.trace(r))
