"""The floor guard: keep the torque the law sends inside what the floor can give.

The robot stands on a pivot that holds only by friction and only while the floor pushes. The law
(COG mode, shape mode, a plan's feedback) chooses its torque for the motion and knows nothing of
that; a torque that asks more of the floor slips the pivot or lifts it, and the roll is lost. This
happens most where the law corrects a large deviation in one period: after a landing, the first
correction of the next step's feedback on a start far from its plan asked the new pivot for
0.7-1.2 times the floor's friction coefficient where the same state with no torque needs 0.005-0.05.

The floor's total reaction on the robot is ``F = m (a_G - g)`` (floor frame: tangential x, normal
y, N). The accelerations are affine in the actuator torques (Eq. 14 with the torque known), so the
reaction is too: ``F(tau) = F0 + G tau``. The guard asks, in the controller's model,

    F_n(tau) >= normal_min,    |F_t(tau)| <= friction F_n(tau),    |tau_i| <= torque_limit_i,

five half-planes of the torque plane, and sends the torque closest (Euclidean, N m) to the saturated
torque that satisfies them: the exact solution of a two-variable convex quadratic programme, found
among the candidates its optimum must be one of (the torque itself, its projection on each
constraint's line, and each two lines' crossing). When no torque within the limits satisfies the
floor, the saturated torque is sent unchanged and the step says so (``floor_feasible`` false): the
guard never makes a torque that breaks the torque limit, and never invents a floor.

Two models of the reaction:
- rolling on the pivot: the pinned chain of the law's own Eq. (14);
- lying on the floor link: the same chain with ``phi`` held by the floor (one more unknown, the
  floor's moment on phi, and one more equation, ``phi_ddot = 0``), as the plant's rest phase is.
Away from the floor (``phi`` above its lying tolerance, or its rate beyond its own) the first holds.
Near the floor the contact depends on the torque: one under which the pinned chain's phi would
accelerate upward lifts the floor link (the first model), any other leaves it lying (the second).
Where the robot is about to lift the two coincide (the floor's moment is then zero).

The friction the guard allows is the controller's, not the floor's: a floor's coefficient is known
only to the accuracy it was measured with, and the controller's model differs from the robot, so
``friction`` is set below the floor's measured coefficient (docs/nodes.md, "The floor guard").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fivebar_ros.model.dynamics import Terms

try:  # numpy's LAPACK gufunc without np.linalg's per-call wrapper (the law's reason, control/law.py)
    from numpy.linalg import _umath_linalg as _UMATH_LINALG
    _GUFUNC_SOLVE = getattr(_UMATH_LINALG, "solve", None)
except ImportError:  # pragma: no cover - a numpy without the private module
    _GUFUNC_SOLVE = None


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A x = b`` (b a matrix); NaN where A is singular (a loop that lost rank: no prediction)."""
    if _GUFUNC_SOLVE is not None:
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return _GUFUNC_SOLVE(A, b, signature="dd->d")  # type: ignore[no-any-return]
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.full(b.shape, np.nan)

#: rad, default: at or below this ``phi``, with its rate within :data:`LYING_RATE`, the floor link
#: may be lying (the contact then depends on the torque, :func:`guard_state`). It must cover the
#: error of the phi the law is given while lying: exact offline (the plant holds phi at 0); from the
#: suite's estimator on a sampled robot an offset of 3.5-8 mrad (its nominal lengths against the
#: plant's) and a tick-to-tick jitter of about 5 mrad (the encoders' counts), where
#: ``lying_phi_tolerance`` is set to 0.02 rad (narrower, the judgment flips from tick to tick).
#: Wider than needed it takes a released pivot coming back down (a hop) for lying: offline, on the
#: first 40 plants of the realistic set the full turn made its five landings in 11 at 1e-4 rad, 9 at
#: 2e-3 and 10 at 5e-3 (rate 0.015 and 0.01).
LYING_PHI = 1e-4
#: rad/s, default: a lying robot's phi rate is the gyro's noise (about 0.004 rad/s rms, within
#: +-0.02 in the suite); a released pivot rises at 0.05-0.2 rad/s after a landing
LYING_RATE = 0.01
#: N m: a torque within this of a constraint's line counts as on it (round-off of the candidates)
FEASIBLE_TOL = 1e-9


@dataclass(frozen=True)
class GuardResult:
    """The guard's answer: ``torque`` (N m, per actuator) to send; ``limited`` when it differs from
    the torque asked; ``feasible`` false when no torque within the limits satisfies the floor (the
    torque asked is then sent)."""

    torque: np.ndarray
    limited: bool
    feasible: bool
    #: the pinned chain's Eq. (14) solution affine in the torque (8x3: at zero torque, then per N m of
    #: each), when :func:`guard_state` computed it; None otherwise
    pinned: np.ndarray | None = None


def near_floor(phi: float, phi_dot: float, tolerance: tuple[float, float] = (LYING_PHI, LYING_RATE)) -> bool:
    """Whether the floor link may be lying on the floor at this state (rad, rad/s): within
    ``tolerance`` (phi rad, its rate rad/s; default :data:`LYING_PHI`, :data:`LYING_RATE`) of rest."""
    return phi <= tolerance[0] and abs(phi_dot) <= tolerance[1]


def reaction_map(W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray,
                 lying: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(F0, G)`` with the floor reaction ``F = F0 + G tau`` (N; floor frame, tangential then normal;
    ``tau`` N m per actuator) at this state.

    ``W`` (8x10) and ``h0`` (8,) are Eq. (14)'s ``[W Z]`` and right-hand side as the law builds them
    (unknowns q_ddot, phi_G_ddot, f, then the two torques); ``lying``: phi held by the floor."""
    F0, G, _ = _affine(W, h0, terms, gravity_vector, lying)
    return F0, G


def _affine(W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray, lying: bool
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F0, G, x): the reaction as :func:`reaction_map`, and the system's solution affine in the
    torque, ``x[:, 0] + x[:, 1:] tau`` (q_ddot, phi_G_ddot, f, and lying the floor's moment)."""
    n = 9 if lying else 8
    A = np.zeros((n, n))
    A[:8, :8] = W[:, :8]
    rhs = np.zeros((n, 3))
    rhs[:8, 0] = h0
    rhs[:8, 1:] = -W[:, 8:10]
    if lying:
        # the floor's moment on phi (a generalised force on q[4], the sign of the torque columns)
        # and the rest condition phi_ddot = 0
        A[4, 8] = -1.0
        A[8, 4] = 1.0
    x = _solve(A, rhs)  # column 0: tau = 0; columns 1, 2: per N m of each torque
    jq = terms.jcom @ x[:5]
    F0 = terms.mass * (jq[:, 0] + terms.com_drift - gravity_vector)
    G = terms.mass * jq[:, 1:]
    return F0, G, x


def _rows(F0: np.ndarray, G: np.ndarray, friction: float, normal_min: float,
          torque_limit: tuple[float, float]) -> list[tuple[float, float, float]]:
    """The constraints as float rows ``(a0, a1, b)`` of ``a . tau <= b`` (normal force, friction both
    ways, the four torque limits), each of unit length so that ``a . tau - b`` is a distance (N m);
    floats, not small numpy arrays: the control cycle's hot path."""
    (g00, g01), (g10, g11) = G.tolist()
    f0, f1 = F0.tolist()
    mu = friction
    raw = [(-g10, -g11, f1 - normal_min),
           (g00 - mu * g10, g01 - mu * g11, mu * f1 - f0),
           (-g00 - mu * g10, -g01 - mu * g11, mu * f1 + f0)]
    rows = []
    for a0, a1, c in raw:
        n = math.hypot(a0, a1)
        rows.append((a0 / n, a1 / n, c / n) if n > 0.0 else (a0, a1, c))
    lim0, lim1 = torque_limit
    rows += [(1.0, 0.0, lim0), (-1.0, 0.0, lim0), (0.0, 1.0, lim1), (0.0, -1.0, lim1)]
    return rows


def closest_feasible(t0: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The point of ``{tau: A tau <= b}`` (2-D, rows of unit length) closest to ``t0``, or None when
    the set is empty. The optimum of this convex programme is ``t0`` itself, the projection of ``t0``
    on one constraint's line, or the crossing of two lines, so the closest feasible candidate is it."""
    rows = [(float(a[0]), float(a[1]), float(c)) for a, c in zip(A, b, strict=True)]
    p = _closest(float(t0[0]), float(t0[1]), rows)
    return None if p is None else np.array(p)


def _feasible(x: float, y: float, rows: list[tuple[float, float, float]]) -> bool:
    return all(a0 * x + a1 * y - c <= FEASIBLE_TOL for a0, a1, c in rows)


def _closest(x0: float, y0: float, rows: list[tuple[float, float, float]]) -> tuple[float, float] | None:
    """:func:`closest_feasible` on float rows (a0, a1, b) of unit length (or zero)."""
    if _feasible(x0, y0, rows):
        return x0, y0
    candidates = []
    for a0, a1, c in rows:
        if a0 or a1:
            v = a0 * x0 + a1 * y0 - c
            candidates.append((x0 - v * a0, y0 - v * a1))
    for i, (a0, a1, c) in enumerate(rows):
        for b0, b1, d in rows[i + 1:]:
            det = a0 * b1 - a1 * b0
            if abs(det) > 1e-12:
                candidates.append(((c * b1 - a1 * d) / det, (a0 * d - c * b0) / det))
    best: tuple[float, float] | None = None
    best_d = math.inf
    for x, y in candidates:
        dist = (x - x0) ** 2 + (y - y0) ** 2
        if dist < best_d and _feasible(x, y, rows):
            best, best_d = (x, y), dist
    return best


def guard(torque: np.ndarray, F0: np.ndarray, G: np.ndarray, friction: float, normal_min: float,
          torque_limit: tuple[float, float]) -> GuardResult:
    """The torque to send instead of ``torque`` (N m, already saturated) so that the predicted floor
    reaction ``F0 + G tau`` keeps ``friction`` and ``normal_min`` (see the module docstring)."""
    t0 = np.asarray(torque, dtype=float)
    p = _closest(float(t0[0]), float(t0[1]), _rows(F0, G, friction, normal_min, torque_limit))
    if p is None:
        return GuardResult(t0.copy(), False, False)
    return _result(p, t0, torque_limit)


def _result(p: tuple[float, float], t0: np.ndarray, torque_limit: tuple[float, float]) -> GuardResult:
    # clip away the candidates' round-off beyond the torque limit (never more than FEASIBLE_TOL)
    x = min(max(p[0], -torque_limit[0]), torque_limit[0])
    y = min(max(p[1], -torque_limit[1]), torque_limit[1])
    if x == float(t0[0]) and y == float(t0[1]):
        return GuardResult(t0.copy(), False, True)
    tau = np.array([x, y])
    return GuardResult(tau, True, True)


def guard_state(torque: np.ndarray, W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray,
                phi: float, phi_dot: float, friction: float, normal_min: float,
                torque_limit: tuple[float, float],
                lying: tuple[float, float] = (LYING_PHI, LYING_RATE)) -> GuardResult:
    """:func:`_guard_state`, with the pinned chain's solution of Eq. (14), affine in the torque, in
    :attr:`GuardResult.pinned` (the law's forward-dynamics prediction under the torque sent)."""
    F0, G, x = _affine(W, h0, terms, gravity_vector, False)
    result = _guard_state(torque, W, h0, terms, gravity_vector, phi, phi_dot, friction, normal_min,
                          torque_limit, lying, (F0, G, x[4]))
    return replace(result, pinned=x)


def _guard_state(torque: np.ndarray, W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray,
                 phi: float, phi_dot: float, friction: float, normal_min: float,
                 torque_limit: tuple[float, float], lying: tuple[float, float],
                 pinned: tuple[np.ndarray, np.ndarray, np.ndarray]) -> GuardResult:
    """:func:`guard` at the law's state. Rolling (not :func:`near_floor`): the pinned chain's reaction.
    Near the floor the contact depends on the torque itself: a torque under which the pinned chain's
    phi accelerates upward lifts the floor link (the pinned reaction holds), any other leaves it lying
    (the rest phase's reaction). The two are convex pieces of the torque plane, split by the line
    ``phi_ddot(tau) = 0``; the torque sent is the closest feasible one of either piece. ``lying``:
    the tolerances of :func:`near_floor`."""
    F0, G, acc = pinned
    t0 = np.asarray(torque, dtype=float)
    if not (math.isfinite(float(F0.sum() + G.sum() + acc.sum()))):
        # no prediction of the floor at this state: the torque asked goes out, counted as infeasible
        return GuardResult(t0.copy(), False, False)
    if not near_floor(phi, phi_dot, lying):
        return guard(torque, F0, G, friction, normal_min, torque_limit)
    x0, y0 = float(t0[0]), float(t0[1])
    c0, c1, c2 = acc.tolist()
    n = math.hypot(c1, c2) or 1.0
    up = (-c1 / n, -c2 / n, c0 / n)   # phi_ddot = c0 + (c1, c2) tau >= 0
    down = (c1 / n, c2 / n, -c0 / n)  # phi_ddot <= 0
    lifts = c0 + c1 * x0 + c2 * y0 > 0.0
    pinned_rows = _rows(F0, G, friction, normal_min, torque_limit)
    if lifts and _feasible(x0, y0, pinned_rows):
        return GuardResult(t0.copy(), False, True)  # the common case: one solve, no search
    R0, RG, _ = _affine(W, h0, terms, gravity_vector, True)
    if not math.isfinite(float(R0.sum() + RG.sum())):
        return guard(torque, F0, G, friction, normal_min, torque_limit)
    rest_rows = _rows(R0, RG, friction, normal_min, torque_limit)
    if not lifts and _feasible(x0, y0, rest_rows):
        return GuardResult(t0.copy(), False, True)
    best: tuple[float, tuple[float, float]] | None = None
    for rows, split in ((pinned_rows, up), (rest_rows, down)):
        p = _closest(x0, y0, rows + [split])
        if p is not None:
            dist = (p[0] - x0) ** 2 + (p[1] - y0) ** 2
            if best is None or dist < best[0]:
                best = (dist, p)
    if best is None:
        return GuardResult(t0.copy(), False, False)
    return _result(best[1], t0, torque_limit)


#: the torques that keep the floor at one state: a union of convex pieces, each a list of rows
#: ``(a0, a1, b)`` of ``a . tau <= b`` (unit length, N m)
Pieces = list[list[tuple[float, float, float]]]


def contact_pieces(W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray, phi: float,
                   phi_dot: float, friction: float, normal_min: float, torque_limit: tuple[float, float],
                   lying: tuple[float, float] = (LYING_PHI, LYING_RATE)) -> Pieces | None:
    """The torques whose floor reaction keeps ``friction`` and ``normal_min`` at this state, as
    :func:`_guard_state` judges them, as convex pieces: rolling one (the pinned chain's), near the
    floor two (the pinned chain's where its phi accelerates upward, the rest phase's where it does
    not). None when the state has no prediction (a loop that lost rank)."""
    F0, G, x = _affine(W, h0, terms, gravity_vector, False)
    if not math.isfinite(float(F0.sum() + G.sum() + x[4].sum())):
        return None
    pinned_rows = _rows(F0, G, friction, normal_min, torque_limit)
    if not near_floor(phi, phi_dot, lying):
        return [pinned_rows]
    c0, c1, c2 = x[4].tolist()
    n = math.hypot(c1, c2) or 1.0
    R0, RG, _ = _affine(W, h0, terms, gravity_vector, True)
    if not math.isfinite(float(R0.sum() + RG.sum())):
        return [pinned_rows]
    return [pinned_rows + [(-c1 / n, -c2 / n, c0 / n)],
            _rows(R0, RG, friction, normal_min, torque_limit) + [(c1 / n, c2 / n, -c0 / n)]]


def accelerations(W: np.ndarray, h0: np.ndarray, terms: Terms, gravity_vector: np.ndarray, lying: bool,
                  torque: np.ndarray) -> np.ndarray:
    """q_ddot (rad/s^2, 5,) under ``torque`` (N m per actuator): the pinned chain's Eq. (14), or with
    ``lying`` the chain with phi held by the floor (NaN where the loop lost rank)."""
    _F0, _G, x = _affine(W, h0, terms, gravity_vector, lying)
    return x[:5, 0] + x[:5, 1:] @ np.asarray(torque, dtype=float)


def closest_in(torque: np.ndarray, pieces: Pieces, torque_limit: tuple[float, float]) -> GuardResult | None:
    """The torque of the union ``pieces`` closest to ``torque`` (N m, Euclidean), or None when every
    piece is empty."""
    t0 = np.asarray(torque, dtype=float)
    x0, y0 = float(t0[0]), float(t0[1])
    best: tuple[float, tuple[float, float]] | None = None
    for rows in pieces:
        # (pieces joined from several contacts repeat the torque limits: the candidate search is
        # quadratic in the rows, so each line once)
        p = _closest(x0, y0, list(dict.fromkeys(rows)))
        if p is not None:
            dist = (p[0] - x0) ** 2 + (p[1] - y0) ** 2
            if best is None or dist < best[0]:
                best = (dist, p)
    return None if best is None else _result(best[1], t0, torque_limit)
