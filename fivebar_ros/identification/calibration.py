"""Sensor calibration from recordings: encoder zeros and directions, motor torque signs, the gyro.

- **Encoder zeros** from the loop closure: with the robot moved through many shapes the four encoders
  over-determine the 2-DOF loop, so the zero offsets follow by least squares on the closure residual
  (the relative angles only: any link may lie on the floor). A known pose (the pentagon on a jig)
  adds rows that fix what the closure leaves weak; the singular values of the closure Jacobian say
  which offset combinations the sweep alone determines. Each of the 16 direction combinations is
  tried; the one that closes the loop wins (a wrong direction leaves a residual of centimetres).
- **Torque signs** from a small-torque jog: the torques the motion needed (the model, from the
  measured motion) regressed on the reported efforts; the slope's sign is the torque sign.
- **Gyro bias** from the longest rest; **scale** from the rotation of base_link between the rests
  before and after a roll (the rotation known from the encoders at the two rests and their floor links).

Angles in rad, rates in rad/s; encoder order ``RobotParams.encoder_joints``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from fivebar_ros.errors import ClosureError, InputError
from fivebar_ros.identification.loop import FixedLoop, inertial_vector
from fivebar_ros.identification.recording import Recording
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import RobotModel

#: rad: the motor angles must sweep at least this much for a sweep to over-determine the offsets
MIN_SWEEP = 0.3
#: m: RMS closure residual above which the fitted table does not close the loop
MAX_CLOSURE_RMS = 1e-3
#: m: a closure residual's typical noise (12-bit encoders on 0.25 m links), the jig's first weighting
TYPICAL_CLOSURE_NOISE = 2.5e-4


@dataclass
class OffsetResult:
    """Encoder calibration: absolute offsets and direction signs to apply to the device terms
    ``direction * device / gear`` (encoder order), with standard errors and the observability."""

    joints: tuple[str, ...]
    offsets: np.ndarray
    directions: np.ndarray
    std: np.ndarray
    closure_rms: float
    singular_values: np.ndarray
    weak: list[str] = field(default_factory=list)
    samples: int = 0
    lengths: dict[str, float] = field(default_factory=dict)  # m, fitted (the floor link's held at Table 1)


def _closure_rows(loop: FixedLoop, x: np.ndarray, lengths: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Closure residuals (2N,) and their Jacobian (2N x 8) w.r.t. the encoder angles (4) and the model
    lengths l1, l2, l4, l5 (l3 fixes the scale: the closure does not change when all lengths do)."""
    lengths = loop.lengths if lengths is None else lengths
    th = loop.model_angles(x)
    res = np.zeros((len(x), 2))
    jac = np.zeros((len(x), 2, 8))
    A4 = loop._A4
    for i, t in enumerate(th):
        res[i] = kin.closure_residual(t, lengths)
        jac[i, :, :4] = kin.psi(t, lengths)[:, :4] @ A4
        t1, t2, t3, t4 = t
        jac[i, :, 4] = math.cos(t1 + t2), math.sin(t1 + t2)
        jac[i, :, 5] = math.cos(t2), math.sin(t2)
        jac[i, :, 6] = -math.cos(t3), -math.sin(t3)
        jac[i, :, 7] = -math.cos(t3 + t4), -math.sin(t3 + t4)
    return res.ravel(), jac.reshape(-1, 8)


def _fit_offsets(loop: FixedLoop, d: np.ndarray, jig: tuple[np.ndarray, np.ndarray, float] | None,
                 starts: list[np.ndarray], iterations: int = 30, fit_lengths: bool = False
                 ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton for the offsets o with x = d + o closing the loop (and matching the jig), and with
    ``fit_lengths`` the link lengths l1, l2, l4, l5 (l3 held). Returns (o, RMS residual m, Jacobian,
    residuals, lengths)."""
    best = None
    cols = slice(0, 8) if fit_lengths else slice(0, 4)
    for o in starts:
        o = np.array(o, dtype=float)
        lengths = np.array(loop.lengths, dtype=float)
        for _ in range(iterations):
            r, J = _closure_rows(loop, d + o, lengths)
            J = J[:, cols]
            if jig is not None:
                x_read, x_jig, weight = jig  # weight: m of closure residual per rad of jig error
                r = np.concatenate([r, (x_read + o - x_jig) * weight])
                J = np.vstack([J, np.hstack([np.eye(4), np.zeros((4, J.shape[1] - 4))]) * weight])
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            o = o + step[:4]
            if fit_lengths:
                lengths[[0, 1, 3, 4]] += step[4:]
            if np.max(np.abs(step)) < 1e-12:
                break
        r, J = _closure_rows(loop, d + o, lengths)
        rms = float(np.sqrt(np.mean(r ** 2)))
        if best is None or rms < best[1]:
            best = (np.asarray(kin.wrap_angle(o)), rms, J[:, cols], r, lengths)
    assert best is not None
    return best


def encoder_offsets(robot_model: RobotModel, device_terms: np.ndarray, jig_pose: np.ndarray | None = None,
                    jig_reading: np.ndarray | None = None, jig_sigma: float = 1e-3, try_directions: bool = True,
                    fit_lengths: bool = True) -> OffsetResult:
    """Offsets (and directions) of the four encoders from a sweep of shapes.

    ``device_terms`` (N x 4): each encoder's ``direction * device / gear`` as the current table reads
    it, i.e. the recorded joint position minus the table's offset. ``jig_pose`` (4,) the true encoder
    angles of a known pose and ``jig_reading`` (4,) the device terms read there, within ``jig_sigma`` rad.
    ``fit_lengths``: also fit the link lengths (relative to the floor link's, which fixes the scale):
    a 0.5 mm error in a 0.25 m link would otherwise move the offsets by milliradians.
    """
    d = np.unwrap(np.asarray(device_terms, dtype=float), axis=0)
    if d.ndim != 2 or d.shape[1] != 4 or len(d) < 20 or not np.all(np.isfinite(d)):
        raise InputError(f"encoder sweep: need N >= 20 finite samples of 4 encoders, got shape {d.shape}")
    loop = FixedLoop(robot_model, "A")
    sweep = np.ptp(d, axis=0)
    if np.sort(sweep)[-2] < MIN_SWEEP:
        raise InputError(f"encoder sweep without motion: the encoders moved over {np.round(sweep, 4).tolist()} rad "
                         f"(need two of them >= {MIN_SWEEP} rad: move the loop through many shapes)")
    # subsample: the closure's information is in distinct shapes, not in repeated samples
    keep = _distinct(d, 0.005)
    d = d[keep]
    jig = None
    if jig_pose is not None:
        if jig_reading is None:
            raise InputError("a jig pose needs the encoders' reading on the jig (jig_reading)")
        # the jig's rows weighted as closure residuals: noise / jig_sigma (the noise guessed first,
        # then the fit's own closure RMS)
        jig = (np.asarray(jig_reading, dtype=float), np.asarray(jig_pose, dtype=float), TYPICAL_CLOSURE_NOISE / float(jig_sigma))
    # screen every direction combination (and zero guesses a half turn apart) on a few shapes, then
    # refine the best on all of them
    signs_list = list(itertools.product((1.0, -1.0), repeat=4)) if try_directions else [(1.0,) * 4]
    grid = [np.array(g) for g in itertools.product((0.0, math.pi), repeat=4)]
    few = d[np.linspace(0, len(d) - 1, min(len(d), 40)).astype(int)]
    screened = []
    for signs in signs_list:
        sg = np.array(signs)
        j = None if jig is None else (sg * jig[0], jig[1], jig[2])
        starts = [jig[1] - sg * jig[0]] if jig is not None else grid
        o, rms, _, _, _ = _fit_offsets(loop, few * sg, j, starts, iterations=8)
        screened.append((rms, sg, o))
    screened.sort(key=lambda item: item[0])
    best = None
    for _rms, sg, o_start in screened[:2]:
        j = None if jig is None else (sg * jig[0], jig[1], jig[2])
        o, rms, J, r, lengths = _fit_offsets(loop, d * sg, j, [o_start], fit_lengths=fit_lengths)
        if best is None or rms < best[1] - 1e-12:
            best = (o, rms, J, r, sg, lengths)
    assert best is not None
    o, rms, J, r, sg, lengths = best
    if jig is not None:  # again with the jig weighted by this sweep's own closure noise
        jig = (jig[0], jig[1], max(rms, 1e-7) / float(jig_sigma))
        o, rms, J, r, lengths = _fit_offsets(loop, d * sg, (sg * jig[0], jig[1], jig[2]), [o], fit_lengths=fit_lengths)
    if rms > MAX_CLOSURE_RMS:
        raise ClosureError(f"encoder sweep: no offsets and directions close the loop (best RMS closure residual "
                           f"{rms * 1000:.2f} mm > {MAX_CLOSURE_RMS * 1000:.1f} mm): a wrong link length, or a log "
                           "of another device table")
    s = np.linalg.svd(J, compute_uv=False)
    noise = max(rms, 1e-7)
    Jfull = J if jig is None else np.vstack([J, np.hstack([np.eye(4), np.zeros((4, J.shape[1] - 4))]) * jig[2]])
    cov = np.linalg.pinv(Jfull.T @ Jfull) * noise ** 2
    # the offset combinations the data leave uncertain (the lengths' uncertainty included): the
    # principal axes of the offsets' covariance
    eig, vec = np.linalg.eigh(cov[:4, :4])
    weak = []
    for ev, v in zip(eig[::-1], vec.T[::-1], strict=True):
        sigma = math.sqrt(max(ev, 0.0))
        if sigma > 2e-4:  # beyond 0.2 mrad: not enough for zeros within 0.5 mrad
            combo = " ".join(f"{c:+.2f} {n}" for c, n in zip(v, robot_model.robot.encoder_joints, strict=True)
                             if abs(c) > 0.05)
            weak.append(f"{combo} (+- {sigma:.2g} rad)")
    lengths_out = {loop.case.links[i].name: float(lengths[i]) for i in range(5)}
    return OffsetResult(tuple(robot_model.robot.encoder_joints), o, sg, np.sqrt(np.diag(cov))[:4], rms, s, weak,
                        len(d), lengths_out)


def _distinct(d: np.ndarray, step: float) -> np.ndarray:
    """Indices of samples at least ``step`` rad (max norm) from the previously kept one."""
    keep = [0]
    last = d[0]
    for i in range(1, len(d)):
        if np.max(np.abs(d[i] - last)) >= step:
            keep.append(i)
            last = d[i]
    return np.array(keep)


# -- the gyro --------------------------------------------------------------------------------
@dataclass
class GyroResult:
    """Gyro bias (rad/s, as read through the current table: to be added to its ``bias``), its
    standard error, and the scale (None without a roll) with the rotation it was measured over."""

    bias: float
    bias_std: float
    rest_samples: int
    scale: float | None = None
    rotation: float | None = None


def rest_segments(t: np.ndarray, moving: np.ndarray, min_duration: float) -> list[tuple[int, int]]:
    """(start, stop) index ranges where ``moving`` is false for at least ``min_duration`` s."""
    out, start = [], None
    for i, m in enumerate(np.append(moving, True)):
        if not m and start is None:
            start = i
        elif m and start is not None:
            if t[i - 1] - t[start] >= min_duration:
                out.append((start, i))
            start = None
    return out


def _joint_rest(rec: Recording, threshold: float) -> np.ndarray:
    """Per gyro sample: True while the encoders move (their smoothed rate above ``threshold`` rad/s)."""
    pos = np.unwrap(rec.position, axis=0)
    if len(rec.joint_t) < 20:
        raise InputError(f"{rec.source}: {len(rec.joint_t)} joint samples (need >= 20)")
    dt = float(np.median(np.diff(rec.joint_t)))
    b, a = signal.butter(2, min(0.9, 5.0 * 2 * dt))
    rate = np.gradient(signal.filtfilt(b, a, pos, axis=0), dt, axis=0)
    moving_j = np.max(np.abs(rate), axis=1) > threshold
    return np.interp(rec.gyro_t, rec.joint_t, moving_j.astype(float)) > 0.0


def gyro_calibration(robot_model: RobotModel, rec: Recording, cases: tuple[str, str] | None = None,
                     min_rest: float = 2.0, threshold: float = 0.01) -> GyroResult:
    """Bias from the rests of ``rec`` (all of it when ``rec.case`` lies on the gyro's link); with ``cases`` (the floor links' cases at the first and the last
    rest) the scale from the base_link rotation between them (the first and last rests of at least
    ``min_rest`` s; the rest windows also need a still gyro: |rate - bias| < 20 sigma)."""
    if len(rec.gyro) < 20:
        raise InputError(f"{rec.source}: {len(rec.gyro)} gyro samples (need >= 20)")
    rec = rec.select(robot_model.robot.encoder_joints)
    moving = _joint_rest(rec, threshold)
    robot = robot_model.robot
    if cases is None and rec.case and rec.case in robot_model.cases \
            and robot_model.case(rec.case).floor_link == robot.gyro_link:
        # lying on the gyro's own link (an excitation on it): that link stays still while the others
        # move, so every sample is a rest of the gyro (a longer average than the still windows alone)
        moving = np.zeros(len(rec.gyro), dtype=bool)
    rests = rest_segments(rec.gyro_t, moving, min_rest)
    if not rests:
        raise InputError(f"{rec.source}: no rest of >= {min_rest} s (the encoders never stay still): "
                         "record the robot lying still before and after")
    pieces = [rec.gyro[a:b] for a, b in rests]
    allrest = np.concatenate(pieces)
    bias = float(np.mean(allrest))
    sigma = float(np.std(allrest))
    result = GyroResult(bias, sigma / math.sqrt(len(allrest)), len(allrest))
    if cases is None:
        return result
    if len(rests) < 2:
        raise InputError(f"{rec.source}: one rest only; the scale needs a rest before and after the roll")
    (a0, b0), (a1, b1) = rests[0], rests[-1]
    angles = []
    for (a, b), case in zip(((a0, b0), (a1, b1)), cases, strict=True):
        c = robot_model.case(case)
        x = np.mean(np.unwrap(rec.position, axis=0)[(rec.joint_t >= rec.gyro_t[a]) & (rec.joint_t <= rec.gyro_t[b - 1])],
                    axis=0)
        # lying on the case's floor link: phi = A[4] . (x, base angle) + b[4] = 0
        angles.append(-(float(c.A[4, :4] @ x) + float(c.b[4])) / float(c.A[4, 4]))
    i0, i1 = (a0 + b0) // 2, (a1 + b1) // 2
    integral = float(np.trapezoid(rec.gyro[i0:i1 + 1] - bias, rec.gyro_t[i0:i1 + 1]))
    rotation = angles[1] - angles[0]
    rotation += 2.0 * math.pi * round((integral - rotation) / (2.0 * math.pi))  # the turns the encoders cannot see
    if abs(rotation) < 0.2:
        raise InputError(f"{rec.source}: base_link turned {rotation:.3f} rad between the rests: too little for a scale")
    result.scale = integral / rotation
    result.rotation = rotation
    return result


# -- motor torque signs --------------------------------------------------------------------------
@dataclass
class SignResult:
    """Per motor: the slope of the model's needed torque on the reported effort (about +k when the
    sign is right, -k when reversed) and the correlation."""

    joints: tuple[str, ...]
    slope: np.ndarray
    correlation: np.ndarray

    @property
    def signs(self) -> np.ndarray:
        return np.sign(self.slope)


def torque_signs(robot_model: RobotModel, rec: Recording, min_correlation: float = 0.5,
                 cutoff: float = 5.0) -> SignResult:
    """Torque sign of each motor from a jog (small torques on the motors, the robot lying on the floor
    link of ``rec.case``, or flat on a table with a model of near-zero gravity): the torques the
    measured motion needs (Table 1, no friction) regressed on the reported efforts."""
    robot = robot_model.robot
    if not rec.case:
        raise InputError(f"{rec.source}: the jog does not say which link lay on the floor (case)")
    rec = rec.select(robot.encoder_joints)
    loop = FixedLoop(robot_model, rec.case)
    dt = float(np.median(np.diff(rec.joint_t)))
    b, a = signal.butter(4, cutoff * 2 * dt)
    pos = signal.filtfilt(b, a, np.unwrap(rec.position, axis=0), axis=0)
    eff = signal.filtfilt(b, a, rec.effort, axis=0)
    th = loop.model_angles(pos)
    thd = np.gradient(th, dt, axis=0)
    thdd = np.gradient(thd, dt, axis=0)
    act = [list(robot.encoder_joints).index(j) for j in robot.actuated_joints]
    params = np.concatenate([inertial_vector(robot), np.zeros(loop.n_params - loop.n_pi - 2), np.ones(2)])
    idx = np.arange(int(0.2 / dt), len(th) - int(0.2 / dt), max(1, int(0.01 / dt)))
    need = np.array([loop.motor_torques(params, th[i], thd[i], thdd[i]) for i in idx])
    u = eff[idx][:, act]
    slope, corr = np.zeros(2), np.zeros(2)
    for m in range(2):
        uc, nc = u[:, m] - u[:, m].mean(), need[:, m] - need[:, m].mean()
        if float(np.std(uc)) < 1e-6:
            raise InputError(f"{rec.source}: no jog on {robot.actuated_joints[m]} (its effort is constant)")
        slope[m] = float(nc @ uc / (uc @ uc))
        corr[m] = float(nc @ uc / math.sqrt((uc @ uc) * (nc @ nc) + 1e-30))
    weak = [robot.actuated_joints[m] for m in range(2) if abs(corr[m]) < min_correlation]
    if weak:
        raise InputError(f"{rec.source}: the jog does not show the torque sign of {weak} (correlation "
                         f"{np.round(corr, 3).tolist()}, need |r| >= {min_correlation}): a bigger jog, or the joint is blocked")
    return SignResult(tuple(robot.actuated_joints), slope, corr)
