"""The simulated robot on a real floor contact: MuJoCo behind the interface of :class:`fivebar_ros.sim.plant.RollingPlant`.

:class:`MujocoPlant` steps the MJCF of :mod:`fivebar_ros.sim.mujoco_model` (the chain as a planar free
body, the loop closed by an equality constraint, five contact spheres at the vertices, the floor a
plane with friction). Nothing is pinned: the pivot is held by the contact and friction forces MuJoCo
computes, so lift-off, slip and the landing impact happen (or not) instead of being flagged.

The interface is RollingPlant's: ``step(torque, dt) -> events``, ``sensors()``, ``ground_truth()``
(model labels of the current contact case), ``physical()``, ``t``, ``case`` and ``case_model``.
The contact case is a labelling of the one MuJoCo state: it starts as given, and a landing (the far
end of the case's link 2 touching the floor) makes it ``case.next_case``.

Events, detected at every MuJoCo step from which vertices touch the floor. A vertex starts touching
when its sphere penetrates the floor and stops when it has risen above :data:`LIFT_HEIGHT` (the
hysteresis keeps sub-micrometre chatter of an unloaded or sliding contact from being events):

- ``landed``: a vertex other than the pivot and the far end of link 3 touches the floor; when it is
  the far end of link 2 (the model theta1 joint, the next case's pivot) the case becomes
  ``case.next_case``;
- ``fell_back``: the far end of link 3 (model theta3 joint) touches the floor again;
- ``lift_from_rest``: the far end of link 3 leaves the floor while the pivot stays on it;
- ``lift_off``: no vertex touches the floor any more; ``touch_down``: the pivot touches again after
  having risen (a bounce);
- ``slip``: the pivot's contact point has moved along the floor by more than :data:`SLIP_DISTANCE`
  since it was set down (the sphere's rolling, ``radius * rotation``, is not slip and is subtracted).

:func:`run_plant` runs a controller on any such plant at a fixed rate and returns a
:class:`fivebar_ros.sim.simulator.SimLog`-compatible :class:`PlantLog`, so that ``fivebar-sim --plant
mujoco`` prints the same summary as the Pinocchio simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.cases import ContactCase
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.errors import ConfigError, InputError, ModelError
from fivebar_ros.model.plant_description import PlantDescription
from fivebar_ros.sim.mujoco_model import (
    BASE_JOINTS,
    MujocoParams,
    compile_model,
    coupling_rate_signs,
    device_torque_limits,
    generate_mjcf,
    gravity_vector,
)
from fivebar_ros.sim.multistep import (
    END_DURATION,
    END_LANDED_OTHER,
    END_STEPS,
    MultiStepResult,
    Segment,
    StepLaw,
    step_report,
)
from fivebar_ros.sim.plant import Sensors, sensor_view
from fivebar_ros.sim.simulator import (
    COULOMB_SMOOTHING,
    PAPER_Q0,
    PAPER_QD0,
    RollingSimulator,
    SimConfig,
    SimLog,
    plant_config,
)

try:  # an optional dependency of the core: only this module and mujoco_model.compile_model need it
    import mujoco
except ImportError as _exc:  # pragma: no cover - the project's venv has it (requirements.txt)
    raise ConfigError("the MuJoCo plant needs the mujoco package: pip install mujoco==4.0.0 "
                      f"(requirements.txt) ({_exc})") from _exc

#: the pivot has slipped when its contact point moved this far along the floor since touch-down (m);
#: well above the frictional creep of a sticking contact (micrometres, docs/mujoco.md) and below
#: anything that changes the motion visibly
SLIP_DISTANCE = 1e-3
#: contact hysteresis: a vertex starts touching when its sphere's lowest point is below the floor
#: (signed height < 0) and stops touching only when it is higher than this (m). The soft contact lets a
#: vertex whose load goes to zero chatter at sub-micrometre heights; 0.1 mm is a real lift.
LIFT_HEIGHT = 1e-4
#: initial placement: the pivot sphere's penetration is solved until its normal acceleration is below
#: this (m/s^2), so that the run starts with the contact carrying its load (no settling transient)
PLACE_ACCEL_TOL = 1e-6
#: events that end a :func:`run_plant` run by default: the two outcomes of a step
DEFAULT_STOP_ON = ("landed", "fell_back")
#: when several events happen within one control period, the log row keeps the highest ranked
#: (every event is kept in :attr:`PlantLog.contact_events`)
_EVENT_RANK = ("landed", "fell_back", "lift_off", "slip", "touch_down", "lift_from_rest")


def _wrap(a: float) -> float:
    return math.pi - (math.pi - a) % (2.0 * math.pi)


class MujocoPlant:
    """The simulated robot with MuJoCo floor contact. ``step(torque, dt)`` holds the actuator torques
    (N m, ``RobotParams.actuated_joints`` order) for ``dt`` s.

    ``q0``/``qd0`` are in the model labels of ``case`` (rad, rad/s) as for RollingPlant; the robot is
    put with the pivot's contact sphere touching the floor and the pivot at rest (rolling without
    slip). ``physics_dt`` (s), if given, caps the MuJoCo timestep (default ``params.timestep``);
    ``params`` sets the contact and solver (:class:`fivebar_ros.sim.mujoco_model.MujocoParams`),
    ``torque_limits`` the motors' ctrlrange per actuated joint (default: config/devices.yaml).
    """

    def __init__(self, robot_model: RobotModel, case: str = "A", slope: float = 0.0,
                 q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0, physics_dt: float | None = None,
                 params: MujocoParams | None = None, torque_limits: dict[str, float] | None = None,
                 torque_gain: tuple[float, float] = (1.0, 1.0),
                 joint_friction: tuple[tuple[str, float, float], ...] = ()) -> None:
        # the actuator and joint errors as SimConfig states them (one check for both plants)
        SimConfig(torque_gain=torque_gain, joint_friction=joint_friction).validate()
        self.robot_model = robot_model
        robot = robot_model.robot
        self.slope = float(slope)
        p = (params or MujocoParams()).validate()
        if physics_dt is not None:
            if not (math.isfinite(physics_dt) and physics_dt > 0):
                raise ConfigError(f"physics_dt={physics_dt!r} s must be a finite number > 0")
            if physics_dt < p.timestep:
                p = p.with_(timestep=float(physics_dt))
        self.params = p
        self.t = 0.0
        self.landings = 0
        self.torque = np.zeros(2)
        self._set_case(case)
        limits = torque_limits if torque_limits is not None else device_torque_limits()
        gains = dict(zip(robot.actuated_joints, (float(g) for g in torque_gain), strict=True))
        self.torque_gain = np.array([gains[j] for j in robot.actuated_joints])
        self.xml = generate_mjcf(robot, limits, p, gravity_vector(robot.gravity, self.slope, self.case.view),
                                 torque_gain=gains)
        self.model = compile_model(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        joints = [*robot.encoder_joints, BASE_JOINTS[2]]
        self._qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in joints])
        self._vadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in joints])
        self._slide_q = np.array([m.jnt_qposadr[m.joint(j).id] for j in BASE_JOINTS[:2]])
        self._slide_v = np.array([m.jnt_dofadr[m.joint(j).id] for j in BASE_JOINTS[:2]])
        self._floor = m.geom("floor").id
        self._vertex_geom = {j: m.geom(f"vertex_{j}").id for j in robot.loop_joints}
        self._root = m.body(robot.gyro_link).id
        self._sites = (m.site("left_distal_tip").id, m.site("right_distal_tip").id)
        self._ctrl_limit = np.array(m.actuator_ctrlrange[:, 1])
        self._jac = np.zeros((3, m.nv))
        self._f6 = np.zeros(6)
        self._vel6 = np.zeros(6)
        self._mass = float(mujoco.mj_getTotalmass(m))
        self._steps = 0
        self._friction = self._friction_rows(joint_friction)
        self._place(np.asarray(q0, dtype=float), np.asarray(qd0, dtype=float))
        # the pivot is on the floor by construction: it counts as touching until it rises (a start
        # whose velocities lift it at once reports lift_off)
        self.contacts = self._touching(frozenset({self.case.pivot_joint}))
        self._pivot_ref: tuple[float, float] | None = None
        self.slip = 0.0
        self._slip_flagged = False
        self._update_slip()

    @classmethod
    def from_description(cls, plant: PlantDescription, case: str = "A", slope: float = 0.0,
                         q0: np.ndarray = PAPER_Q0, qd0: np.ndarray = PAPER_QD0, physics_dt: float | None = None,
                         params: MujocoParams | None = None, torque_limits: dict[str, float] | None = None
                         ) -> MujocoPlant:
        """The MuJoCo plant of a :class:`~fivebar_ros.model.plant_description.PlantDescription`: its
        robot (masses, inertias, COMs, lengths), torque gains, joint friction and floor mu (when it
        gives one, else ``params.mu``). Its sensor errors and latencies are for the caller's sensor
        model (:meth:`sensors` is noise-free)."""
        p = params or MujocoParams()
        if plant.mu is not None:
            p = p.with_(mu=float(plant.mu))
        cfg = plant_config(SimConfig(), plant)
        return cls(plant.robot_model(), case, slope, q0, qd0, physics_dt, p, torque_limits,
                   torque_gain=cfg.torque_gain, joint_friction=cfg.joint_friction)

    def _friction_rows(self, joint_friction: tuple[tuple[str, float, float], ...]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """Joint friction as (rows, coulomb, viscous, dof ids): per friction joint its relative rate
        ``rows @ qvel[dofs]`` over the four hinges (the cut coupling through
        :func:`~fivebar_ros.sim.mujoco_model.coupling_rate_signs`); None without friction."""
        if not joint_friction:
            return None
        robot = self.robot_model.robot
        hinges = list(robot.encoder_joints)
        coupling = coupling_rate_signs(robot)
        rows, cs, vs = [], [], []
        for joint, c, v in joint_friction:
            row = np.zeros(len(hinges))
            if joint in hinges:
                row[hinges.index(joint)] = 1.0
            elif joint in robot.loop_joints:
                for j, sign in coupling.items():
                    row[hinges.index(j)] = sign
            else:
                raise ConfigError(f"joint_friction names {joint!r}, not a loop joint of {robot.loop_joints}")
            rows.append(row)
            cs.append(float(c))
            vs.append(float(v))
        return np.array(rows), np.array(cs), np.array(vs), self._vadr[:4].copy()

    def _apply_friction(self) -> None:
        """The joints' friction at the present rates into ``qfrc_applied`` (held over one MuJoCo step:
        explicit in the rates, stable at 0.25 ms with the smoothed Coulomb term)."""
        if self._friction is None:
            return
        rows, c, v, dofs = self._friction
        w = rows @ self.data.qvel[dofs]
        f = -(c * np.tanh(w / COULOMB_SMOOTHING) + v * w)
        self.data.qfrc_applied[dofs] = rows.T @ f

    # -- set-up ------------------------------------------------------------------------------
    def _set_case(self, name: str) -> None:
        self.case_model: CaseModel = self.robot_model.case_model(name, self.slope)
        self.case = self.case_model.case

    def _place(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Model-label (q0, qd0) -> MuJoCo state, pivot sphere on the floor, pivot rolling without slip."""
        CaseModel.check_state(q0, qd0)
        res = kin.closure_residual(q0[:4], self.case_model.lengths)
        if float(np.hypot(*res)) > 1e-6:
            raise InputError(f"initial shape theta={np.degrees(q0[:4]).round(3).tolist()} deg does not close "
                             f"the loop (residual {float(np.hypot(*res)):.3g} m)")
        sim = RollingSimulator(self.case_model, None, SimConfig())
        q, qd = sim.project(q0, qd0)
        m, d = self.model, self.data
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self._qadr] = self.case.to_physical(q)
        d.qvel[self._vadr] = self.case.to_physical_rate(qd)
        mujoco.mj_kinematics(m, d)
        g = self._vertex_geom[self.case.pivot_joint]
        pos = d.geom_xpos[g]
        r = self.params.vertex_radius
        d.qpos[self._slide_q] = (-pos[0], r - pos[2])
        mujoco.mj_forward(m, d)
        w, v = self._geom_motion(g)
        # the pivot vertex's velocity with the base slides at rest, then the slides that make the
        # sphere roll without slipping: centre velocity (-r w, 0), w about -y (counter-clockwise)
        d.qvel[self._slide_v] = (-r * w - v[0], -v[2])
        self._settle_pivot(g)
        self._pivot0 = d.geom_xpos[g][[0, 2]].copy()

    def _settle_pivot(self, geom: int) -> None:
        """Sink the pivot sphere until its contact carries the load: the penetration at which the
        sphere centre's normal acceleration vanishes (secant iterations; sub-micrometre)."""
        m, d = self.model, self.data
        acc = np.zeros(6)
        z0 = float(d.qpos[self._slide_q[1]])  # the sphere just touching

        def normal_acc(depth: float) -> float:
            d.qpos[self._slide_q[1]] = z0 - depth
            mujoco.mj_forward(m, d)
            mujoco.mj_rnePostConstraint(m, d)
            mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_GEOM, geom, acc, 0)
            # MuJoCo's body accelerations are proper accelerations (the world accelerates at -gravity,
            # as an accelerometer measures): add gravity back for the kinematic one
            return float(acc[5] + m.opt.gravity[2])

        p0, p1 = 0.0, 1e-7
        a0, a1 = normal_acc(p0), normal_acc(p1)
        for _ in range(20):
            if abs(a1) < PLACE_ACCEL_TOL or a1 == a0:
                break
            p0, p1, a0 = p1, max(0.0, p1 - a1 * (p1 - p0) / (a1 - a0)), a1
            a1 = normal_acc(p1)
        if abs(a1) >= PLACE_ACCEL_TOL and a1 > 0.0:  # no load to carry: the start lifts the pivot
            normal_acc(0.0)

    def _geom_motion(self, geom: int) -> tuple[float, np.ndarray]:
        """(angular rate about -y rad/s, linear velocity of the geom centre m/s, world) of one geom."""
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_GEOM, geom, self._vel6, 0)
        return -float(self._vel6[1]), self._vel6[3:].copy()

    # -- contact -----------------------------------------------------------------------------
    def heights(self) -> dict[str, float]:
        """Signed height of each vertex sphere's lowest point above the floor (m; < 0: penetrating)."""
        z = self.data.geom_xpos[:, 2]
        r = self.params.vertex_radius
        return {v: float(z[g]) - r for v, g in self._vertex_geom.items()}

    def _touching(self, before: frozenset[str] = frozenset()) -> frozenset[str]:
        """The loop vertices that touch the floor, with the :data:`LIFT_HEIGHT` hysteresis."""
        return frozenset(v for v, h in self.heights().items() if h < 0.0 or (v in before and h <= LIFT_HEIGHT))

    def vertex_force(self, vertex: str) -> np.ndarray:
        """World force (x, z) the floor exerts on ``vertex`` (N; zeros when it does not touch)."""
        d = self.data
        g = self._vertex_geom[vertex]
        total = np.zeros(3)
        for i in range(d.ncon):
            g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
            if g not in (g1, g2) or self._floor not in (g1, g2):
                continue
            mujoco.mj_contactForce(self.model, d, i, self._f6)
            # mj_contactForce gives the force on geom2 from geom1 in the contact frame (normal first)
            f = d.contact.frame[i].reshape(3, 3).T @ self._f6[:3]
            total += f if g2 == g else -f
        return total[[0, 2]]

    def pivot_force(self, case: str | None = None) -> tuple[float, float]:
        """(normal, tangential) force of the floor on the pivot of ``case`` (default: the current
        case), N; tangential along the case's floor-frame x (positive towards +x of the model view;
        the robot tips towards -x)."""
        c = self._labels(case)
        f = self.vertex_force(c.pivot_joint)
        return float(f[1]), float(c.view * f[0])

    def reaction(self, case: str | None = None) -> np.ndarray:
        """Total floor force on the robot in the floor frame of ``case`` (x, y), N: every MuJoCo contact."""
        total = np.zeros(2)
        for v in self._vertex_geom:
            total += self.vertex_force(v)
        return np.array([self._labels(case).view * total[0], total[1]])

    def _update_slip(self) -> None:
        """Accumulate the pivot's slip: centre displacement plus radius x rotation (rolling is no slip)."""
        d = self.data
        pivot = self.case.pivot_joint
        if pivot not in self.contacts:
            self._pivot_ref = None
            return
        g = self._vertex_geom[pivot]
        body = self.model.geom_bodyid[g]
        xm = d.xmat[body]
        x, angle = float(d.geom_xpos[g][0]), math.atan2(xm[6], xm[0])
        if self._pivot_ref is None:  # set down: slip counts from here
            self.slip, self._slip_flagged = 0.0, False
        else:
            x0, a0 = self._pivot_ref
            self.slip += (x - x0) + self.params.vertex_radius * _wrap(angle - a0)
        self._pivot_ref = (x, angle)

    def _detect(self, events: list[str]) -> None:
        """Compare the touching vertices with the previous state's; append the events and relabel."""
        before = self.contacts
        now = self._touching(before)
        self.contacts = now
        case = self.case
        far, next_pivot = case.joints[2], case.joints[0]  # model theta3 joint, model theta1 joint
        if before and not now:
            events.append("lift_off")
        landed = False
        for v in sorted(now - before):
            if v == far:
                events.append("fell_back")
            elif v == case.pivot_joint:  # back down after rising above LIFT_HEIGHT (a bounce)
                events.append("touch_down")
            else:
                events.append("landed")
                landed = landed or v == next_pivot
        if far in before and far not in now and case.pivot_joint in now:
            events.append("lift_from_rest")
        if landed:
            self._land()
        self._update_slip()
        if abs(self.slip) > SLIP_DISTANCE and not self._slip_flagged:
            self._slip_flagged = True
            events.append("slip")

    def _land(self) -> None:
        """Relabel for the next case: its floor link is the model link 2, its pivot the theta1 joint."""
        nxt = self.robot_model.case(self.case.next_case)
        if nxt.view != self.case.view:  # the tilted gravity was set for one rolling direction
            raise ModelError(f"case {self.case.name} -> {nxt.name} reverses the rolling direction on a slope")
        self._set_case(nxt.name)
        self._pivot_ref = None
        self.landings += 1

    # -- stepping ----------------------------------------------------------------------------
    def hold(self, torque: np.ndarray) -> None:
        """Apply ``torque`` (2,, N m) from now on, without advancing time: the derived data (contact
        forces, :meth:`reaction`, :meth:`pivot_force`) become those of the present state under it.

        The torque is saturated to the motors' ctrlrange first (a separate step: ``self.torque`` is
        what is applied).
        """
        torque = np.asarray(torque, dtype=float)
        if torque.shape != (2,) or not np.all(np.isfinite(torque)):
            raise InputError(f"plant torque must be 2 finite numbers (N m), got {torque.tolist()}")
        applied = np.clip(torque, -self._ctrl_limit, self._ctrl_limit)  # saturation
        if np.array_equal(applied, self.torque):
            return
        self.torque = applied
        self.data.ctrl[:] = applied
        mujoco.mj_forward(self.model, self.data)

    def step(self, torque: np.ndarray, dt: float) -> list[str]:
        """Advance ``dt`` s under ``torque`` (2,, N m, held); returns the contact events that happened.

        The torque is saturated to the motors' ctrlrange (a separate step: ``self.torque`` is what is
        applied). MuJoCo steps of ``params.timestep`` are taken so that the plant's clock stays on
        the requested total time (a remainder carries over to the next call).
        """
        torque = np.asarray(torque, dtype=float)
        if torque.shape != (2,) or not np.all(np.isfinite(torque)):
            raise InputError(f"plant torque must be 2 finite numbers (N m), got {torque.tolist()}")
        if not (math.isfinite(dt) and dt >= 0):
            raise InputError(f"plant step dt={dt!r} s must be finite and >= 0")
        self.hold(torque)
        m, d = self.model, self.data
        h = m.opt.timestep
        target = int(round((self.t + dt) / h))
        n = max(0, target - self._steps)
        events: list[str] = []
        for i in range(n):
            self._apply_friction()
            mujoco.mj_step(m, d)  # forward at the state before the step (its contacts), then integrate
            if i > 0:  # that state's contacts; state 0 was checked at the end of the previous call
                self._detect(events)
        if n:
            mujoco.mj_forward(m, d)  # derived data (contacts, forces, COM) of the state reached
            self._detect(events)
        self._steps += n
        self.t += dt
        return events

    # -- views -------------------------------------------------------------------------------
    def physical(self) -> tuple[np.ndarray, np.ndarray]:
        """Physical coordinates and rates: (encoder joints..., base_link angle), front view, rad."""
        return self.data.qpos[self._qadr].copy(), self.data.qvel[self._vadr].copy()

    def _labels(self, case: str | None) -> ContactCase:
        return self.case if case is None or case == self.case.name else self.robot_model.case(case)

    def model_state(self, case: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(q, q_dot) in the model labels of ``case`` (default: the current case), rad, rad/s; phi
        wrapped to (-pi, pi] as the pinned runner's post-impact states are (the base turns a full
        revolution every five landings, so its physical angle grows by 2 pi per turn)."""
        x, xd = self.physical()
        c = self._labels(case)
        q = c.to_model(x)
        q[4] = kin.wrap(float(q[4]))
        return q, c.to_model_rate(xd)

    def sensors(self) -> Sensors:
        """The four encoders and the gyro as the robot measures them (noise-free; add noise outside)."""
        x, xd = self.physical()
        return sensor_view(self.robot_model, x, xd, self.torque)

    def _com(self) -> tuple[np.ndarray, np.ndarray]:
        """World centre of mass (x, z) and its velocity (m, m/s)."""
        d = self.data
        mujoco.mj_jacSubtreeCom(self.model, d, self._jac, self._root)
        return d.subtree_com[self._root][[0, 2]].copy(), (self._jac @ d.qvel)[[0, 2]]

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy in J; potential zero with the centre of mass at the height of the
        initial pivot vertex (the simulator's zero: the pivot's height)."""
        com, _ = self._com()
        g = self.model.opt.gravity[[0, 2]]
        return float(self.data.energy[1]), -self._mass * float(g @ (com - self._pivot0))

    def ground_truth(self, case: str | None = None) -> dict[str, Any]:
        """Model-label truth: q, qd, phi_G and its rate, COG and its rate (floor frame: origin at the
        pivot vertex, x along the model view's x, y up), plus the contact view: touching vertices,
        pivot force (normal, tangential; N), slip (m), the pivot vertex position (world x, z; m) and
        the loop-closure residual (m). Labels and pivot are those of ``case`` (default: the current
        case, which ``"case"`` always names)."""
        c = self._labels(case)
        q, qd = self.model_state(c.name)
        d = self.data
        com, com_dot = self._com()
        g = self._vertex_geom[c.pivot_joint]
        _, v = self._geom_motion(g)
        pivot = d.geom_xpos[g][[0, 2]].copy()
        view = c.view
        rel = np.array([view * (com[0] - pivot[0]), com[1] - pivot[1]])
        rel_dot = np.array([view * (com_dot[0] - v[0]), com_dot[1] - v[2]])
        r2 = float(rel @ rel)
        phi_g = math.atan2(rel[1], rel[0])
        phi_g_dot = float((rel[0] * rel_dot[1] - rel[1] * rel_dot[0]) / r2)
        s1, s2 = self._sites
        return {"case": self.case.name, "q": q, "qd": qd, "phi_g": phi_g, "phi_g_dot": phi_g_dot, "com": rel,
                "com_dot": rel_dot, "resting": self.case.joints[2] in self.contacts,
                "residual": float(np.linalg.norm(d.site_xpos[s1] - d.site_xpos[s2])),
                "contacts": sorted(self.contacts), "pivot_force": self.pivot_force(c.name), "slip": self.slip,
                "pivot_position": pivot}


# -- offline runner ------------------------------------------------------------------------------
class Plant(Protocol):
    """What :func:`run_plant` needs of a plant (RollingPlant-like; MujocoPlant adds the contact view)."""

    t: float
    case_model: CaseModel

    def step(self, torque: np.ndarray, dt: float) -> list[str]: ...  # noqa: D102

    def ground_truth(self) -> dict[str, Any]: ...  # noqa: D102


@dataclass
class PlantLog(SimLog):
    """A :class:`SimLog` of a plant run, plus every contact event and the pivot's contact view.

    ``reaction`` rows are the floor's total force on the robot (case floor frame, N) as the plant
    computes it (MuJoCo: the contact forces); ``pivot_force`` rows (normal, tangential) at the pivot;
    ``contact_events`` every (time, event) including those a row's single ``event`` left out.
    """

    pivot_force: list[tuple[float, float]] = field(default_factory=list)
    slip: list[float] = field(default_factory=list)
    contacts: list[tuple[str, ...]] = field(default_factory=list)
    case: list[str] = field(default_factory=list)
    contact_events: list[tuple[float, str]] = field(default_factory=list)

    def summary(self) -> str:
        """SimLog's line plus the contact events in order."""
        evs = ", ".join(f"{e} {t:.3f} s" for t, e in self.contact_events) or "none"
        return f"{super().summary()}; contact events: {evs}"


def _row_event(events: list[str]) -> str:
    ranked = [e for e in _EVENT_RANK if e in events]
    return ranked[0] if ranked else (events[0] if events else "")


def run_plant(plant: Plant, controller: SwitchingController | None, rate_hz: float, duration: float,
              stop_on: tuple[str, ...] = DEFAULT_STOP_ON) -> PlantLog:
    """Run ``controller`` (None: passive, zero torque) on ``plant`` at ``rate_hz`` for ``duration`` s.

    Each control period reads the plant's model-label state (``ground_truth``: noise-free, no
    latency), computes the torque and holds it for the period (zero-order hold). A row is logged per
    period at the state the controller saw, in the labels of the case the run started in (the
    controller's; a MuJoCo plant relabels at a landing, the ``case`` column follows the plant); its
    ``event`` is the (highest ranked) event of the period that led to that state. The run stops
    after the row of an event in ``stop_on`` or at ``duration``.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0 and math.isfinite(duration) and duration > 0):
        raise ConfigError(f"rate_hz={rate_hz!r} and duration={duration!r} must be finite numbers > 0")
    period = 1.0 / rate_hz
    n_steps = int(math.floor(duration * rate_hz + 1e-9))
    log = PlantLog()
    if controller is not None:
        controller.reset()
    t0 = plant.t
    cm = plant.case_model
    events: list[str] = []
    for k in range(n_steps + 1):
        t = t0 + k * period
        gt = plant.ground_truth(cm.case.name) if isinstance(plant, MujocoPlant) else plant.ground_truth()
        q, qd = gt["q"], gt["qd"]
        terms = cm.terms(q, qd)
        if controller is not None:
            step = controller.step(t - t0, q, qd, terms)
            torque, mode = step.torque, step.mode
        else:
            step, torque, mode = None, np.zeros(2), "passive"
        if isinstance(plant, MujocoPlant):  # the contact forces at this state under the torque now applied
            plant.hold(np.asarray(torque, dtype=float))
            reaction, pivot_force = plant.reaction(cm.case.name), plant.pivot_force(cm.case.name)
        else:
            reaction, pivot_force = np.full(2, np.nan), (math.nan, math.nan)
        if isinstance(plant, MujocoPlant):
            kinetic, potential = plant.energy()
        else:
            kinetic = 0.5 * float(qd @ terms.M @ qd)
            potential = -cm.mass * float(cm.gravity_vector @ terms.com)
        event = _row_event(events)
        log.contact_events.extend((t - t0, e) for e in events)
        log.t.append(t - t0)
        log.mode.append(mode)
        log.q.append(np.asarray(q).copy())
        log.qd.append(np.asarray(qd).copy())
        log.phi_g.append(float(gt["phi_g"]))
        log.phi_g_dot.append(float(gt["phi_g_dot"]))
        log.tau_model.append(cm.torque_columns @ torque)
        log.torque.append(np.asarray(torque).copy())
        log.torque_commanded.append(step.torque_commanded.copy() if step else np.zeros(2))
        log.cond.append(step.cond if step else float("nan"))
        log.cond_g.append(step.cond_g if step else float("nan"))
        log.cond_s.append(step.cond_s if step else float("nan"))
        log.reaction.append(np.asarray(reaction, dtype=float))
        log.residual.append(float(gt["residual"]))
        log.energy.append(kinetic + potential)
        log.event.append(event)
        log.pivot_force.append(pivot_force)
        log.slip.append(float(gt.get("slip", float("nan"))))
        log.contacts.append(tuple(gt.get("contacts", ())))
        log.case.append(str(gt.get("case", cm.case.name)))
        if any(e in stop_on for e in events) or k == n_steps:
            break
        events = plant.step(np.asarray(torque, dtype=float), period)
    return log


def mujoco_plant_of(model: RobotModel, case: str, slope: float, q0: np.ndarray, qd0: np.ndarray, mu: float,
                    plant: PlantDescription | None = None) -> MujocoPlant:
    """The MuJoCo plant of a CLI run: ``plant``'s (its mu if it gives one, else ``mu``), or the
    controller's ``model`` with floor friction ``mu`` when ``plant`` is None."""
    params = MujocoParams(mu=float(mu))
    if plant is None:
        return MujocoPlant(model, case, slope, q0, qd0, params=params)
    return MujocoPlant.from_description(plant, case, slope, q0, qd0, params=params)


def run_mujoco_cli(args: Any, model: RobotModel, case_model: CaseModel, params: ControlParams,
                   q0: np.ndarray, qd0: np.ndarray, plant: PlantDescription | None = None) -> SimLog:
    """``fivebar-sim --plant mujoco``: the run of the CLI's flags on a :class:`MujocoPlant` (a
    :class:`PlantLog`, typed as the SimLog the CLI's other branch returns); the controller on
    ``case_model``, the plant ``plant``'s (default: ``model``'s).

    The floor's friction is ``--mu`` (or the plant's); ``--physics-dt`` is the Pinocchio integrator's
    and is not used (MuJoCo steps at :attr:`MujocoParams.timestep`). The run ends at landing or fall-back.
    """
    mp = mujoco_plant_of(model, case_model.case.name, case_model.slope, q0, qd0, float(args.mu), plant)
    return run_plant(mp, SwitchingController(case_model, params), float(args.rate), float(args.duration))


#: events that end a step of :func:`roll_mujoco`: its two outcomes and the contact failures
ROLL_STOP_ON = ("landed", "fell_back", "slip", "lift_off", "touch_down")


def roll_mujoco(plant: MujocoPlant, control_model: RobotModel, steps: int, rate_hz: float, duration: float,
                params_for_step: Callable[[int, str, np.ndarray, np.ndarray, bool], ControlParams]
                ) -> MultiStepResult:
    """Multi-step rolling on the MuJoCo plant: per step a fresh law on ``control_model`` (the
    controller's model) in the plant's current case, run by :func:`run_plant` until the step's first
    event of :data:`ROLL_STOP_ON`. A ``landed`` on the far end of link 2 (the plant relabels to
    ``case.next_case`` by its own contact, no impact map: MuJoCo's contact is the impact) starts the
    next step from the plant's state; any other end (another vertex, fell back, slip, lift-off, a
    bounce of the pivot, ``steps`` landings, ``duration`` s) ends the run.

    ``params_for_step(step, case, q, qd, resting)`` gives each step's law (see
    :data:`fivebar_ros.sim.multistep.StepLawFactory`). Returns a :class:`MultiStepResult` like
    :func:`fivebar_ros.sim.multistep.roll`'s (global times; ``impact`` None and ``distance`` from the
    pivot positions; torques the motors', times the plant's gains).
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ConfigError(f"steps={steps!r} must be an integer >= 1")
    robot = control_model.robot
    actuated_idx = [list(robot.encoder_joints).index(j) for j in robot.actuated_joints]
    result = MultiStepResult(mass=plant.robot_model.case_model(plant.case.name, plant.slope).mass,
                             gravity=plant.robot_model.robot.gravity)
    period, origin0 = 1.0 / rate_hz, float(plant.ground_truth()["pivot_position"][0])
    for k in range(1, steps + 1):
        remaining = duration - plant.t
        if remaining < period:
            result.end = END_DURATION
            break
        case, t0, landings = plant.case.name, plant.t, plant.landings
        gt = plant.ground_truth()
        origin = float(gt["pivot_position"][0])
        cm = control_model.case_model(case, plant.slope)
        # with the case it lands in, as the pinned runner's (the landing guard's next pivot)
        law = StepLaw(cm, params_for_step(k, case, gt["q"], gt["qd"], bool(gt["resting"])),
                      control_model.case_model(cm.case.next_case, plant.slope))
        log = run_plant(plant, law, rate_hz, remaining, stop_on=ROLL_STOP_ON)
        log.t[:] = [t + t0 for t in log.t]
        log.contact_events[:] = [(t + t0, e) for t, e in log.contact_events]
        end = next((e for _, e in log.contact_events if e in ROLL_STOP_ON), END_DURATION)
        if end == "landed" and plant.landings == landings:
            end = END_LANDED_OTHER
        elif end == "touch_down":
            end = "lift_off"  # the pivot left the floor and came back: a hop, not a roll
        report = step_report(k, case, plant.robot_model.case_model(case, plant.slope), log, end, plant.params.mu,
                             actuated_idx, None, (float(plant.torque_gain[0]), float(plant.torque_gain[1])))
        if end == "landed":
            report = replace(report, distance=abs(float(plant.ground_truth()["pivot_position"][0]) - origin))
            report = replace(report, cost_of_transport=report.energy / (result.mass * result.gravity * report.distance)
                             if report.distance > 0 else math.nan)
        result.steps.append(report)
        result.segments.append(Segment(k, case, plant.robot_model.case_model(case, plant.slope), log,
                                       origin - origin0))
        result.end = END_STEPS if end == "landed" else end
        if end != "landed":
            break
    return result
