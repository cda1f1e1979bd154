"""The closed-chain impact map of a landing.

A roll in case X ends when the far end of model link 2 (the model ``theta1`` vertex, see
:meth:`fivebar_ros.sim.simulator.RollingSimulator.check_events`) reaches the floor. That vertex becomes
the pivot of ``X.next_case`` (cases.py). The rolling model pins the old pivot, so it cannot express
the impulse that lets the old pivot move: the impact is computed on a **7-DOF planar floating chain**,
the pre-impact case's model coordinates with the pivot set free,

    Q = (x_b, y_b, theta1, theta2, theta3, theta4, phi),

``(x_b, y_b)`` the old pivot's position in the pre-impact floor frame (m; 0 at the impact, at rest
before it). Its inertia follows from the pinned model's: translating the base moves every link's
centre of mass with it, so ``M7 = [[m I, m J_G], [m J_G^T, M5]]`` (J_G the COG Jacobian, M5 Eq. 8).

**Impact model** (rigid, instantaneous; gravity and motor torques are finite, so they give no impulse):

- the new contact is perfectly inelastic and sticking: its velocity becomes zero, both components;
- the loop stays closed: ``Psi qd+ = 0`` (the coupling's internal impulse is a Lagrange multiplier);
- the old pivot is released: no impulse acts there **if** its post-impact normal velocity is >= 0
  (``mode = "release"``: it lifts off or slides along the floor). Otherwise the old pivot would have to
  enter the floor, so it takes a normal impulse >= 0 as well and ends at rest
  (``mode = "rest"``: link 2 lands flat, both its ends stop). This is the one-contact linear
  complementarity problem at the old pivot; exactly one of the two holds, and the map checks that.

``M7 (Q+ - Q-) = C^T Lambda, C Q+ = 0`` with C the stacked constraint rows is solved as one KKT system.
With no impulse at the old pivot, the angular momentum about the new pivot is conserved (the contact
impulse has no arm there, the loop impulse is internal); the kinetic energy never grows (the map is
an M7-orthogonal projection onto the constraint space).

The post-impact state is mapped into the next case's model coordinates through the physical
coordinates (``case.to_physical`` / ``next.to_model``). With the new pivot at rest, the next case's
pinned model holds the whole post-impact motion; its ``phi`` is the angle of old link 2 from the floor,
0 at the landing up to the contact's height tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.contact import NEXT_PIVOT_VERTEX
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.errors import InputError, ModelError

#: index of the landing vertex (model theta1 joint, the far end of link 2) in CaseModel.vertices
LANDING_VERTEX = NEXT_PIVOT_VERTEX
#: the map applies at the contact: the landing vertex must be this close to the floor (m)
CONTACT_HEIGHT_TOL = 1e-6
#: a landing vertex moving up faster than this (m/s) is separating: there is no impact to map
APPROACH_TOL = 1e-9
#: post-impact old-pivot normal velocity below -this (m/s) violates the release hypothesis
RELEASE_TOL = 1e-9
#: a rest-mode normal impulse at the old pivot below -this (N s) means the LCP has no solution
IMPULSE_TOL = 1e-9
#: impact modes, see the module docstring
IMPACT_MODES = ("release", "rest")


@dataclass(frozen=True)
class ImpactResult:
    """One landing. Vectors in the pre-impact case's floor frame unless named ``next``.

    ``q``/``qd``: the post-impact state in ``case`` (the next case) model coordinates (rad, rad/s).
    ``qd7_minus``/``qd7_plus``: floating-chain rates (m/s for the base, rad/s). ``impulse_contact``
    (tangential x, normal y; N s) acts on the robot at the new pivot; ``impulse_old`` is the normal
    impulse at the old pivot (0 in release mode); ``impulse_loop`` the loop-closure multiplier (N s).
    ``kinetic_before``/``kinetic_after`` (J); ``momentum_before``/``momentum_after`` (kg m^2/s): the
    angular momentum about the new pivot, counter-clockwise in the model view positive.
    ``old_pivot_velocity`` and ``contact_velocity`` (m/s) after the impact; ``contact_point`` (m) the
    new pivot's position; ``contact_height`` (m) the landing vertex's height it was mapped at.
    ``phi_mapped`` the next case's phi as mapped (rad, ~0). ``next_residual`` the next case's
    loop-closure residual (m).
    """

    from_case: str
    case: str
    mode: str
    q: np.ndarray
    qd: np.ndarray
    qd7_minus: np.ndarray
    qd7_plus: np.ndarray
    impulse_contact: np.ndarray
    impulse_old: float
    impulse_loop: np.ndarray
    kinetic_before: float
    kinetic_after: float
    momentum_before: float
    momentum_after: float
    old_pivot_velocity: np.ndarray
    contact_velocity: np.ndarray
    contact_point: np.ndarray
    contact_height: float
    phi_mapped: float
    next_residual: float

    @property
    def energy_lost(self) -> float:
        """Kinetic energy the impact dissipates (J, >= 0)."""
        return self.kinetic_before - self.kinetic_after

    @property
    def impulse_ratio(self) -> float:
        """|tangential| / normal impulse at the new contact: the impulsive friction a sticking
        impact needs (compare with mu); inf if the normal impulse is not positive."""
        n = float(self.impulse_contact[1])
        return abs(float(self.impulse_contact[0])) / n if n > 0 else math.inf


def floating_mass_matrix(model: CaseModel, q: np.ndarray) -> np.ndarray:
    """7x7 inertia of the floating chain ``(x_b, y_b, theta1..4, phi)`` at q (kg, kg m, kg m^2)."""
    q = np.asarray(q, dtype=float)
    M5, _ = model.mass_and_bias(q, np.zeros(5))
    mJ = model.mass * model.com_jacobian(q)
    M7 = np.zeros((7, 7))
    M7[:2, :2] = model.mass * np.eye(2)
    M7[:2, 2:] = mJ
    M7[2:, :2] = mJ.T
    M7[2:, 2:] = M5
    return M7


def contact_jacobian(model: CaseModel, q: np.ndarray) -> np.ndarray:
    """2x7 Jacobian of the landing vertex's floor-frame velocity in the floating chain (m/rad).

    The vertex is the end of link 2: ``r_b + l2 (cos(phi + theta2), sin(phi + theta2))``.
    """
    l2 = float(model.lengths[1])
    a = float(q[4] + q[1])
    J = np.zeros((2, 7))
    J[:, :2] = np.eye(2)
    col = l2 * np.array([-math.sin(a), math.cos(a)])
    J[:, 3] = col  # theta2
    J[:, 6] = col  # phi
    return J


def loop_jacobian(model: CaseModel, q: np.ndarray) -> np.ndarray:
    """2x7 loop-closure rows ``[0 0 Psi]`` (Eq. 7): the base translation does not change the shape."""
    J = np.zeros((2, 7))
    J[:, 2:] = kin.psi(np.asarray(q[:4], dtype=float), model.lengths)
    return J


def rotation_twist(point: np.ndarray) -> np.ndarray:
    """Floating-chain rates of a rigid unit rotation (rad/s) of the robot about ``point`` (m),
    base at the origin: the base moves with ``z x (0 - point)``, the shape not at all."""
    return np.array([float(point[1]), -float(point[0]), 0.0, 0.0, 0.0, 0.0, 1.0])


def angular_momentum(M7: np.ndarray, qd7: np.ndarray, point: np.ndarray) -> float:
    """Angular momentum about ``point`` (kg m^2/s): the generalised momentum ``M7 qd7`` paired with
    the rigid rotation about that point (base at the origin of the floor frame)."""
    return float(rotation_twist(point) @ (M7 @ qd7))


def solve_impact(M7: np.ndarray, C: np.ndarray, qd_minus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``M (qd+ - qd-) = C^T Lambda, C qd+ = 0`` as one KKT system: (qd+, Lambda)."""
    n, k = M7.shape[0], C.shape[0]
    kkt = np.zeros((n + k, n + k))
    kkt[:n, :n] = M7
    kkt[:n, n:] = -C.T
    kkt[n:, :n] = C
    rhs = np.concatenate([M7 @ qd_minus, np.zeros(k)])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError as exc:
        raise ModelError(f"impact constraints are dependent (rows {C.round(6).tolist()}): {exc}") from exc
    return sol[:n], sol[n:]


def impact_map(robot_model: RobotModel, case: str, q: np.ndarray, qd: np.ndarray,
               slope: float = 0.0) -> ImpactResult:
    """The landing of ``case`` at the contact state (q, qd) (its model coordinates, rad, rad/s).

    Returns the post-impact state in ``case.next_case`` and the diagnostics. Raises
    :class:`InputError` if the landing vertex is not on the floor (|height| > CONTACT_HEIGHT_TOL) or
    moves away from it, :class:`ModelError` if neither impact mode is consistent.
    """
    cm = robot_model.case_model(case, slope)
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    cm.check_state(q, qd)
    point = cm.vertices(q)[LANDING_VERTEX]
    if abs(point[1]) > CONTACT_HEIGHT_TOL:
        raise InputError(f"case {case}: the landing vertex is {point[1]:.3g} m from the floor "
                         f"(the impact map needs it within {CONTACT_HEIGHT_TOL:g} m), q={q.tolist()}")
    qd_minus = np.concatenate([[0.0, 0.0], qd])  # the old pivot is at rest before the impact
    Jc = contact_jacobian(cm, q)
    v_contact = Jc @ qd_minus
    if v_contact[1] > APPROACH_TOL:
        raise InputError(f"case {case}: the landing vertex moves up at {v_contact[1]:.3g} m/s: no impact")
    M7 = floating_mass_matrix(cm, q)
    mode, qd_plus, lam, impulse_old = _impact_rates(cm, q, qd_minus, Jc, M7)
    next_name = cm.case.next_case
    nm = robot_model.case_model(next_name, slope)
    x = cm.case.to_physical(q)
    x_dot = cm.case.to_physical_rate(qd_plus[2:])
    q_next = nm.case.to_model(x)
    qd_next = nm.case.to_model_rate(x_dot)
    q_next[4] = math.remainder(float(q_next[4]), 2.0 * math.pi)
    res = kin.closure_residual(q_next[:4], nm.lengths)
    return ImpactResult(
        from_case=case, case=next_name, mode=mode, q=q_next, qd=qd_next, qd7_minus=qd_minus, qd7_plus=qd_plus,
        impulse_contact=lam[:2].copy(), impulse_old=impulse_old, impulse_loop=lam[2:4].copy(),
        kinetic_before=0.5 * float(qd_minus @ M7 @ qd_minus), kinetic_after=0.5 * float(qd_plus @ M7 @ qd_plus),
        momentum_before=angular_momentum(M7, qd_minus, point), momentum_after=angular_momentum(M7, qd_plus, point),
        old_pivot_velocity=qd_plus[:2].copy(), contact_velocity=Jc @ qd_plus, contact_point=point.copy(),
        contact_height=float(point[1]), phi_mapped=float(q_next[4]), next_residual=float(np.hypot(*res)))


def _impact_rates(cm: CaseModel, q: np.ndarray, qd_minus: np.ndarray, Jc: np.ndarray, M7: np.ndarray
                  ) -> tuple[str, np.ndarray, np.ndarray, float]:
    """The impact's complementarity at the old pivot (module docstring): (mode, floating-chain rates
    after it, the impulses, the old pivot's normal impulse N s). :class:`ModelError` if neither mode
    is consistent."""
    loop = loop_jacobian(cm, q)
    # release: the new contact and the loop only
    C = np.vstack([Jc, loop])
    qd_plus, lam = solve_impact(M7, C, qd_minus)
    if not qd_plus[1] < -RELEASE_TOL:
        return "release", qd_plus, lam, 0.0
    # the old pivot would enter the floor: it takes a normal impulse and stops too
    C = np.vstack([Jc, loop, np.eye(7)[1]])
    qd_plus, lam = solve_impact(M7, C, qd_minus)
    impulse_old = float(lam[4])
    if impulse_old < -IMPULSE_TOL:
        raise ModelError(f"case {cm.case.name}: no consistent impact (release: old pivot normal velocity "
                         f"< 0; rest: old pivot impulse {impulse_old:.3g} N s < 0), q={q.tolist()}")
    return "rest", qd_plus, lam, impulse_old


def predict_impact(cm: CaseModel, nm: CaseModel, q: np.ndarray, qd: np.ndarray
                   ) -> tuple[str, np.ndarray, np.ndarray]:
    """The landing a state shortly before it would make: the impact map of :func:`impact_map` applied
    at (q, qd) (``cm``'s model coordinates, rad, rad/s) as if the landing vertex were on the floor
    now, without its contact checks. Returns (mode, q, qd) in ``nm``'s (the next case's) model
    coordinates, with ``phi`` 0 (the new floor link on the floor). A controller's prediction of the
    contact it is about to meet (control/landing_guard.py): a few millimetres from the floor the
    shape and rates are those of the contact to within the step's motion until then.
    :class:`ModelError` if neither impact mode is consistent."""
    q = np.asarray(q, dtype=float)
    qd_minus = np.concatenate([[0.0, 0.0], np.asarray(qd, dtype=float)])
    mode, qd_plus, _lam, _old = _impact_rates(cm, q, qd_minus, contact_jacobian(cm, q), floating_mass_matrix(cm, q))
    q_next = nm.case.to_model(cm.case.to_physical(q))
    q_next[4] = 0.0
    return mode, q_next, nm.case.to_model_rate(cm.case.to_physical_rate(qd_plus[2:]))
