"""The paper's control law: COG mode (Eqs. 15-17), shape mode (Eqs. 19-21) and the switch (Sec. 3.4).

Both modes solve Eq. (14), eight equations in ten unknowns (q_ddot, phi_G_ddot, f, and the two
actuator torques), after fixing two of the unknowns:

- COG mode fixes ``phi_G_ddot = kappa * phi_grav`` (Eq. 17) and the acceleration of one joint
  (``cog_joint``, theta2 with 0 in the paper's simulation; a PD law toward ``cog_ref`` as an option,
  Sec. 4.3);
- shape mode fixes the accelerations of the case's two shape joints by the PD law of Eq. (21).

The 8x8 matrices ``M_G`` and ``M_S`` are built exactly as Eqs. (15) and (19) build them
(paper-conventions.md): the columns of Eq. (14)'s left-hand side without the two fixed unknowns, plus
one torque column per actuator (the actuator's generalised force, negated, in the five dynamics rows).
Their 2-norm condition numbers are computed every step. The solve goes through the SVD: when the
active matrix's condition number exceeds ``cond_limit`` the step is flagged singular and its singular
values below ``sigma_max / cond_limit`` are raised to that value (the solve of the nearest matrix whose
condition number is ``cond_limit``), which bounds the torque; saturation to ``torque_limit`` is a
separate, visible step after the solve.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

try:  # numpy's LAPACK gufuncs without np.linalg's per-call wrapper (4x its cost at 8x8); see _gufunc
    from numpy.linalg import _umath_linalg as _UMATH_LINALG
except ImportError:  # pragma: no cover - a numpy without the private module: the public API below
    _UMATH_LINALG = None  # type: ignore[assignment]

from fivebar_ros.control import floor_guard
from fivebar_ros.control.landing_guard import GuardLimits, LandingGuard
from fivebar_ros.control.tracking import Tracking, TrackingLaw
from fivebar_ros.model.dynamics import CaseModel, Terms
from fivebar_ros.model.kinematics import wrap
from fivebar_ros.errors import ConfigError, InputError, SingularError

#: Sec. 4.1 initial and reference shape (theta1..theta4), rad
PAPER_SHAPE = tuple(math.radians(a) for a in (288.0, 108.0, 72.0, 72.0))
#: Sec. 4.3: a mode matrix whose condition number exceeds this is a singular configuration
DEFAULT_COND_LIMIT = 200.0
#: Sec. 3.4: switch from COG to shape mode once phi_G exceeds this (rad)
DEFAULT_SWITCH_PHI_G = math.pi / 2

#: strategy ``auto``: kappa from the energy margin (see :meth:`SwitchingController.auto_kappa`);
#: COG mode asks for kinetic energy >= this factor times the potential energy still to climb
AUTO_SAFETY_FACTOR = 1.5
#: strategy ``auto``: the smallest kappa it asks for (a kappa well below 0 distorts the shape fast)
AUTO_KAPPA_MIN = -1.0

STRATEGIES = ("switching", "cog", "shape", "passive", "idle", "auto")
MODES = ("idle", "cog", "shape", "hold", "fault", "passive", "profile")
#: a stored torque profile (``ControlParams.profile_t``) runs until the COG passes above the pivot
#: (phi_G - slope > this, rad), then the strategy's modes take over
PROFILE_END_PHI_G = math.pi / 2
#: s: a profile's last knot still counts this far past it (the law's clock is a difference of two
#: floats: a knot on a control tick must not be lost to round-off)
PROFILE_TIME_TOL = 1e-9

#: shape joints (1-based theta indices) per arrangement: the actuated joints where both are among
#: theta1..theta4; where one actuator drives the model coupling theta5 (B, E), the joint of chain B
#: that completes a pair determining the shape is used instead.
SHAPE_JOINTS = {"A": (1, 4), "B": (2, 4), "C": (1, 3), "D": (2, 4), "E": (1, 3)}
#: the floor guard's largest friction coefficient (a floor of more than 2 is not a floor one rolls on)
MAX_FRICTION_LIMIT = 2.0
#: the floor guard's settings: the controller's, laid over whichever law (a plan's included) runs
FLOOR_GUARD_FIELDS = ("friction_limit", "normal_force_min", "lying_phi_tolerance", "lying_rate_tolerance",
                      "landing_horizon")
#: s, the longest landing_horizon accepted (a few loop latencies; the landing guard judges the
#: command against the contact after the impact, not the motion before it)
MAX_LANDING_HORIZON = 0.05


@dataclass(frozen=True)
class ControlParams:
    """Parameters of the law (SI, rad). Validated by :meth:`validate`.

    ``kp`` (1/s^2) and ``kd`` (1/s): shape-mode PD of Eq. (21); the defaults (100, 20) make it
    critically damped at 10 rad/s, well inside a 500 Hz loop. ``cog_kp``/``cog_kd`` are the optional
    PD gains of the COG-mode joint (0, 0: desired acceleration 0, the paper's simulation).
    ``torque_limit`` is per actuator (N m). ``switch_delay`` (s) keeps COG mode that long after
    phi_G first exceeds ``switch_phi_g``.

    ``kappa_phi_g`` (rad, strictly increasing, COG angle from the horizontal) and ``kappa_values``
    give a kappa schedule, interpolated linearly and held beyond its ends; empty (the default) means
    the constant ``kappa``. ``kappa_ramp`` (s, 0: off) blends kappa in from 1 (the rigid roll the
    robot starts in) over that time after the first step, so the COG mode's demand does not jump.
    ``auto_safety`` and ``auto_kappa_min`` are used by strategy ``auto`` only (kappa from the energy
    margin each cycle, :meth:`SwitchingController.auto_kappa`; modes and switch as ``switching``).

    ``profile_t`` (s from the law's first step, strictly increasing, >= 0) and ``profile_torque``
    (N m per actuator at each knot) give an open-loop torque profile, linear between the knots: mode
    ``profile`` sends it from the first step until the last knot or until the COG passes above the
    pivot (:data:`PROFILE_END_PHI_G`), whichever comes first; then the strategy runs as without it.
    Empty (the default): no profile. A plan made by ``fivebar-plan`` for a step that no setting of the
    modes carries over (step 5 of the full turn) stores one; saturation still applies to it.

    ``tracking_gains`` (None: off, today's law): the feedback along the plan
    (:class:`~fivebar_ros.control.tracking.Tracking`, time-varying LQR scheduled by phi_G). When set,
    the law's torque in the modes that command one (cog, shape, profile) is replaced by the plan's
    reference torque plus the feedback on the deviation from the planned state at the current phase;
    the modes, their matrices and condition numbers are still evaluated (status), and saturation
    still applies.

    ``friction_limit`` (dimensionless, 0: off) and ``normal_force_min`` (N): the floor guard
    (:mod:`fivebar_ros.control.floor_guard`), a separate step after saturation: the torque sent is the
    one closest to the saturated torque whose predicted floor reaction keeps ``|F_t| <= friction_limit
    F_n`` and ``F_n >= normal_force_min``, within the torque limit. ``friction_limit`` 0 turns the guard off
    (``normal_force_min`` then has no effect), and the law is exactly as without it.
    ``lying_phi_tolerance`` (rad) and ``lying_rate_tolerance`` (rad/s): within both of rest the guard
    takes the floor link as possibly lying (:func:`fivebar_ros.control.floor_guard.guard_state`).
    ``landing_horizon`` (s, 0: off; only with the floor guard on, and for a law given the next case's
    model): within this of the predicted landing the torque also keeps the floor guard's limits on
    the next pivot after the impact (:mod:`fivebar_ros.control.landing_guard`); set it to the loop's
    latency, sensor sample to torque on the joints, plus a period.
    """

    strategy: str = "switching"
    kappa: float = 0.8
    kp: float = 100.0
    kd: float = 20.0
    theta_ref: tuple[float, float, float, float] = PAPER_SHAPE  # type: ignore[assignment]
    switch_phi_g: float = DEFAULT_SWITCH_PHI_G
    switch_delay: float = 0.0
    cog_joint: int = 2
    cog_kp: float = 0.0
    cog_kd: float = 0.0
    cog_ref: float = PAPER_SHAPE[1]
    torque_limit: tuple[float, float] = (6.0, 6.0)  # N m, the actuators of config/devices.yaml
    cond_limit: float = DEFAULT_COND_LIMIT
    kappa_phi_g: tuple[float, ...] = ()
    kappa_values: tuple[float, ...] = ()
    auto_safety: float = AUTO_SAFETY_FACTOR
    auto_kappa_min: float = AUTO_KAPPA_MIN
    kappa_ramp: float = 0.0
    profile_t: tuple[float, ...] = ()
    profile_torque: tuple[tuple[float, float], ...] = ()
    tracking_gains: Tracking | None = None
    friction_limit: float = 0.0
    normal_force_min: float = 0.0
    lying_phi_tolerance: float = floor_guard.LYING_PHI
    lying_rate_tolerance: float = floor_guard.LYING_RATE
    landing_horizon: float = 0.0

    def floor_guard_settings(self) -> dict[str, float]:
        """The floor guard's settings (:data:`FLOOR_GUARD_FIELDS`), to lay over another law."""
        return {name: getattr(self, name) for name in FLOOR_GUARD_FIELDS}

    def validate(self) -> ControlParams:
        """Return self, or raise :class:`ConfigError` naming the first bad value."""
        if self.strategy not in STRATEGIES:
            raise ConfigError(f"strategy={self.strategy!r} is not one of {STRATEGIES}")
        finite = {"kappa": self.kappa, "kp": self.kp, "kd": self.kd, "switch_phi_g": self.switch_phi_g,
                  "switch_delay": self.switch_delay, "cog_kp": self.cog_kp, "cog_kd": self.cog_kd,
                  "cog_ref": self.cog_ref, "cond_limit": self.cond_limit}
        for name, value in finite.items():
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name}={value!r} must be a finite number")
        for name in ("kp", "kd", "cog_kp", "cog_kd", "switch_delay"):
            if finite[name] < 0:
                raise ConfigError(f"{name}={finite[name]!r} must be >= 0")
        if not 0.0 < self.switch_phi_g < math.pi:
            raise ConfigError(f"switch_phi_g={self.switch_phi_g!r} must be in (0, pi) rad")
        if self.cond_limit <= 1.0:
            raise ConfigError(f"cond_limit={self.cond_limit!r} must be > 1")
        if self.cog_joint not in (1, 2, 3, 4):
            raise ConfigError(f"cog_joint={self.cog_joint!r} must be a theta index 1..4")
        ref = tuple(self.theta_ref)
        if len(ref) != 4 or not all(math.isfinite(v) for v in ref):
            raise ConfigError(f"theta_ref={list(ref)!r} must be 4 finite angles (rad)")
        lim = tuple(self.torque_limit)
        if len(lim) != 2 or not all(math.isfinite(v) and v > 0 for v in lim):
            raise ConfigError(f"torque_limit={list(lim)!r} must be 2 positive torques (N m)")
        knots, values = tuple(self.kappa_phi_g), tuple(self.kappa_values)
        if len(knots) != len(values) or not all(math.isfinite(v) for v in knots + values):
            raise ConfigError(f"kappa_phi_g={list(knots)!r} and kappa_values={list(values)!r} must be "
                              "finite and of equal length")
        if any(b <= a for a, b in zip(knots, knots[1:], strict=False)):
            raise ConfigError(f"kappa_phi_g={list(knots)!r} must be strictly increasing (rad)")
        if not (math.isfinite(self.kappa_ramp) and self.kappa_ramp >= 0):
            raise ConfigError(f"kappa_ramp={self.kappa_ramp!r} must be a finite number >= 0 (s)")
        if not (math.isfinite(self.auto_safety) and self.auto_safety > 0):
            raise ConfigError(f"auto_safety={self.auto_safety!r} must be a finite number > 0")
        if not (math.isfinite(self.auto_kappa_min) and self.auto_kappa_min <= 1.0):
            raise ConfigError(f"auto_kappa_min={self.auto_kappa_min!r} must be finite and <= 1")
        self._validate_profile()
        self._validate_floor()
        if self.tracking_gains is not None and not isinstance(self.tracking_gains, Tracking):
            raise ConfigError(f"tracking_gains={self.tracking_gains!r:.80} must be a Tracking (or None)")
        return self

    def _validate_floor(self) -> None:
        fl, nm = self.friction_limit, self.normal_force_min
        if not (isinstance(fl, (int, float)) and math.isfinite(fl) and 0.0 <= fl <= MAX_FRICTION_LIMIT):
            raise ConfigError(f"friction_limit={fl!r} must be a finite number in [0, {MAX_FRICTION_LIMIT}] "
                              "(0: no floor guard)")
        if not (isinstance(nm, (int, float)) and math.isfinite(nm) and nm >= 0.0):
            raise ConfigError(f"normal_force_min={nm!r} must be a finite number >= 0 (N)")
        for name in ("lying_phi_tolerance", "lying_rate_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"{name}={v!r} must be a finite number >= 0 (rad, rad/s)")
        h = self.landing_horizon
        if not (isinstance(h, (int, float)) and math.isfinite(h) and 0.0 <= h <= MAX_LANDING_HORIZON):
            raise ConfigError(f"landing_horizon={h!r} must be a finite number in [0, {MAX_LANDING_HORIZON}] s "
                              "(0: no landing guard)")

    def _validate_profile(self) -> None:
        pt, pv = tuple(self.profile_t), tuple(self.profile_torque)
        if not pt and not pv:
            return
        if len(pt) < 2 or len(pt) != len(pv):
            raise ConfigError(f"profile_t={list(pt)!r} and profile_torque={[list(v) for v in pv]!r}: need the "
                              "same number (>= 2) of knots and torque pairs")
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pt) or pt[0] < 0.0:
            raise ConfigError(f"profile_t={list(pt)!r} must be finite times >= 0 (s)")
        if any(b <= a for a, b in zip(pt, pt[1:], strict=False)):
            raise ConfigError(f"profile_t={list(pt)!r} must be strictly increasing (s)")
        for pair in pv:
            if (not isinstance(pair, (tuple, list)) or len(pair) != 2
                    or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in pair)):
                raise ConfigError(f"profile_torque entry {pair!r} must be 2 finite torques (N m)")

    def kappa_at(self, phi_g: float) -> float:
        """kappa at the COG angle ``phi_g`` (rad from the horizontal): the schedule, or ``kappa``."""
        if not self.kappa_phi_g:
            return self.kappa
        return float(np.interp(phi_g, self.kappa_phi_g, self.kappa_values))

    def with_(self, **changes: object) -> ControlParams:
        """A validated copy with ``changes`` applied."""
        return replace(self, **changes).validate()  # type: ignore[arg-type]


@dataclass
class StepResult:
    """One control step. Torques are per actuator (``RobotParams.actuated_joints`` order), N m.

    ``torque_commanded`` is the law's output before saturation; ``torque`` is what is sent.
    ``cond_g``/``cond_s`` are the condition numbers of M_G and M_S at this state; ``cond`` is the
    active mode's (nan in modes that solve nothing). ``qdd``/``force`` are the accelerations and
    constraint force the law solved for; ``phi_g_ddot_achieved`` is the forward-dynamics prediction
    of phi_G_ddot under the saturated torque. ``feedback`` (N m, per actuator) is the tracking
    correction ``-K (x - x_ref)`` inside ``torque_commanded`` when the law tracks a plan
    (``ControlParams.tracking_gains``), None otherwise; ``phase`` the tracking's latched phase (rad, nan
    without tracking). ``floor_limited``: the floor guard changed the saturated torque
    (``ControlParams.friction_limit``); ``floor_feasible`` false: no torque within the limits keeps the
    floor, and the saturated torque was sent.
    """

    mode: str
    torque: np.ndarray
    torque_commanded: np.ndarray
    saturated: bool
    singular: bool
    cond: float
    cond_g: float
    cond_s: float
    phi_g: float
    phi_g_dot: float
    phi_grav: float
    phi_g_ddot_desired: float
    phi_g_ddot_achieved: float
    qdd: np.ndarray = field(repr=False)
    force: np.ndarray = field(repr=False)
    feedback: np.ndarray | None = field(default=None, repr=False)
    phase: float = math.nan
    floor_limited: bool = False
    floor_feasible: bool = True


def saturate(torque: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, bool]:
    """Clamp each actuator torque to +-limit (N m); returns (clamped, whether any was clamped)."""
    out = np.minimum(np.maximum(torque, -limit), limit)
    return out, not np.array_equal(out, torque)




class ModeMatrices:
    """Eq. (14)'s left-hand side and the mode matrices M_G and M_S for one state.

    Unknown order of Eq. (14): ``(q_ddot[0..4], phi_G_ddot, -f_x, -f_y)``; the extended system
    appends the two actuator torques: ``[W Z] (x, tau) = h0`` with ``h0 = (-C-G, -K, -Psi_dot q_dot)``.
    """

    PHI_G_COL = 5

    def __init__(self, terms: Terms, torque_columns: np.ndarray, buffer: np.ndarray | None = None) -> None:
        # ``buffer``: an 8x10 array from a previous call with the same torque columns, whose
        # constant entries (zeros, the -1 of phi_G, the torque columns) are already in place
        if buffer is None:
            W = np.zeros((8, 10))
            W[5, 5] = -1.0
            W[:5, 8:10] = -torque_columns
        else:
            W = buffer
        W[:5, :5] = terms.M
        W[:5, 6:8] = terms.psi.T
        W[5, :5] = terms.L
        W[6:8, :5] = terms.psi
        self.W = W
        h0 = np.empty(8)
        h0[:5] = -(terms.C + terms.G)
        h0[5] = -terms.K
        h0[6:8] = -terms.psi_dot_qdot
        self.h0 = h0

    @staticmethod
    def unknown_columns(fixed: tuple[int, int]) -> np.ndarray:
        """The 8 columns of ``[W Z]`` that stay unknown when the two ``fixed`` ones are given."""
        return np.array([c for c in range(10) if c not in fixed])

    def mode_system(self, fixed: tuple[int, int], values: tuple[float, float],
                    cols: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(matrix, rhs, unknown columns) with the columns ``fixed`` moved to the right at ``values``."""
        cols = self.unknown_columns(fixed) if cols is None else cols
        W = self.W
        rhs = self.h0 - W[:, fixed[0]] * values[0] - W[:, fixed[1]] * values[1]
        return W[:, cols], rhs, cols


def _equations(terms: Terms, torque_columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (14) at ``terms``: ``([W Z], h0)`` (:class:`ModeMatrices`)."""
    mm = ModeMatrices(terms, torque_columns)
    return mm.W, mm.h0


def _gufunc(*names: str) -> Callable[..., np.ndarray] | None:
    """numpy's own LAPACK gufunc of the first of ``names`` it has (the names changed across numpy
    releases), or None. These are what ``np.linalg.solve``/``svd`` call after their Python-level
    checks; called directly they return NaN instead of raising, which :func:`solve` and
    :func:`singular_values` turn into :class:`SingularError`. (scipy.linalg.lapack was used before:
    its import alone took 0.2-0.35 s of every process that imports the law.)"""
    for name in names:
        fn = getattr(_UMATH_LINALG, name, None)
        if fn is not None:
            return fn
    return None


#: 8 doubles written straight into an array's buffer (cheaper than np.array of a tuple; same bits)
_PACK8: Callable[..., None] = struct.Struct("8d").pack_into  # (numpy arrays are buffers; typed loosely)

_SOLVE1 = _gufunc("solve1")  # (m,m),(m)->(m)
_SOLVE = _gufunc("solve")  # (m,m),(m,n)->(m,n)
_SVD_VALUES = _gufunc("svd", "svd_n")


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dense solve of ``A x = b`` (b a vector or a matrix) through LAPACK's dgesv, numpy's gufunc
    without its wrapper. Raises :class:`SingularError` when LAPACK finds A exactly singular (the
    result is then not finite)."""
    fn = _SOLVE1 if b.ndim == 1 else _SOLVE
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        x = fn(A, b, signature="dd->d") if fn is not None else _public_solve(A, b)
    if not math.isfinite(float(x.sum())):
        raise SingularError(f"exactly singular {A.shape[0]}x{A.shape[1]} system (or non-finite input): "
                            f"solution {x.tolist()}")
    return x


def _public_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.full(np.shape(b), np.nan)


def _solve_regular(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`solve` for a matrix already known to be regular (its condition number was computed):
    without the error-state guard, which costs as much as the 8x8 solve itself."""
    return _SOLVE1(A, b, signature="dd->d") if _SOLVE1 is not None else np.linalg.solve(A, b)


def singular_values(A: np.ndarray) -> np.ndarray:
    """Singular values of A (or of each matrix of a stack), largest first (LAPACK dgesdd).

    A finite matrix practically always converges; if LAPACK does not, numpy warns (RuntimeWarning)
    and this raises :class:`SingularError` (no error-state guard on the hot path: it costs 1-2 us).
    """
    s = _SVD_VALUES(A, signature="d->d") if _SVD_VALUES is not None else np.linalg.svd(A, compute_uv=False)
    if not math.isfinite(float(s.sum())):
        raise SingularError(f"SVD did not converge (singular values {s.tolist()})")
    return s


def _clamped_solve(A: np.ndarray, b: np.ndarray, cond_limit: float) -> np.ndarray:
    """Solve with the spectrum clamped: singular values below s_max/cond_limit are raised to it.

    The effective condition number is then cond_limit, so |x| <= |b| cond_limit / s_max, and the
    result is continuous where cond crosses the limit (at the limit it is the exact solve).
    """
    U, s, Vt = np.linalg.svd(A)
    return Vt.T @ ((U.T @ b) / np.maximum(s, s[0] / cond_limit))


def condition_numbers(terms: Terms, torque_columns: np.ndarray, cog_joint: int, shape_joints: tuple[int, int]
                      ) -> tuple[float, float]:
    """2-norm condition numbers of (M_G, M_S) at a state (Sec. 4.3); joints are 0-based theta indices.

    They depend on q only (the fixed accelerations enter the right-hand side, not the matrices).
    """
    mats = ModeMatrices(terms, torque_columns)
    MG, _, _ = mats.mode_system((cog_joint, ModeMatrices.PHI_G_COL), (0.0, 0.0))
    MS, _, _ = mats.mode_system(shape_joints, (0.0, 0.0))
    s = np.linalg.svd(np.stack([MG, MS]), compute_uv=False)
    return float(s[0, 0] / s[0, -1]), float(s[1, 0] / s[1, -1])


class SwitchingController:
    """COG mode, shape mode and the switch between them, for one contact case.

    ``step(t, q, qd)`` is pure with respect to its inputs except for the switch latch (once shape
    mode is entered it stays, Sec. 3.4), the delay timer and the time of the first step (for
    ``kappa_ramp``); ``reset()`` clears them.
    """

    def __init__(self, model: CaseModel, params: ControlParams | None = None,
                 next_model: CaseModel | None = None) -> None:
        self.model = model
        self.params = (params or ControlParams()).validate()
        # the landing guard needs the case the step lands in (None: a law of one step alone)
        self.landing_guard = (LandingGuard(model, next_model, _equations) if next_model is not None else None)
        arrangement = model.case.arrangement
        self.shape_joints = tuple(j - 1 for j in SHAPE_JOINTS[arrangement])
        self._col_cache: dict[tuple[int, int], np.ndarray] = {}
        self._take_cache: dict[tuple[tuple[int, int], tuple[int, int]], np.ndarray] = {}
        self._w_buffer: np.ndarray | None = None
        self._set_limit()
        self.reset()

    def _set_limit(self) -> None:
        self._limit = np.asarray(self.params.torque_limit, dtype=float)
        self._limit_f = (float(self._limit[0]), float(self._limit[1]))
        # the profile's knots and each actuator's torques as arrays, once per parameter set (not per step)
        v = np.asarray(self.params.profile_torque, dtype=float).reshape(-1, 2)
        self._profile = (np.asarray(self.params.profile_t, dtype=float), v[:, 0].copy(), v[:, 1].copy())
        # the feedback along the plan: its arrays once per parameter set too (its phase latch per step)
        self._tracking = TrackingLaw(self.params.tracking_gains) if self.params.tracking_gains is not None else None

    def reset(self) -> None:
        """Forget the switch: the next step starts in the strategy's first mode (and the profile, if
        the parameters have one, at its start)."""
        self._latched_shape = False
        self._crossed_at: float | None = None
        self._t_first: float | None = None
        self._profile_done = False
        tracking = getattr(self, "_tracking", None)
        if tracking is not None:
            tracking.reset()

    def set_params(self, params: ControlParams) -> None:
        """Replace the parameters (validated); takes effect at the next :meth:`step`."""
        self.params = params.validate()
        self._set_limit()

    def profile_torque(self, t: float, phi_g: float) -> np.ndarray | None:
        """The stored profile's torques (N m) at law time ``t`` (s) and COG angle ``phi_g`` (rad), or
        None once it has ended (after its last knot or once the COG passed above the pivot; it does
        not come back until :meth:`reset`) or when there is none."""
        p = self.params
        if not p.profile_t or self._profile_done:
            return None
        if self._t_first is None:
            self._t_first = t
        t_rel = t - self._t_first
        if t_rel > p.profile_t[-1] + PROFILE_TIME_TOL or phi_g - self.model.slope > PROFILE_END_PHI_G:
            self._profile_done = True
            return None
        knots, left, right = self._profile
        return np.array([np.interp(t_rel, knots, left), np.interp(t_rel, knots, right)])

    def choose_mode(self, t: float, phi_g: float) -> str:
        """Sec. 3.4: COG mode while phi_G <= switch_phi_g, shape mode after (+ switch_delay).

        ``phi_g`` is the floor-frame COG angle (Eq. 11). The switch angle is taken from the
        horizontal: on a floor sloping by ``s`` (uphill positive) gravity starts to accelerate the
        roll when the COG passes above the pivot, at phi_G = pi/2 + s, so the condition is
        ``phi_G - s > switch_phi_g``; on a flat floor this is the paper's phi_G > 90 deg.
        """
        p = self.params
        if p.strategy in ("cog", "shape", "passive", "idle"):
            return p.strategy
        if self._latched_shape:
            return "shape"
        if phi_g - self.model.slope > p.switch_phi_g:
            if self._crossed_at is None:
                self._crossed_at = t
            if t - self._crossed_at >= p.switch_delay:
                self._latched_shape = True
                return "shape"
        return "cog"

    def energy_margin(self, terms: Terms) -> tuple[float, float]:
        """(E_need, E_have) in J at this state, for strategy ``auto``.

        ``E_need = m g (r_G - h_G)``: the potential energy that carries the COG over the pivot with
        the current shape held (r_G the COG's distance from the pivot, h_G its height above the
        pivot along -gravity); 0 once the COG is past the top. ``E_have`` is the rigid-body part of
        the kinetic energy, ``0.5 (I_G + m r_G^2) phi_G_dot^2``, counted only while phi_G grows:
        the shape's own motion cannot be relied on to lift the COG.
        """
        g = self.model.gravity_vector
        g_norm = float(np.hypot(*g))
        com = terms.com
        r2 = float(com @ com)
        height = -float(g @ com) / g_norm
        past_top = terms.phi_g - self.model.slope >= math.pi / 2
        need = 0.0 if past_top else terms.mass * g_norm * max(math.sqrt(r2) - height, 0.0)
        have = 0.5 * (terms.inertia_g + terms.mass * r2) * terms.phi_g_dot ** 2 if terms.phi_g_dot > 0 else 0.0
        return need, have

    def auto_kappa(self, terms: Terms) -> float:
        """Strategy ``auto``: kappa = E_have / (auto_safety E_need), clipped to [auto_kappa_min, 1].

        With a rigid shape, phi_G_ddot = kappa phi_grav takes kappa times the climb's potential
        energy out of the rotation, so this kappa arrives at the top with a fraction
        1 - 1/auto_safety of the kinetic energy left; recomputed every cycle it is a feedback (the
        ratio E_have/E_need grows as the COG climbs, so kappa rises toward 1, the rigid, torque-free
        roll, as soon as the energy suffices).
        """
        p = self.params
        need, have = self.energy_margin(terms)
        if need <= 0.0:
            return 1.0
        return float(min(1.0, max(p.auto_kappa_min, have / (p.auto_safety * need))))

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, terms: Terms | None = None) -> StepResult:
        """One control step at time ``t`` (s) from the state (q rad, qd rad/s), paper labels.

        Kept in one piece on purpose: it is the control cycle's hot path, inlined (plain floats, one
        buffer, no helper calls) to stay within the control-step budget (core_bench)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        ql, qdl = q.tolist(), qd.tolist()  # float arithmetic below (numpy scalars cost 5x more)
        # a NaN or inf anywhere makes the sum non-finite (one check instead of ten)
        if q.shape != (5,) or qd.shape != (5,) or not math.isfinite(sum(ql) + sum(qdl)):
            raise InputError(f"state must be finite 5-vectors, got q={q.tolist()} qd={qd.tolist()}")
        p = self.params
        terms = terms if terms is not None else self.model.terms(q, qd)
        mode = self.choose_mode(t, terms.phi_g)
        tau_profile = self.profile_torque(t, terms.phi_g) if p.profile_t else None
        if tau_profile is not None:
            mode = "profile"
        # Eq. (14)'s [W Z] and h0 (ModeMatrices' layout); the matrix buffer is reused: the step runs
        # in one thread, and StepResult keeps no view of it
        W = self._w_buffer
        if W is None:
            W = self._w_buffer = ModeMatrices(terms, self.model.torque_columns).W
        else:
            W[:5, :5] = terms.M
            W[:5, 6:8] = terms.psi.T
            W[5, :5] = terms.L
            W[6:8, :5] = terms.psi
        # h0 = (-(C + G), -K, -Psi_dot q_dot) from floats: the same IEEE operations as the numpy
        # expression, one array instead of five temporaries
        c0, c1, c2, c3, c4 = terms.C.tolist()
        g0, g1, g2, g3, g4 = terms.G.tolist()
        e0, e1 = terms.psi_dot_qdot.tolist()
        h0 = np.empty(8)
        _PACK8(h0, 0, -(c0 + g0), -(c1 + g1), -(c2 + g2), -(c3 + g3), -(c4 + g4), -terms.K, -e0, -e1)
        j = p.cog_joint - 1
        a, b = self.shape_joints
        ref = p.theta_ref
        cog_acc = p.cog_kp * wrap(p.cog_ref - ql[j]) - p.cog_kd * qdl[j]
        if p.strategy == "auto":
            kappa = self.auto_kappa(terms)
        elif p.kappa_phi_g:
            kappa = p.kappa_at(terms.phi_g - self.model.slope)
        else:
            kappa = p.kappa  # today's law, untouched
        if p.kappa_ramp > 0.0:
            if self._t_first is None:
                self._t_first = t
            blend = (t - self._t_first) / p.kappa_ramp
            if blend < 1.0:
                kappa = 1.0 + (kappa - 1.0) * max(blend, 0.0)
        phi_g_des = kappa * terms.phi_grav
        acc_a = p.kp * wrap(ref[a] - ql[a]) - p.kd * qdl[a]  # Eq. (21)
        acc_b = p.kp * wrap(ref[b] - ql[b]) - p.kd * qdl[b]
        fixed_g = (j, ModeMatrices.PHI_G_COL)
        fixed_s = (a, b)
        # M_G and M_S (the columns of [W Z] without their fixed ones) gathered in one call, and both
        # condition numbers every step from one batched SVD (Sec. 4.3 reports them along the trajectory)
        take = self._take_index(fixed_g, fixed_s)
        both = W.take(take)
        sg, ss = (_SVD_VALUES(both, signature="d->d") if _SVD_VALUES is not None
                  else np.linalg.svd(both, compute_uv=False)).tolist()
        if not (sg[7] >= 0.0 and ss[7] >= 0.0):  # NaN: LAPACK did not converge (singular_values())
            raise SingularError(f"SVD of the mode matrices did not converge (singular values {sg}, {ss})")
        # (an exactly singular matrix has cond = inf, as numpy's division gave: flagged singular)
        cond_g = sg[0] / sg[7] if sg[7] > 0.0 else math.inf
        cond_s = ss[0] / ss[7] if ss[7] > 0.0 else math.inf
        singular = False
        sol: np.ndarray | None = None
        if mode in ("cog", "shape"):
            cog = mode == "cog"
            fixed, values = (fixed_g, (cog_acc, phi_g_des)) if cog else (fixed_s, (acc_a, acc_b))
            A = both[0 if cog else 1]
            # the fixed columns moved to the right-hand side (ModeMatrices.mode_system)
            rhs = h0 - W[:, fixed[0]] * values[0] - W[:, fixed[1]] * values[1]
            cond = cond_g if cog else cond_s
            singular = cond > p.cond_limit
            # (a finite condition number within the limit: the matrix is regular)
            x = _clamped_solve(A, rhs, p.cond_limit) if singular else _solve_regular(A, rhs)
            tau_cmd = x[6:8].copy()  # the torque columns are the last two unknowns
            desired = phi_g_des if cog else float("nan")
            if not singular:
                sol = np.empty(10)
                sol[self._cols(fixed)] = x
                sol[fixed[0]], sol[fixed[1]] = values
        elif tau_profile is not None:  # the stored open-loop profile: nothing to solve
            tau_cmd, cond, desired = tau_profile, float("nan"), float("nan")
        else:  # passive, idle: no torque
            tau_cmd, cond, desired = np.zeros(2), float("nan"), float("nan")
        feedback, phase = None, math.nan
        if self._tracking is not None and mode in ("cog", "shape", "profile"):
            tau_fb, corr = self._tracking.feedback(terms.phi_g - self.model.slope, q, qd)
            # a gain or reference that overflows (never on a stored plan) leaves the law's own torque:
            # a NaN never reaches the saturation step, let alone the actuators
            if math.isfinite(float(tau_fb.sum())):
                # the torque no longer comes from the mode's (clamped) solve: its singularity does
                # not bound it; the condition numbers are still reported
                tau_cmd, feedback, sol, singular = tau_fb, corr, None, False
                phase = self._tracking.phase
        # saturation: a separate step on the law's output (saturate(), on two floats)
        t0, t1 = tau_cmd.tolist()
        lim0, lim1 = self._limit_f
        s0, s1 = min(max(t0, -lim0), lim0), min(max(t1, -lim1), lim1)
        saturated = s0 != t0 or s1 != t1  # (a NaN compares unequal: flagged, as array_equal does)
        tau = np.array([s0, s1]) if saturated else tau_cmd.copy()
        floor_limited, floor_feasible = False, True
        stale = sol is None or saturated  # the mode's solution is not the prediction under tau
        if p.friction_limit > 0.0:
            # the floor guard: a separate step after saturation (control/floor_guard.py)
            lying = (p.lying_phi_tolerance, p.lying_rate_tolerance)
            g = floor_guard.guard_state(tau, W, h0, terms, self.model.gravity_vector, ql[4], qdl[4],
                                        p.friction_limit, p.normal_force_min, self._limit_f, lying)
            floor_limited, floor_feasible = g.limited, g.feasible
            landing = self._landing_torque(tau, W, h0, terms, q, qd, lying)
            if landing is not None:  # near the landing, a torque that keeps both pivots
                g = replace(g, torque=landing.torque, limited=landing.limited, feasible=True)
                floor_limited, floor_feasible = landing.limited, True
            if floor_limited:
                tau = g.torque
            stale = stale or floor_limited
            if stale and g.pinned is not None and math.isfinite(float(g.pinned.sum())):
                # the prediction under the torque sent, from the guard's solve of the same system
                sol, stale = g.pinned[:, 0] + g.pinned[:, 1:] @ tau, False
        if stale:
            # forward dynamics under the torque actually sent: Eq. (14) with tau known (an exact
            # mode solve already is that, unless saturation or damping changed the torque); a
            # loop that has lost rank (Psi singular) has no prediction, the torque stays defined
            try:
                sol = solve(W[:, :8], h0 - W[:, 8:10] @ tau)
            except SingularError:
                sol = np.full(10, np.nan)
        assert sol is not None  # (not stale: the mode's or the guard's solution)
        return StepResult(mode=mode, torque=tau, torque_commanded=tau_cmd, saturated=saturated,
                          singular=singular, cond=cond, cond_g=cond_g, cond_s=cond_s, phi_g=terms.phi_g,
                          phi_g_dot=terms.phi_g_dot, phi_grav=terms.phi_grav, phi_g_ddot_desired=desired,
                          phi_g_ddot_achieved=float(sol[5]), qdd=sol[:5], force=-sol[6:8], feedback=feedback,
                          phase=phase, floor_limited=floor_limited, floor_feasible=floor_feasible)

    def _landing_torque(self, tau: np.ndarray, W: np.ndarray, h0: np.ndarray, terms: Terms, q: np.ndarray,
                        qd: np.ndarray, lying: tuple[float, float]) -> floor_guard.GuardResult | None:
        """The landing guard's torque (``landing_horizon``), or None: off, not within the horizon,
        or no torque keeps both contacts (the floor guard's for the current one then stands)."""
        p, lg = self.params, self.landing_guard
        if lg is None or p.landing_horizon <= 0.0 or not lg.within(q, qd, p.landing_horizon):
            return None
        limits = GuardLimits(p.friction_limit, p.normal_force_min, self._limit_f, lying)
        return lg.guard(tau, W, h0, terms, q, qd, limits)

    def _take_index(self, fixed_g: tuple[int, int], fixed_s: tuple[int, int]) -> np.ndarray:
        """Flat indices into the 8x10 ``[W Z]`` that gather (M_G, M_S) as a 2x8x8 stack (cached)."""
        key = (fixed_g, fixed_s)
        idx = self._take_cache.get(key)
        if idx is None:
            rows = np.arange(8)[:, None] * 10
            idx = self._take_cache[key] = np.stack([rows + self._cols(fixed_g)[None, :],
                                                    rows + self._cols(fixed_s)[None, :]])
        return idx

    def _cols(self, fixed: tuple[int, int]) -> np.ndarray:
        cols = self._col_cache.get(fixed)
        if cols is None:
            cols = self._col_cache[fixed] = ModeMatrices.unknown_columns(fixed)
        return cols
