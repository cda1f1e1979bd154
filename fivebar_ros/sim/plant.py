"""A simulated robot for the mock driver and the CAN emulator: the rolling simulator's plant with
contact changes, resting on the floor, and the physical sensor view.

State is kept in the current contact case's model coordinates; :meth:`RollingPlant.sensors` gives
what the robot's sensors see (the four encoder angles and rates, the gyro rate of base_link,
physical names, front view). Contacts:

- **rolling** about the pivot: the constrained dynamics of :class:`fivebar_ros.sim.simulator.RollingSimulator`;
- **resting** on the floor link (phi held at 0 by the floor) when phi reaches 0 with phi_dot <= 0;
  the robot leaves the rest when the floor would have to pull (the phi acceleration with phi free
  turns positive);
- **landing**: when the far end of link 2 reaches the floor, the contact instant is located inside
  the physics step (:func:`fivebar_ros.sim.multistep.locate_contact`) and the closed-chain impact map
  (:func:`fivebar_ros.model.impact.impact_map`: the new contact sticks and stops, the loop stays closed, the
  old pivot lifts or, if it would have to enter the floor, stops too) gives the post-impact state in
  ``case.next_case``, the new floor link's case: rolling on about the new pivot ("release"), or lying
  on the new floor link with the shape still moving ("rest"), as the offline multi-step runner does.
  The rest of the step is integrated in the new case. :attr:`RollingPlant.impacts` keeps each
  :class:`~fivebar_ros.model.impact.ImpactResult`. Lying, the far end of link 2 can land too (link 2
  coming down flat beside the floor link): the same impact map, from a phi rate of 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.contact import LANDING_CANDIDATES, NEXT_PIVOT_VERTEX, landing_vertex
from fivebar_ros.model.dynamics import VERTEX_NAMES, CaseModel, RobotModel
from fivebar_ros.errors import InputError, ModelError
from fivebar_ros.model.plant_description import PlantDescription
# (imported here, not at the first landing: the mock driver's real-time clock thread steps the plant,
# and importing scipy.optimize there stalled it for ~0.24 s)
from fivebar_ros.model.impact import impact_map
from fivebar_ros.sim.multistep import (lying_vertex_down, locate_contact, locate_lying_contact, lying_landing,
                                       project_rest, rest_step)
from fivebar_ros.sim.simulator import NEAR_FLOOR, PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, plant_config


@dataclass
class Sensors:
    """What the robot's sensors measure at one instant (rad, rad/s; front view)."""

    joint_names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    gyro_rate: float
    base_angle: float


def sensor_view(robot_model: RobotModel, x: np.ndarray, xd: np.ndarray, torque: np.ndarray) -> Sensors:
    """What the sensors see of the physical state (x, xd: the encoder joints then the base_link angle,
    rad, rad/s, front view) under the actuators' ``torque`` (N m): the four encoders, their rates and
    measured efforts (the actuators' torques on their joints, 0 on the passive ones), the gyro rate."""
    robot = robot_model.robot
    names, index = _effort_map(tuple(robot.encoder_joints), tuple(robot.actuated_joints))
    tq = torque.tolist()
    effort = np.array([tq[i] if i >= 0 else 0.0 for i in index])
    return Sensors(names, x[:4].copy(), xd[:4].copy(), effort, float(xd[4]), float(x[4]))


@lru_cache(maxsize=16)
def _effort_map(encoder_joints: tuple[str, ...], actuated_joints: tuple[str, ...]
                ) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """Per encoder joint the index of its actuator in the torque vector (-1: passive), computed once."""
    return encoder_joints, tuple(actuated_joints.index(j) if j in actuated_joints else -1 for j in encoder_joints)


#: s, a remainder of a physics step after a landing shorter than this is not integrated (round-off)
MIN_REMAINDER = 1e-9
#: the event of a floor contact the plant has no model for (see :meth:`RollingPlant.blocked`)
UNMODELLED_CONTACT = "unmodelled_contact"
#: while rolling, the vertices besides the next pivot (whose landing is the impact map's)
OTHER_VERTICES = tuple(v for v in LANDING_CANDIDATES if v != NEXT_PIVOT_VERTEX)


class RollingPlant:
    """The simulated robot. ``step(torque, dt)`` advances by ``dt`` s with actuator torques held (N m)."""

    def __init__(self, robot_model: RobotModel, case: str = "A", slope: float = 0.0,
                 q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0, physics_dt: float = 1e-3, *,
                 torque_gain: tuple[float, float] = (1.0, 1.0),
                 joint_friction: tuple[tuple[str, float, float], ...] = ()) -> None:
        self.robot_model = robot_model
        self.slope = float(slope)
        self.physics_dt = float(physics_dt)
        #: the plant's actuator and joint errors (:class:`~fivebar_ros.sim.simulator.SimConfig`'s fields):
        #: the joints get ``torque_gain`` x the torque applied by :meth:`step`; friction at every joint
        self._errors = SimConfig(torque_gain=(float(torque_gain[0]), float(torque_gain[1])),
                                 joint_friction=tuple(joint_friction)).validate()
        self.t = 0.0
        self.landings = 0
        self.impacts: list = []  # ImpactResult per landing (fivebar_ros.model.impact)
        self._set_case(case)
        q, qd = np.array(q0, dtype=float), np.array(qd0, dtype=float)
        self.q, self.qd = self._sim.project(q, qd)
        self.resting = bool(self.q[4] <= 0.0 and self.qd[4] <= 0.0)
        self.torque = np.zeros(2)
        #: why the plant stopped (empty: it runs): a vertex reached the floor where the plant has no
        #: contact model for it (the coupling or the theta4 joint, rolling or lying on the floor link). The plant then holds its last state above the floor at rest
        #: rather than letting the chain pass through the floor.
        self.blocked = ""

    def _set_case(self, name: str) -> None:
        self.case_model: CaseModel = self.robot_model.case_model(name, self.slope)
        self.case = self.case_model.case
        # the case's physical <- model map x = A^-1 (q - b), inverted once (A is an integer matrix with
        # an integer inverse, so this equals case.to_physical to round-off; a solve per read cost 4 us)
        self._a_inv = np.linalg.inv(self.case.A)
        self._b = np.asarray(self.case.b, dtype=float)
        self._sim = RollingSimulator(self.case_model, None,
                                     replace(self._errors, physics_dt=self.physics_dt, rate_hz=1.0 / self.physics_dt))

    @classmethod
    def from_description(cls, plant: PlantDescription, case: str = "A", slope: float = 0.0,
                         q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0, physics_dt: float = 1e-3
                         ) -> RollingPlant:
        """The plant of a :class:`~fivebar_ros.model.plant_description.PlantDescription`: its rigid
        body (:meth:`PlantDescription.robot_model`), its motors' torque gains and its joints' friction.
        Its floor mu, sensor errors and latencies are for the caller (the pinned plant does not slip;
        :meth:`sensors` is noise-free). ``q0`` must close the plant's own loop."""
        cfg = plant_config(SimConfig(), plant)
        return cls(plant.robot_model(), case, slope, q0, qd0, physics_dt, torque_gain=cfg.torque_gain,
                   joint_friction=cfg.joint_friction)


    def step(self, torque: np.ndarray, dt: float) -> list[str]:
        """Advance ``dt`` s under ``torque`` (2,, N m, held); returns the contact events that happened."""
        torque = np.array(torque, dtype=float)  # a copy: the caller may reuse its array
        if torque.shape != (2,) or not math.isfinite(sum(torque.tolist())):
            raise InputError(f"plant torque must be 2 finite numbers (N m), got {torque.tolist()}")
        self.torque = torque
        events: list[str] = []
        n = max(1, math.ceil(dt / self.physics_dt - 1e-9))
        h = dt / n
        for _ in range(n):
            self._advance(torque, h, events)
            self.t += h
        return events

    def _advance(self, torque: np.ndarray, h: float, events: list[str]) -> None:
        """One physics step of ``h`` s (a landing inside it: the impact, then the rest of it in the new case)."""
        if self.blocked:
            return
        tau_model = self._sim.generalized(torque)
        if self.resting:
            free, _ = self._sim.accelerations(self.q, self.qd, tau_model)
            if free[4] > 0.0:
                self.resting = False
                events.append("lift_from_rest")
        if self.resting:
            # lying on the floor link: the multi-step runner's resting dynamics and integrator (RK4 of
            # fivebar_ros.sim.multistep.rest_accelerations, then its projection: loop closed, phi = 0
            # and phi_dot = 0 exactly), so that a trial's rest phase is the offline one
            q_prev, qd_prev = self.q, self.qd
            self.q, self.qd = rest_step(self._sim, self.q, self.qd, tau_model, h)  # the offline runner's step
            if lying_vertex_down(self.case_model, self.q):
                t_contact, qc, qdc = locate_lying_contact(self._sim, q_prev, qd_prev, tau_model, h)
                if lying_landing(self.case_model, qc):
                    # a crawl's landing: link 2 comes down flat beside the lying floor link, onto the
                    # next pivot, and the impact map takes it as a landing from rolling (as offline)
                    self._impact(qc, qdc)
                    events.append("landed")
                    if h - t_contact > MIN_REMAINDER:
                        self._advance(torque, h - t_contact, events)
                    return
            self._check_unmodelled(q_prev, LANDING_CANDIDATES, events)
            return
        q_prev, qd_prev = self.q, self.qd
        self.q, self.qd = self._sim.advance(self.q, self.qd, tau_model, h)  # rk4, then project
        if self.q[4] <= 0.0 and self.qd[4] <= 0.0:
            # back on the floor link: a plastic impact there, the mass-weighted projection onto the
            # resting manifold (loop closed, phi = 0, phi_dot = 0) of the multi-step runner's hop
            # (fivebar_ros.sim.multistep.project_rest). Zeroing phi_dot and then projecting onto the
            # loop alone is no impulse and left the shape rates after a hop ~1 deg of phi_G off it
            self.q, self.qd = project_rest(self._sim, self.q, self.qd)
            self.resting = True
            events.append("fell_back")
        elif self.case_model.vertex_heights(self.q)[1] <= NEAR_FLOOR and self.case_model.vertices(self.q)[1, 1] <= 0.0:
            # (the exact vertex decides; the float height only spares computing it far from the floor)
            t_contact = self._land(q_prev, qd_prev, tau_model, h)
            events.append("landed")
            rest = h - t_contact
            if rest > MIN_REMAINDER:
                self._advance(torque, rest, events)
        else:
            self._check_unmodelled(q_prev, OTHER_VERTICES, events)

    def _check_unmodelled(self, q_prev: np.ndarray, vertices: tuple[int, ...], events: list[str]) -> None:
        """Block the plant (:attr:`blocked`) if one of ``vertices`` is at or below the floor now: the
        state goes back to ``q_prev`` (above the floor) at rest, and the event is reported once."""
        heights = self.case_model.vertex_heights(self.q)
        if min(heights[v] for v in vertices) > NEAR_FLOOR:
            return
        v = landing_vertex(self.case_model.vertices(self.q))
        if v is None or v not in vertices:
            return
        self.blocked = (f"the {VERTEX_NAMES[v]} vertex reached the floor at t={self.t:.4f} s in case "
                        f"{self.case.name} (no contact model for it): plant stopped")
        self.q, self.qd = q_prev.copy(), np.zeros(5)
        events.append(UNMODELLED_CONTACT)

    def _land(self, q: np.ndarray, qd: np.ndarray, tau_model: np.ndarray, h: float) -> float:
        """The landing inside the step of ``h`` s from (q, qd): the impact map at the contact instant;
        the plant goes on in the next case. Returns the contact time after the step's start (s)."""
        t_contact, qc, qdc = locate_contact(self._sim, q, qd, tau_model, h)
        self._impact(qc, qdc)
        return t_contact

    def _impact(self, qc: np.ndarray, qdc: np.ndarray) -> None:
        """The landing at the contact state (qc, qdc): the impact map; the plant goes on in the next case."""
        try:
            res = impact_map(self.robot_model, self.case.name, qc, qdc, self.slope)
        except (InputError, ModelError):
            # no consistent impact at the located contact (round-off at a grazing landing): as a
            # perfectly inelastic one, at rest on the new floor link
            x = self.case.to_physical(qc)
            self._set_case(self.case.next_case)
            q_new = self.case.to_model(x)
            q_new[4] = 0.0
            self.q, self.qd = self._sim.project(q_new, np.zeros(5))
            self.resting = True
            self.landings += 1
            return
        self.impacts.append(res)
        self._set_case(res.case)
        q_new, qd_new = res.q.copy(), res.qd.copy()
        self.resting = res.mode == "rest" or (q_new[4] <= 0.0 and qd_new[4] <= 0.0)
        if self.resting:  # lying on the new floor link: phi held at 0 by the floor
            q_new[4], qd_new[4] = 0.0, 0.0
        self.q, self.qd = self._sim.project(q_new, qd_new)
        if self.resting:
            self.qd[4] = 0.0
        self.landings += 1

    def reaction(self, torque: np.ndarray) -> np.ndarray:
        """The floor's total reaction m (a_G - g) (N; the case's floor frame: x along the floor, y up)
        under ``torque`` (2,, N m) now, rolling about the pivot or lying on the floor link: what the
        multi-step runner logs per row (its friction use is |x| / (mu y))."""
        from fivebar_ros.sim.multistep import floor_reaction

        tau_model = self._sim.generalized(np.asarray(torque, dtype=float))
        return floor_reaction(self._sim, self.q, self.qd, tau_model, self.resting)

    def physical(self) -> tuple[np.ndarray, np.ndarray]:
        """Physical coordinates and rates: (encoder joints..., base_link angle), front view, rad."""
        return self._a_inv @ (self.q - self._b), self._a_inv @ self.qd

    def sensors(self) -> Sensors:
        """The four encoders and the gyro as the robot measures them (noise-free; add noise outside)."""
        x, xd = self.physical()
        return sensor_view(self.robot_model, x, xd, self.torque)

    def ground_truth(self) -> dict[str, object]:
        """Model-label truth: case, q, qd, phi_G and its rate, COG and its rate (floor frame)."""
        phi_g, phi_g_dot, com, com_dot = self.case_model.phi_g(self.q, self.qd)
        return {"case": self.case.name, "q": self.q.copy(), "qd": self.qd.copy(), "phi_g": phi_g,
                "phi_g_dot": phi_g_dot, "com": com, "com_dot": com_dot, "resting": self.resting,
                "residual": float(np.hypot(*kin.closure_residual(self.q[:4], self.case_model.lengths)))}
