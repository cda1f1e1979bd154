"""Loop-closure kinematics of the 5R chain in the paper's model labels (Eqs. 4-7).

All functions take the model joint angles ``theta = (theta1, theta2, theta3, theta4)`` (rad) and
the model link lengths ``lengths = (l1, l2, l3, l4, l5)`` (m) of a contact case, and work in the
frame x'y' attached to link 3 with its origin at the pivot (paper-conventions.md):
chain A is pivot -> link 2 (at theta2) -> link 1 (at theta1 + theta2); chain B is (l3, 0) ->
link 4 (at theta3) -> link 5 (at theta3 + theta4). The loop closes where the tips meet.
Eq. (5) is read without its l3 term (paper-conventions.md, erratum).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fivebar_ros.errors import ClosureError, InputError

#: index pairs of theta (0-based) that can be the two independent joints of the shape
INDEPENDENT_PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


def _check(theta: np.ndarray, n: int = 4, what: str = "theta") -> np.ndarray:
    arr = np.asarray(theta, dtype=float)
    if arr.shape != (n,):
        raise InputError(f"{what} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def chain_points(theta: np.ndarray, lengths: np.ndarray) -> dict[str, np.ndarray]:
    """Vertices of the loop in x'y' (m): pivot, theta1 joint, tip of chain A, far end of link 3,
    theta4 joint and tip of chain B (the coupling when the loop is closed)."""
    t1, t2, t3, t4 = theta
    l1, l2, l3, l4, l5 = lengths
    v1 = np.array([l2 * math.cos(t2), l2 * math.sin(t2)])
    tip_a = v1 + [l1 * math.cos(t1 + t2), l1 * math.sin(t1 + t2)]
    v3 = np.array([l3, 0.0])
    v4 = v3 + [l4 * math.cos(t3), l4 * math.sin(t3)]
    tip_b = v4 + [l5 * math.cos(t3 + t4), l5 * math.sin(t3 + t4)]
    return {"pivot": np.zeros(2), "theta1": v1, "tip_a": tip_a, "theta3": v3, "theta4": v4, "tip_b": tip_b}


def closure_residual(theta: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Eqs. (4)-(5): tip of chain A minus tip of chain B in x'y' (m); zero when the loop closes."""
    t1, t2, t3, t4 = theta
    l1, l2, l3, l4, l5 = lengths
    return np.array([
        l1 * math.cos(t1 + t2) + l2 * math.cos(t2) - l3 - l5 * math.cos(t3 + t4) - l4 * math.cos(t3),
        l1 * math.sin(t1 + t2) + l2 * math.sin(t2) - l5 * math.sin(t3 + t4) - l4 * math.sin(t3),
    ])


def psi(theta: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Eq. (7): the 2x5 constraint Jacobian ``Psi`` with ``Psi q_dot = 0``, q = (theta1..4, phi).

    Eq. (6) reads ``J_A (th1, th2)' = J_B (th3, th4)'``, so ``Psi = (j_A1, j_A2, -j_B1, -j_B2, 0)``:
    the derivative of :func:`closure_residual`. The phi column is zero because x'y' turns with link 3.
    """
    t1, t2, t3, t4 = theta
    l1, l2, _l3, l4, l5 = lengths
    s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
    s34, c34 = math.sin(t3 + t4), math.cos(t3 + t4)
    s2, c2, s3, c3 = math.sin(t2), math.cos(t2), math.sin(t3), math.cos(t3)
    return np.array([
        [-l1 * s12, -l1 * s12 - l2 * s2, l5 * s34 + l4 * s3, l5 * s34, 0.0],
        [l1 * c12, l1 * c12 + l2 * c2, -l5 * c34 - l4 * c3, -l5 * c34, 0.0],
    ])


def psi_dot_qdot(theta: np.ndarray, theta_dot: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``Psi_dot q_dot`` of Eq. (13) (m/s^2): the loop-closure acceleration at zero q_ddot."""
    t1, t2, t3, t4 = theta
    d1, d2, d3, d4 = theta_dot
    l1, l2, _l3, l4, l5 = lengths
    w12, w34 = d1 + d2, d3 + d4
    return np.array([
        -l1 * math.cos(t1 + t2) * w12**2 - l2 * math.cos(t2) * d2**2
        + l5 * math.cos(t3 + t4) * w34**2 + l4 * math.cos(t3) * d3**2,
        -l1 * math.sin(t1 + t2) * w12**2 - l2 * math.sin(t2) * d2**2
        + l5 * math.sin(t3 + t4) * w34**2 + l4 * math.sin(t3) * d3**2,
    ])


def closure_floats(theta: Sequence[float], theta_dot: Sequence[float], lengths: Sequence[float]
                   ) -> tuple[float, ...]:
    """:func:`closure_terms` as 14 plain floats, for the hot paths that assemble their own arrays:
    ``(c_x, c_y, Psi row 0 (5), Psi row 1 (5), (Psi_dot q_dot)_x, (Psi_dot q_dot)_y)``.

    Takes Python floats (``ndarray.tolist()``): the same IEEE operations on numpy scalars cost ~5x more.
    """
    t1, t2, t3, t4 = theta[0], theta[1], theta[2], theta[3]
    d1, d2, d3, d4 = theta_dot[0], theta_dot[1], theta_dot[2], theta_dot[3]
    l1, l2, l3, l4, l5 = lengths
    s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
    s34, c34 = math.sin(t3 + t4), math.cos(t3 + t4)
    s2, c2, s3, c3 = math.sin(t2), math.cos(t2), math.sin(t3), math.cos(t3)
    w12, w34 = (d1 + d2) ** 2, (d3 + d4) ** 2
    a1s, a1c, a2s, a2c = l1 * s12, l1 * c12, l2 * s2, l2 * c2
    b5s, b5c, b4s, b4c = l5 * s34, l5 * c34, l4 * s3, l4 * c3
    d22, d33 = d2 * d2, d3 * d3
    return (a1c + a2c - l3 - b5c - b4c, a1s + a2s - b5s - b4s,
            -a1s, -a1s - a2s, b5s + b4s, b5s, 0.0, a1c, a1c + a2c, -b5c - b4c, -b5c, 0.0,
            -a1c * w12 - a2c * d22 + b5c * w34 + b4c * d33, -a1s * w12 - a2s * d22 + b5s * w34 + b4s * d33)


def closure_terms(theta: np.ndarray, theta_dot: np.ndarray, lengths: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(residual, Psi, Psi_dot q_dot) in one pass: the same values as :func:`closure_residual`,
    :func:`psi` and :func:`psi_dot_qdot`, with the trigonometry computed once (hot path)."""
    th = theta.tolist() if isinstance(theta, np.ndarray) else [float(v) for v in theta]
    thd = theta_dot.tolist() if isinstance(theta_dot, np.ndarray) else [float(v) for v in theta_dot]
    lf = tuple(lengths.tolist()) if isinstance(lengths, np.ndarray) else tuple(float(v) for v in lengths)
    flat = np.array(closure_floats(th, thd, lf))
    return flat[0:2], flat[2:12].reshape(2, 5), flat[12:14]


def _edges(theta: np.ndarray, lengths: np.ndarray) -> list[complex]:
    """The loop as five edge vectors (complex, x'y'): pivot -> th1 joint -> tip -> th4 -> th3 -> pivot."""
    t1, t2, t3, t4 = theta
    l1, l2, l3, l4, l5 = lengths
    return [l2 * complex(math.cos(t2), math.sin(t2)),
            l1 * complex(math.cos(t1 + t2), math.sin(t1 + t2)),
            -l5 * complex(math.cos(t3 + t4), math.sin(t3 + t4)),
            -l4 * complex(math.cos(t3), math.sin(t3)),
            complex(-l3, 0.0)]


def _pieces(pair: tuple[int, int]) -> tuple[list[list[int]], list[int]]:
    """Group the four moving edges into rigid pieces given the independent joints of ``pair``.

    Knowing theta1 (index 0) rigidly joins edges 0 and 1, theta4 (index 3) joins edges 2 and 3;
    knowing theta2 (1) fixes edge 0 in x'y', theta3 (2) fixes edge 3. Returns (free pieces, fixed edges).
    """
    groups: list[list[int]] = [[0], [1], [2], [3]]
    if 0 in pair:
        groups = [[0, 1], [2], [3]] if 3 not in pair else [[0, 1], [2, 3]]
    elif 3 in pair:
        groups = [[0], [1], [2, 3]]
    fixed_edges = [e for e, j in ((0, 1), (3, 2)) if j in pair]
    free = [g for g in groups if not any(e in fixed_edges for e in g)]
    fixed = [e for g in groups if any(e in fixed_edges for e in g) for e in g]
    return free, fixed


def assembly_mode(theta: np.ndarray, pair: tuple[int, int], lengths: np.ndarray) -> int:
    """+1 or -1: which of the two closures of :func:`solve_closure` ``theta`` is, for ``pair``."""
    edges = _edges(_check(theta), lengths)
    free, _fixed = _pieces(pair)
    a = sum(edges[e] for e in free[0])
    b = sum(edges[e] for e in free[1])
    cross = (a.conjugate() * (a + b)).imag  # > 0: w = a + b lies counter-clockwise of a
    return 1 if cross <= 0.0 else -1


def solve_closure(values: tuple[float, float], pair: tuple[int, int], lengths: np.ndarray,
                  mode: int = 1, template: np.ndarray | None = None) -> np.ndarray:
    """The dependent joints from two independent ones, in closed form (a triangle of two rigid pieces).

    ``pair`` are 0-based theta indices (e.g. (1, 3) for theta2, theta4 of Fig. 8), ``values`` their
    angles (rad), ``mode`` (+1/-1) the assembly mode (see :func:`assembly_mode`; the regular pentagon
    is +1 for every pair). Raises :class:`ClosureError` naming the values when no closure exists
    (Fig. 8, area c). Returns theta (4,) with angles wrapped to [0, 2pi).
    """
    if tuple(sorted(pair)) not in INDEPENDENT_PAIRS:
        raise ClosureError(f"independent pair {pair} is not two distinct theta indices of 0..3")
    if mode not in (1, -1):
        raise ClosureError(f"assembly mode must be +1 or -1, got {mode!r}")
    vals = {pair[0]: float(values[0]), pair[1]: float(values[1])}
    pair = (min(pair), max(pair))
    if not all(math.isfinite(v) for v in vals.values()):
        raise InputError(f"independent joint values must be finite, got {values}")
    # a trial theta with the known joints set and the unknown ones at 0 gives each piece's shape
    trial = np.zeros(4) if template is None else np.array(template, dtype=float)
    for i, v in vals.items():
        trial[i] = v
    edges = _edges(trial, lengths)
    free, fixed = _pieces(pair)
    w = -(sum(edges[e] for e in fixed) + edges[4])
    a0 = sum(edges[e] for e in free[0])
    b0 = sum(edges[e] for e in free[1])
    la, lb, lw = abs(a0), abs(b0), abs(w)
    if min(la, lb, lw) < 1e-12:
        raise ClosureError(f"theta{pair[0] + 1}, theta{pair[1] + 1} = {values} put the two free pieces "
                           "on one point or fold a piece to zero length (singular)")
    cos_g = (la * la + lw * lw - lb * lb) / (2.0 * la * lw)
    if not -1.0 <= cos_g <= 1.0:
        raise ClosureError(f"theta{pair[0] + 1}, theta{pair[1] + 1} = {[round(v, 6) for v in values]} rad "
                           f"cannot close the loop (pieces {la:.4f} m and {lb:.4f} m, gap {lw:.4f} m)")
    gamma = math.acos(cos_g)
    a_dir = math.atan2(w.imag, w.real) + mode * gamma
    rot_a = a_dir - math.atan2(a0.imag, a0.real)
    a = la * complex(math.cos(a_dir), math.sin(a_dir))
    b = w - a
    rot_b = math.atan2(b.imag, b.real) - math.atan2(b0.imag, b0.real)
    # absolute edge angles -> joint angles
    ang = [math.atan2(e.imag, e.real) for e in edges[:4]]
    for piece, rot in ((free[0], rot_a), (free[1], rot_b)):
        for e in piece:
            ang[e] += rot
    t2 = ang[0]
    t12 = ang[1]
    t34 = ang[2] - math.pi
    t3 = ang[3] - math.pi
    out = np.mod(np.array([t12 - t2, t2, t3, t34 - t3]), 2.0 * math.pi)
    for i, v in vals.items():  # keep the given values exactly
        out[i] = v
    return out


def project_to_closure(theta: np.ndarray, lengths: np.ndarray, weights: np.ndarray | None = None,
                       tol: float = 1e-12, max_iter: int = 20) -> np.ndarray:
    """Weighted least-squares projection of ``theta`` onto the loop-closure manifold.

    Minimises ``(t - theta)' W (t - theta)`` subject to ``closure_residual(t) = 0`` by Gauss-Newton
    (W = diag(weights), e.g. inverse encoder variances). Raises :class:`ClosureError` if it does not
    converge to ``tol`` (m).
    """
    target = _check(theta)
    w_inv = np.ones(4) if weights is None else 1.0 / np.asarray(weights, dtype=float)
    t = target.copy()
    if math.hypot(*closure_residual(t, lengths)) < tol:
        return t  # already closed: it is its own projection
    for _ in range(max_iter):
        c = closure_residual(t, lengths)
        P = psi(t, lengths)[:, :4]
        PW = P * w_inv
        lam = np.linalg.solve(PW @ P.T, c + P @ (target - t))
        t_new = target - w_inv * (P.T @ lam)
        step = float(np.max(np.abs(t_new - t)))
        t = t_new
        # stop when the loop closes and the iterate has settled (the correction is then normal to
        # the manifold at the solution, the optimality condition)
        if step < 1e-12 and math.hypot(*closure_residual(t, lengths)) < tol:
            return t
    c = closure_residual(t, lengths)
    if math.hypot(c[0], c[1]) < max(tol, 1e-9):
        return t
    raise ClosureError(f"theta={target.tolist()} does not project onto the closed loop "
                       f"(residual {math.hypot(c[0], c[1]):.3g} m after {max_iter} iterations)")


def project_velocity(theta: np.ndarray, theta_dot: np.ndarray, lengths: np.ndarray,
                     weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted projection of joint rates onto the tangent space ``Psi theta_dot = 0`` (rad/s)."""
    w_inv = np.ones(4) if weights is None else 1.0 / np.asarray(weights, dtype=float)
    td = _check(theta_dot, what="theta_dot")
    P = psi(theta, lengths)[:, :4]
    PW = P * w_inv
    return td - w_inv * (P.T @ np.linalg.solve(PW @ P.T, P @ td))


def wrap(a: float) -> float:
    """Wrap one angle to (-pi, pi] (rad); plain float arithmetic, for the control hot paths."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap to (-pi, pi]: element-wise for arrays, :func:`wrap` for a float."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2.0 * np.pi) if isinstance(a, np.ndarray) else wrap(a)
