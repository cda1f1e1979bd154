"""Offline design of the feedback along the plans (:mod:`fivebar_ros.control.tracking`).

For each planned step: the reference is the step as the multi-step runner rolls it on the nominal
model (:func:`fivebar_ros.sim.multistep.roll`); the loop is linearised along it in the minimal
coordinates ``x = (theta_a, theta_b, phi, rates)`` by central finite differences of **the
simulator's own control period** (its RK4 substeps and projections, or the rest phase's step while
the robot lies on its floor link) under the held torque; a backward Riccati recursion gives the
discrete-time LQR gains. The linearisation is cross-checked by a second method,
:func:`continuous_linearisation` (finite differences of the law's own constrained forward dynamics,
Eq. 14 with the torque known, discretised exactly by the matrix exponential), in test/test_tracking.py.

Between the steps the gains are coupled through the landing: a step's terminal cost is the next
step's initial cost-to-go carried back through the impact map's Jacobian (finite differences of
:func:`fivebar_ros.model.impact.impact_map` in the same coordinates), so a step steers toward a
landing from which the next step can be tracked, not only toward its own planned landing state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import yaml

from fivebar_ros.control.law import SHAPE_JOINTS, ControlParams, ModeMatrices, solve
from fivebar_ros.control.plans import Limits, StepPlan, default_plans_path, load_document, read_sequences
from fivebar_ros.control.tracking import NU, NX, Tracking, minimal_state
from fivebar_ros.errors import ConfigError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.model.impact import impact_map
from fivebar_ros.sim.multistep import MultiStepResult, floor_reaction, rest_step, roll
from fivebar_ros.sim.simulator import RollingSimulator, SimConfig

#: finite-difference steps of the linearisation (rad, rad/s; N m): central differences, so the
#: truncation error is O(eps^2) ~ 1e-12 relative, well above round-off (1e-16 / eps ~ 1e-10)
FD_EPS_X = 1e-6
FD_EPS_U = 1e-4
#: the deviations the LQR weights are scaled by (Bryson's rule: the cost of a deviation of this size
#: is 1): shape angles and phi (rad), their rates (rad/s), the actuator torques (N m)
DEV_ANGLE = 0.03
DEV_RATE = 0.3
DEV_TORQUE = 1.0
#: the floor reaction's deviations weighed like the state's (N): the feedback's torques change the
#: contact force at once, and the plans run close to the friction cone (up to 0.59 of mu 0.6), so a
#: correction that ignored it would slip the pivot where the open-loop plan does not
DEV_TANGENTIAL = 1.0
DEV_NORMAL = 2.0
#: the phase rate's deviation (phi_G_dot, rad/s) weighed on its own (inf: not weighed, the default). The
#: phase schedules the feedback, so a robot slower along the plan shows no angle error at its phase,
#: only this rate's. Weighed in every step of the full turn (0.05 rad/s) it slips steps 1 and 5 on most
#: sampled plants; weighed only where a plan coasts over its crest with little rate to spare (the
#: sequence's step 4, a step entry's ``tracking_weights``) it carries the slower robots over
#: (docs/planner.md, "Feedback along the plans")
DEV_PHASE_RATE = math.inf
#: terminal weight of the last step (no next step to carry the cost back from), times Q
TERMINAL_FACTOR = 10.0
#: knots stored per step: every STRIDE-th control tick (and always the last row)
STRIDE = 5


@dataclass(frozen=True)
class Weights:
    """LQR weights (Bryson's rule): the deviation sizes whose cost is 1 (rad, rad/s, N m)."""

    angle: float = DEV_ANGLE
    rate: float = DEV_RATE
    torque: float = DEV_TORQUE
    terminal: float = TERMINAL_FACTOR
    tangential: float = DEV_TANGENTIAL
    normal: float = DEV_NORMAL
    phase_rate: float = DEV_PHASE_RATE

    @classmethod
    def from_dict(cls, d: Any, where: str = "tracking_weights") -> Weights:
        """A stored ``tracking_weights`` mapping (deviation sizes, SI; keys as the fields, any left out
        at their defaults) -> :class:`Weights`; :class:`ConfigError` naming the bad value otherwise."""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}={d!r:.80} must be a mapping")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"{where}: unknown keys {unknown} (known: {sorted(names)})")
        for key, v in d.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0.0:
                raise ConfigError(f"{where}: {key}={v!r} must be a positive number (a deviation size; "
                                  ".inf leaves the term out)")
        return cls(**{k: float(v) for k, v in d.items()})

    def changed(self) -> dict[str, float]:
        """The fields that differ from the defaults (what a step entry stores)."""
        default = Weights()
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) != getattr(default, f.name)}

    def q(self) -> np.ndarray:
        """Q (6x6)."""
        return np.diag([self.angle ** -2] * 3 + [self.rate ** -2] * 3)

    def r(self) -> np.ndarray:
        """R (2x2)."""
        return np.eye(NU) * self.torque ** -2

    def w(self) -> np.ndarray:
        """The outputs' weight (3x3: the floor reaction's tangential and normal force, the phase rate;
        an inf size leaves one out)."""
        return np.diag([self.tangential ** -2, self.normal ** -2, self.phase_rate ** -2])


def shape_joints(model: CaseModel) -> tuple[int, int]:
    """The case's two shape joints, 0-based (the minimal coordinates' angles)."""
    a, b = SHAPE_JOINTS[model.case.arrangement]
    return a - 1, b - 1


def full_state(model: CaseModel, x: np.ndarray, joints: tuple[int, int], template: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """(q, qd) on the loop's manifold from minimal coordinates ``x`` (rad, rad/s), with the dependent
    joints in ``template``'s assembly mode and 2 pi branch."""
    lengths = model.lengths
    theta0 = np.asarray(template, dtype=float)[:4]
    mode = kin.assembly_mode(theta0, joints, lengths)
    theta = kin.solve_closure((float(x[0]), float(x[1])), joints, lengths, mode, template=theta0)
    theta = theta0 + np.array([math.remainder(float(v - w), 2.0 * math.pi) for v, w in zip(theta, theta0, strict=True)])
    theta[joints[0]], theta[joints[1]] = float(x[0]), float(x[1])
    q = np.array([*theta, float(x[2])])
    other = [i for i in range(4) if i not in joints]
    P = kin.psi(theta, lengths)
    qd = np.zeros(5)
    qd[joints[0]], qd[joints[1]], qd[4] = float(x[3]), float(x[4]), float(x[5])
    qd[other] = np.linalg.solve(P[:, other], -(P[:, list(joints)] @ qd[list(joints)]))
    return q, qd


def period_map(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, lying: bool,
               period: float) -> tuple[np.ndarray, np.ndarray]:
    """One control period of the simulator under the held actuator torques ``tau`` (N m): its
    physics substeps (RK4 and the loop's projection), or the rest phase's step while lying."""
    n_sub = max(1, int(math.ceil(period / sim.config.physics_dt - 1e-9)))
    dt = period / n_sub
    tau_model = sim.model.torque_columns @ np.asarray(tau, dtype=float)
    for _ in range(n_sub):
        q, qd = rest_step(sim, q, qd, tau_model, dt) if lying else sim.advance(q, qd, tau_model, dt)
    return q, qd


def discrete_linearisation(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, lying: bool,
                           period: float, joints: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(A 6x6, B 6x2) of one control period about (q, qd, tau): central differences of
    :func:`period_map` in the minimal coordinates. Lying, phi and its rate are held at 0 by the floor
    (their rows and columns are 0)."""
    model = sim.model
    x0 = np.array(minimal_state(q, qd, joints))

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        qa, qda = full_state(model, x, joints, q)
        qn, qdn = period_map(sim, qa, qda, u, lying, period)
        return np.array(minimal_state(qn, qdn, joints))

    A, B = central_jacobians(f, x0, np.asarray(tau, dtype=float), [0, 1, 3, 4] if lying else range(NX))
    if lying:
        A[[2, 5], :] = 0.0
        B[[2, 5], :] = 0.0
    return A, B


def central_jacobians(f: Callable[[np.ndarray, np.ndarray], np.ndarray], x0: np.ndarray, u0: np.ndarray,
                      cols: Iterable[int]) -> tuple[np.ndarray, np.ndarray]:
    """(df/dx NXxNX, df/du NXxNU) of ``f(x, u)`` at (x0, u0) by central differences (steps
    FD_EPS_X, FD_EPS_U); only the state columns ``cols`` are computed, the others stay 0."""
    A = np.zeros((NX, NX))
    B = np.zeros((NX, NU))
    for i in cols:
        e = np.zeros(NX)
        e[i] = FD_EPS_X
        A[:, i] = (f(x0 + e, u0) - f(x0 - e, u0)) / (2 * FD_EPS_X)
    for j in range(NU):
        e = np.zeros(NU)
        e[j] = FD_EPS_U
        B[:, j] = (f(x0, u0 + e) - f(x0, u0 - e)) / (2 * FD_EPS_U)
    return A, B


def law_accelerations(model: CaseModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """q_ddot (rad/s^2) rolling about the pivot under actuator torques ``tau`` (N m): Eq. (14) with the
    torque known, from the law's own matrices (:class:`~fivebar_ros.control.law.ModeMatrices`: the
    Pinocchio terms and the loop's acceleration constraint), not the simulator's integrator."""
    mats = ModeMatrices(model.terms(q, qd), model.torque_columns)
    sol = solve(mats.W[:, :8], mats.h0 - mats.W[:, 8:10] @ np.asarray(tau, dtype=float))
    return sol[:5]


def continuous_linearisation(model: CaseModel, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, period: float,
                             joints: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(A 6x6, B 6x2) of one control period rolling, by a second method: central differences of the
    law's forward dynamics (:func:`law_accelerations`) give the continuous-time Jacobians, and the
    zero-order hold is exact through the matrix exponential of ``[[Ac, Bc], [0, 0]] period``."""
    x0 = np.array(minimal_state(q, qd, joints))
    a, b = joints

    def xdot(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        qa, qda = full_state(model, x, joints, q)
        acc = law_accelerations(model, qa, qda, u)
        return np.array([x[3], x[4], x[5], acc[a], acc[b], acc[4]])

    Ac, Bc = central_jacobians(xdot, x0, np.asarray(tau, dtype=float), range(NX))
    big = np.zeros((NX + NU, NX + NU))
    big[:NX, :NX], big[:NX, NX:] = Ac, Bc
    E = scipy.linalg.expm(big * period)
    return E[:NX, :NX], E[:NX, NX:]


def reaction_linearisation(sim: RollingSimulator, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, lying: bool,
                           joints: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(C 3x6, D 3x2): the floor's total reaction (N, floor frame: tangential, normal; central
    differences of :func:`fivebar_ros.sim.multistep.floor_reaction`, rolling or lying on the floor
    link) and the phase rate phi_G_dot (rad/s) against the minimal coordinates and the torques."""
    model = sim.model
    x0 = np.array(minimal_state(q, qd, joints))
    tau = np.asarray(tau, dtype=float)

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        qa, qda = full_state(model, x, joints, q)
        if lying:
            qa[4], qda[4] = 0.0, 0.0
        reaction = floor_reaction(sim, qa, qda, model.torque_columns @ u, lying)
        return np.array([reaction[0], reaction[1], model.terms(qa, qda).phi_g_dot])

    C = np.zeros((3, NX))
    D = np.zeros((3, NU))
    for i in ([0, 1, 3, 4] if lying else range(NX)):
        e = np.zeros(NX)
        e[i] = FD_EPS_X
        C[:, i] = (f(x0 + e, tau) - f(x0 - e, tau)) / (2 * FD_EPS_X)
    for j in range(NU):
        e = np.zeros(NU)
        e[j] = FD_EPS_U
        D[:, j] = (f(x0, tau + e) - f(x0, tau - e)) / (2 * FD_EPS_U)
    return C, D


def riccati(As: list[np.ndarray], Bs: list[np.ndarray], Q: np.ndarray, R: np.ndarray, P_end: np.ndarray,
            Ns: list[np.ndarray] | None = None, Qs: list[np.ndarray] | None = None,
            Rs: list[np.ndarray] | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Finite-horizon discrete LQR, backward: gains K_k (u_k = -K_k x_k) and the cost-to-go at k = 0.

    Stage cost ``x'Q_k x + u'R_k u + 2 x'N_k u`` (``Qs``, ``Rs``, ``Ns`` per step; default Q, R, 0)."""
    P = P_end
    gains: list[np.ndarray] = [np.zeros((NU, NX))] * len(As)
    for k in range(len(As) - 1, -1, -1):
        A, B = As[k], Bs[k]
        Qk = Q if Qs is None else Qs[k]
        Rk = R if Rs is None else Rs[k]
        BtP = B.T @ P
        G = BtP @ A if Ns is None else BtP @ A + Ns[k].T
        K = np.linalg.solve(Rk + BtP @ B, G)
        P = Qk + A.T @ P @ A - G.T @ K
        P = 0.5 * (P + P.T)
        gains[k] = K
    return gains, P


def impact_jacobian(robot_model: RobotModel, case: str, q: np.ndarray, qd: np.ndarray, slope: float = 0.0
                    ) -> np.ndarray:
    """d x+ / d x- (6x6) of the landing impact map in minimal coordinates (pre-impact in ``case``,
    post-impact in its next case), by central differences on the pre-impact state."""
    model = robot_model.case_model(case, slope)
    joints = shape_joints(model)
    nxt = model.case.next_case
    joints_n = shape_joints(robot_model.case_model(nxt, slope))
    x0 = np.array(minimal_state(q, qd, joints))
    J = np.zeros((NX, NX))
    for i in range(NX):
        e = np.zeros(NX)
        e[i] = FD_EPS_X
        out = []
        for x in (x0 + e, x0 - e):
            qa, qda = full_state(model, x, joints, q)
            imp = impact_map(robot_model, case, qa, qda, slope)
            out.append(np.array(minimal_state(imp.q, imp.qd, joints_n)))
        J[:, i] = (out[0] - out[1]) / (2 * FD_EPS_X)
    return J


@dataclass
class StepReference:
    """One step's reference: per control tick the model state, the torque sent, lying or rolling."""

    case: str
    model: CaseModel
    joints: tuple[int, int]
    q: list[np.ndarray]
    qd: list[np.ndarray]
    torque: list[np.ndarray]
    phase: list[float]
    lying: list[bool]


def references(result: MultiStepResult) -> list[StepReference]:
    """Per step of a nominal run, its reference (the contact row is its last knot)."""
    out = []
    for seg in result.segments:
        log = seg.log
        lying = [bool(q[4] == 0.0 and qd[4] == 0.0) for q, qd in zip(log.q, log.qd, strict=True)]
        out.append(StepReference(case=seg.case, model=seg.model, joints=shape_joints(seg.model),
                                 q=[np.array(v) for v in log.q], qd=[np.array(v) for v in log.qd],
                                 torque=[np.array(v) for v in log.torque],
                                 phase=[float(p) - seg.model.slope for p in log.phi_g], lying=lying))
    return out


def step_weights(weights: Weights | Sequence[Weights] | None, n: int) -> list[Weights]:
    """One :class:`Weights` per step: the same for all (``None``: the defaults), or one each."""
    if weights is None or isinstance(weights, Weights):
        return [weights or Weights()] * n
    out = list(weights)
    if len(out) != n:
        raise ConfigError(f"{len(out)} step weights for a run of {n} steps")
    return out


def design(robot_model: RobotModel, result: MultiStepResult, config: SimConfig,
           weights: Weights | Sequence[Weights] | None = None, stride: int = STRIDE, couple: bool = True
           ) -> list[Tracking]:
    """The gains of every step of a nominal run (``result`` of :func:`nominal_run`), backward from the
    last step; ``weights``: one for every step or one per step; ``couple``: each step's terminal cost
    is the next step's cost-to-go through the impact map (else that step's ``terminal`` Q)."""
    period = 1.0 / config.rate_hz
    refs = references(result)
    per_step = step_weights(weights, len(refs))
    out: list[Tracking] = []
    P_next: np.ndarray | None = None
    for i in range(len(refs) - 1, -1, -1):
        ref, rep = refs[i], result.steps[i]
        w = per_step[i]
        Q, R = w.q(), w.r()
        sim = RollingSimulator(ref.model, None, config)
        As, Bs, Qs, Rs, Ns = [], [], [], [], []
        W = w.w()
        for k in range(len(ref.q) - 1):
            args = (sim, ref.q[k], ref.qd[k], ref.torque[k], ref.lying[k])
            A, B = discrete_linearisation(*args, period, ref.joints)
            C, D = reaction_linearisation(*args, ref.joints)
            As.append(A)
            Bs.append(B)
            # the reaction's deviation C dx + D du weighed into the stage cost
            Qs.append(Q + C.T @ W @ C)
            Rs.append(R + D.T @ W @ D)
            Ns.append(C.T @ W @ D)
        if couple and P_next is not None and rep.impact is not None:
            J = impact_jacobian(robot_model, ref.case, ref.q[-1], ref.qd[-1], ref.model.slope)
            P_end = J.T @ P_next @ J + Q
        else:
            P_end = w.terminal * Q
        gains, P_next = riccati(As, Bs, Q, R, P_end, Ns, Qs, Rs)
        gains.append(gains[-1])
        out.append(_tracking(ref, gains, stride, config.rate_hz))
    return out[::-1]


def _tracking(ref: StepReference, gains: list[np.ndarray], stride: int, rate_hz: float) -> Tracking:
    n = len(ref.q)
    idx = list(range(0, n - 1, stride)) + [n - 1]
    # knots strictly increasing in phase (every stored step's phi_G is; a flat tick is dropped)
    keep: list[int] = []
    for k in idx:
        if not keep or ref.phase[k] > ref.phase[keep[-1]]:
            keep.append(k)
    # stored rounded (the file's size; the rounding is far below what the feedback resolves: 1e-9 rad
    # of phase and state, 1e-6 relative of torque and gain); what is stored reloads bit for bit
    return Tracking(joints=ref.joints, phase=tuple(_round(ref.phase[k], 10) for k in keep),
                    x_ref=tuple(tuple(_round(v, 10) for v in minimal_state(ref.q[k], ref.qd[k], ref.joints))
                                for k in keep),
                    u_ref=tuple(tuple(_round(v, 7) for v in ref.torque[k]) for k in keep),
                    gain=tuple(tuple(_round(v, 7) for v in gains[k].ravel()) for k in keep),
                    rate_hz=float(rate_hz)).validate()


def _round(v: float, digits: int) -> float:
    """``v`` to ``digits`` significant digits."""
    return float(f"{float(v):.{digits}g}")


def sequence_config(limits: Limits, duration: float = 10.0) -> SimConfig:
    """The simulation a stored sequence is rolled with (its limits' floor friction, rate and actuation,
    1 ms physics)."""
    return SimConfig(rate_hz=limits.rate_hz, physics_dt=min(1e-3, 1.0 / limits.rate_hz), duration=duration,
                     mu=limits.mu, torque_gain=limits.torque_gain, joint_friction=limits.joint_friction)


#: m: a stored start whose shape closes the model's loop within this is used as stored (bit for bit);
#: beyond it (a start stored for another robot's lengths) it is moved onto the loop
START_CLOSURE_TOL = 1e-9


def on_loop(model: CaseModel, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A stored start (q rad, qd rad/s) on ``model``'s closed loop: as it is when it closes it, else the
    nearest closed shape (least squares in the joint angles) with the rates projected onto its tangent."""
    if float(np.hypot(*kin.closure_residual(q[:4], model.lengths))) <= START_CLOSURE_TOL:
        return q, qd
    return project_start(model, q, qd)


def project_start(model: CaseModel, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The nearest shape closing ``model``'s loop (least squares in the joint angles) and the rates
    projected onto its tangent space; phi and its rate as given (new arrays)."""
    q, qd = np.array(q, dtype=float), np.array(qd, dtype=float)
    q[:4] = kin.project_to_closure(q[:4], model.lengths, tol=1e-11)
    qd[:4] = kin.project_velocity(q[:4], qd[:4], model.lengths)
    return q, qd


def nominal_run(robot_model: RobotModel, sequence: list[StepPlan], config: SimConfig,
                params_for_step: Callable[..., ControlParams] | None = None) -> MultiStepResult:
    """The stored sequence rolled on the nominal model from its first step's stored start (the
    reference of every step's feedback)."""
    start = sequence[0].start
    q, qd = on_loop(robot_model.case_model(start.case), np.array(start.q), np.array(start.qd))

    def law(k: int, case: str, *_a: Any) -> ControlParams:
        return sequence[k - 1].params if k <= len(sequence) and sequence[k - 1].case == case else ControlParams()

    return roll(robot_model, start.case, q, qd, len(sequence), config,
                params_for_step=params_for_step or law, start_resting=start.resting,
                start_released=start.released)


def with_tracking(sequence: list[StepPlan], trackings: list[Tracking]) -> list[StepPlan]:
    """The sequence with each step's feedback in its params (``ControlParams.tracking_gains``)."""
    return [replace(sp, params=sp.params.with_(tracking_gains=tr)) for sp, tr in zip(sequence, trackings, strict=True)]


class _Flow(list):  # type: ignore[type-arg]
    """A list written in YAML's flow style (one knot's row on one line)."""


class _Dumper(yaml.SafeDumper):
    """The plans file's dumper: block style as the planner writes it, a tracking's rows in flow style."""


_Dumper.add_representer(_Flow, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def _compact(tr: Tracking) -> dict[str, Any]:
    d = tr.as_dict()
    for key in ("x_ref", "u_ref", "gain"):
        d[key] = [_Flow(row) for row in d[key]]
    d["phase"] = _Flow(d["phase"])
    return d


def _write(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(yaml.dump(doc, Dumper=_Dumper, sort_keys=False, width=110), encoding="utf-8")



def write_sequences(path: str | Path, sequences: dict[str, Any]) -> None:
    """Replace the ``sequences`` block of the plans file ``path`` by ``sequences``, leaving the text
    before it (version, about, the per-case plans) byte for byte as it is, so that a change to the
    sequences is a change to them only. The block is written as this module writes the file (a stored
    block reads back and writes out unchanged); a file whose ``sequences`` is not its last top-level
    key is rewritten whole."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    block = yaml.dump({"sequences": sequences}, Dumper=_Dumper, sort_keys=False, width=110)
    head, sep, tail = text.partition("\nsequences:\n")
    if sep and not any(line[:1].isalpha() for line in tail.splitlines()):
        path.write_text(head + "\n" + block, encoding="utf-8")
        return
    doc = load_document(path)
    doc["sequences"] = sequences
    _write(path, doc)


def stored_weights(path: str | Path | None, first_case: str) -> list[Weights]:
    """The weights each step of ``sequences.<first_case>`` was designed with (its entry's
    ``tracking_weights``; the defaults where it has none)."""
    path = Path(path) if path is not None else default_plans_path()
    steps = read_sequences(path).get(first_case, {}).get("steps") or []
    return [Weights.from_dict(e.get("tracking_weights") or {}, f"{path}: sequence {first_case} step {i} tracking_weights")
            for i, e in enumerate(steps, start=1)]


def store(path: str | Path | None, first_case: str, trackings: list[Tracking],
          weights: Sequence[Weights] | None = None) -> Path:
    """Write each step's gains into its stored entry of ``sequences.<first_case>.steps`` (key
    ``tracking``), and with ``weights`` the weights they were made with where they differ from the
    defaults (key ``tracking_weights``, so that a redesign reproduces them); the rest of the file is
    rewritten as loaded (the planner's layout)."""
    path = Path(path) if path is not None else default_plans_path()
    read_sequences(path)  # the file's version and structure are checked first
    doc = load_document(path)
    steps = doc["sequences"][first_case]["steps"]
    if len(trackings) > len(steps):
        raise ConfigError(f"{path}: {len(trackings)} trackings for a sequence of {len(steps)} steps")
    for i, (entry, tr) in enumerate(zip(steps, trackings, strict=False)):
        entry["tracking"] = _compact(tr)
        if weights is not None:
            changed = weights[i].changed()
            if changed:
                entry["tracking_weights"] = changed
            else:
                entry.pop("tracking_weights", None)
    _write(path, doc)
    return path


def store_case_plans(path: str | Path | None, trackings: dict[str, Tracking]) -> Path:
    """Write each single-step plan's gains into ``plans.<case>.tracking`` (as :func:`store`)."""
    path = Path(path) if path is not None else default_plans_path()
    doc = load_document(path)
    for case, tr in trackings.items():
        if case not in doc.get("plans", {}):
            raise ConfigError(f"{path}: no plan for case {case!r} to store its tracking with")
        doc["plans"][case]["tracking"] = _compact(tr)
    _write(path, doc)
    return path
