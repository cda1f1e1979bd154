"""The landing guard: a command sent just before a landing must also suit the contact after it.

A command reaches the joints a loop latency after the state it was computed from was sampled (the
sensor's latency, the controller's period, the command's latency: 3-10 ms on the robot). The law of
a step runs until the estimator declares the landing, so the last commands of a step arrive after
the impact, on the new pivot. There they can be wrong by a lot: at the end of step 3 of the full
turn (case C, shape mode near the torque limit) the old pivot needs about 3 N m to hold, and the
same torque on the new pivot of case D, which starts released, asks 2.6 times the floor's friction
coefficient of it (zero torque there: 0.02). Through the suite, that slip 0.5-1.5 ms after the
third landing was the most common end of the full turn on calibrated sampled robots.

Within ``horizon`` s of the predicted contact (the landing vertex's height over its descent rate)
the guard sends the torque closest to the law's saturated torque that keeps the floor guard's
friction and normal-force limits on both contacts: the current pivot at the current state and at
the state of the contact (carried there with the law's predicted accelerations: near a landing the
floor's demand changes within a latency, 0.9 to 1.8 times mu for zero torque in 6 ms at the end of
step 5), and the next case's pivot at the post-impact state the impact map predicts from it
(:func:`fivebar_ros.model.impact.predict_impact`). Where no torque within the limits satisfies both,
the floor guard's torque for the current contact stands (the guard never breaks the torque limit,
and never gives up the contact the robot is on for the one it is about to meet).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fivebar_ros.control import floor_guard
from fivebar_ros.errors import ModelError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, Terms
from fivebar_ros.model.impact import LANDING_VERTEX, predict_impact


@dataclass(frozen=True)
class GuardLimits:
    """The floor guard's limits (``ControlParams``): ``friction`` (|F_t|/F_n), ``normal_min`` (N),
    ``torque_limit`` (N m per actuator), ``lying`` (phi rad, its rate rad/s: near the floor)."""

    friction: float
    normal_min: float
    torque_limit: tuple[float, float]
    lying: tuple[float, float]


def time_to_contact(model: CaseModel, q: np.ndarray, qd: np.ndarray) -> float:
    """Seconds until the landing vertex (link 2's far end) reaches the floor at its present descent
    rate; inf when it is not descending. 0 or less: on or below the floor."""
    _t1, t2, _t3, _t4, phi = np.asarray(q, dtype=float).tolist()
    l2 = float(model.lengths[1])
    height = model.vertex_heights(q)[LANDING_VERTEX]
    # the vertex is at l2 (cos, sin)(phi + theta2) from the pivot: its height's rate
    rate = l2 * math.cos(phi + t2) * (float(qd[4]) + float(qd[1]))
    if rate >= 0.0:
        return -math.inf if height <= 0.0 else math.inf
    return height / -rate


#: Eq. (14) of a case at a state: ``[W Z]`` (8x10) and its right-hand side (8,) from the state's terms
#: and the case's torque columns (the law's :class:`~fivebar_ros.control.law.ModeMatrices`)
Equations = Callable[[Terms, np.ndarray], tuple[np.ndarray, np.ndarray]]


class LandingGuard:
    """The landing guard of one step's law (see the module docstring): ``model`` the step's case
    model, ``next_model`` the next case's (the law's own robot model, not the plant's), ``equations``
    how the law builds Eq. (14)."""

    def __init__(self, model: CaseModel, next_model: CaseModel, equations: Equations) -> None:
        if next_model.case.name != model.case.next_case:
            raise ModelError(f"landing guard: next_model is case {next_model.case.name!r}, case "
                             f"{model.case.name!r} lands in {model.case.next_case!r}")
        self.model = model
        self.next_model = next_model
        self._equations = equations

    def within(self, q: np.ndarray, qd: np.ndarray, horizon: float) -> bool:
        """Whether the predicted contact is within ``horizon`` s (or already due) at this state."""
        return time_to_contact(self.model, q, qd) <= horizon

    def at_contact(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, lying: bool
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The state at the predicted contact (rad, rad/s): (q, qd) carried over the time to contact
        with the accelerations ``qdd`` (rad/s^2, the law's prediction under its torque) held, back on
        the loop; ``lying``: phi and its rate stay 0 (the floor link held)."""
        tc = max(time_to_contact(self.model, q, qd), 0.0)
        qc = np.asarray(q, dtype=float) + tc * np.asarray(qd, dtype=float) + 0.5 * tc * tc * qdd
        qdc = np.asarray(qd, dtype=float) + tc * qdd
        lengths = self.model.lengths
        # back on the loop by one Gauss-Newton step (the carried shape is closed to first order; the
        # step leaves far less than the prediction's own error), not the estimator's full projection
        P = kin.psi(qc[:4], lengths)[:, :4]
        try:
            theta = qc[:4] - P.T @ np.linalg.solve(P @ P.T, kin.closure_residual(qc[:4], lengths))
        except np.linalg.LinAlgError:
            theta = np.asarray(q[:4], dtype=float)
        out_q = np.array([*theta, 0.0 if lying else qc[4]])
        out_qd = np.array([*kin.project_velocity(theta, qdc[:4], lengths), 0.0 if lying else qdc[4]])
        return out_q, out_qd

    def pieces(self, model: CaseModel, q: np.ndarray, qd: np.ndarray, limits: GuardLimits
               ) -> floor_guard.Pieces | None:
        """The floor guard's pieces of ``model`` (this case's or the next) at (q, qd)."""
        terms: Terms = model.terms(q, qd)
        W, h0 = self._equations(terms, model.torque_columns)
        return floor_guard.contact_pieces(W, h0, terms, model.gravity_vector, float(q[4]), float(qd[4]),
                                          limits.friction, limits.normal_min, limits.torque_limit, limits.lying)

    def guard(self, torque: np.ndarray, W: np.ndarray, h0: np.ndarray, terms: Terms, q: np.ndarray,
              qd: np.ndarray, limits: GuardLimits) -> floor_guard.GuardResult | None:
        """The torque closest to ``torque`` (N m, saturated) that keeps the floor on the current pivot
        now (Eq. 14's ``W``, ``h0`` at (q, qd) with its ``terms``) and at the predicted contact
        (:meth:`at_contact`, with the accelerations under ``torque``), and on the next pivot after the
        impact predicted there; None when no torque keeps all three (or one has no prediction)."""
        gv = self.model.gravity_vector
        phi, phi_dot = float(q[4]), float(qd[4])
        now = floor_guard.contact_pieces(W, h0, terms, gv, phi, phi_dot, limits.friction, limits.normal_min,
                                         limits.torque_limit, limits.lying)
        lying = floor_guard.near_floor(phi, phi_dot, limits.lying)
        if lying:  # held by the floor unless the torque lifts it: the rest phase's accelerations then
            qdd = floor_guard.accelerations(W, h0, terms, gv, False, torque)
            lying = not qdd[4] > 0.0
        qdd = floor_guard.accelerations(W, h0, terms, gv, lying, torque)
        if now is None or not math.isfinite(float(qdd.sum())):
            return None
        qc, qdc = self.at_contact(q, qd, qdd, lying)
        before = self.pieces(self.model, qc, qdc, limits)
        try:
            _mode, qn, qdn = predict_impact(self.model, self.next_model, qc, qdc)
        except ModelError:
            return None
        after = self.pieces(self.next_model, qn, qdn, limits)
        if before is None or after is None:
            return None
        every = [a + b + c for a in now for b in before for c in after]
        return floor_guard.closest_in(torque, every, limits.torque_limit)
