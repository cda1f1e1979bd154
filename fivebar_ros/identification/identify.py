"""Identification of the loop's dynamics from excitation recordings (the robot lying on a floor link).

Per recording: the encoder angles become the case's model angles, positions and efforts pass the
same zero-phase low-pass filter (so that the torque and the motion it caused stay aligned), rates
and accelerations are central differences of the filtered angles; samples where a joint turns
slower than ``deadband`` (the Coulomb term's sign is uncertain there) are left out. Each sample
gives the two motor equations ``N' (Y pi + F f) - u k = 0`` (:meth:`FixedLoop.motor_rows`); a known
payload moves its own term to the right-hand side, which fixes the scale that torque data leave free
(the same motion with every mass, friction and gain doubled gives the same readings).

The estimate is a bounded least squares in the physical parameters (per link m > 0, COM, inertia
about the COM > 0; friction >= 0; gains > 0; Table 1 as a weak prior; the total mass as weighed),
so that it is physically consistent by construction; the base parameters (QR with column pivoting on
the stacked regressor) say which combinations the data determine. Standard errors are the square
roots of the posterior covariance's diagonal. A held-out tail of each recording checks the torque
prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import optimize, signal

from fivebar_ros.errors import InputError
from fivebar_ros.identification.excitation import base_columns, column_scale
from fivebar_ros.identification.loop import FixedLoop, inertial_vector
from fivebar_ros.identification.recording import Recording
from fivebar_ros.model.dynamics import RobotModel


@dataclass(frozen=True)
class Settings:
    """Processing settings: filter cutoff (Hz), decimation to (Hz), deadband (rad/s), held-out share,
    edges cut (s), minimum motor-angle range that counts as excitation (rad)."""

    cutoff: float = 6.0
    sample_rate: float = 100.0
    #: rad/s: the Coulomb regressor is the plants' smoothed sign (tanh over 0.05 rad/s), so samples
    #: near a reversal carry information; below 0.01 rad/s a joint's motion is within the encoders'
    #: resolution over the filter's window and its sign is not known (0.03 dropped so many slow
    #: samples of the mock's excitations that the loop's COM moved by 0.1 mm)
    deadband: float = 0.01
    holdout: float = 0.2
    edge: float = 0.5
    min_range: float = 0.1
    mass_sigma: float = 0.005
    #: where the rates and accelerations come from: ``velocity``, the recorded joint rates (filtered,
    #: their central difference for the accelerations), ``position``, central differences of the
    #: filtered angles alone, or ``auto``: whichever stream is the quieter in the filter's band
    #: (:func:`_quieter_rates`). A drive that measures rates finely beats 12-bit angles differenced;
    #: 14-bit angles beat rates with 0.01 rad/s of noise.
    rates: str = "auto"
    #: s: how much later than the motion it acts on a reported effort is stamped (a drive reports the
    #: current of the period before its sample, and a bus adds its own delay); the efforts are taken
    #: this much later before they are paired with the motion (:func:`identify_with_effort_delay`
    #: finds it from the data)
    effort_delay: float = 0.0


@dataclass
class Samples:
    """One recording's equations: rows (2K x n), right-hand side (2K,), efforts u (K x 2), the loop."""

    loop: FixedLoop
    W: np.ndarray
    y: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    source: str


def _filtered(rec: Recording, s: Settings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(rec.joint_t, dtype=float)
    if len(t) < 50 or not np.all(np.diff(t) > 0):
        raise InputError(f"{rec.source}: {len(t)} joint samples with stamps that must increase (need >= 50)")
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    if s.cutoff >= 0.45 * fs:
        raise InputError(f"{rec.source}: filter cutoff {s.cutoff} Hz too high for {fs:.1f} Hz samples")
    b, a = signal.butter(4, s.cutoff / (0.5 * fs))
    pos = np.unwrap(rec.position, axis=0)
    eff = signal.filtfilt(b, a, rec.effort, axis=0)
    if s.effort_delay != 0.0:
        # the effort that acted at t is the one reported at t + delay (held at the ends, which the
        # edges cut off)
        eff = np.column_stack([np.interp(t + s.effort_delay, t, eff[:, j]) for j in range(eff.shape[1])])
    return t, signal.filtfilt(b, a, pos, axis=0), eff


def _rates(loop: FixedLoop, rec: Recording, theta: np.ndarray, dt: float, s: Settings) -> tuple[np.ndarray, np.ndarray]:
    """Model rates and accelerations (N x 4) of ``rec``: see :attr:`Settings.rates`."""
    if s.rates not in ("velocity", "position", "auto"):
        raise InputError(f"rates={s.rates!r} must be 'velocity', 'position' or 'auto'")
    use_velocity = s.rates == "velocity" or (s.rates == "auto" and _quieter_rates(rec, dt, s.cutoff))
    if not use_velocity or not np.any(rec.velocity):
        thd = np.gradient(theta, dt, axis=0)
    else:
        b, a = signal.butter(4, s.cutoff * dt / 0.5)
        thd = loop.model_rates(signal.filtfilt(b, a, rec.velocity, axis=0))
    return thd, np.gradient(thd, dt, axis=0)


def _quieter_rates(rec: Recording, dt: float, cutoff: float) -> bool:
    """True when the recorded rates are quieter than the angles' differences in the band below
    ``cutoff`` Hz: each stream's white noise is its residual about a low-pass at four times the
    cutoff (the motion has no content there), and an angle noise sigma becomes a rate noise of
    ``2 pi cutoff sigma`` at the band's edge."""
    wn = min(0.9, 4.0 * cutoff * dt / 0.5)
    b, a = signal.butter(2, wn)
    pos = np.unwrap(rec.position, axis=0)
    noise_pos = np.std(pos - signal.filtfilt(b, a, pos, axis=0), axis=0)
    noise_vel = np.std(rec.velocity - signal.filtfilt(b, a, rec.velocity, axis=0), axis=0)
    return bool(np.max(noise_vel) < 2.0 * math.pi * cutoff * np.max(noise_pos))


def samples(robot_model: RobotModel, rec: Recording, s: Settings, part: str = "fit") -> Samples:
    """The motor equations of ``rec`` (``part``: 'fit', 'holdout' or 'all' of its time span)."""
    robot = robot_model.robot
    if not rec.case:
        raise InputError(f"{rec.source}: the recording does not say which link lay on the floor (case)")
    loop = FixedLoop(robot_model, rec.case)
    rec = rec.select(robot.encoder_joints)
    t, pos, eff = _filtered(rec, s)
    theta = loop.model_angles(pos)
    motors = theta @ loop._S.T
    span = np.ptp(motors, axis=0)
    if np.any(span < s.min_range):
        raise InputError(f"{rec.source}: no excitation: the motor angles move over {np.round(span, 4).tolist()} rad "
                         f"(need >= {s.min_range} rad each)")
    dt = float(np.median(np.diff(t)))
    thd, thdd = _rates(loop, rec, theta, dt, s)
    act = [list(robot.encoder_joints).index(j) for j in robot.actuated_joints]
    step = max(1, int(round(1.0 / (s.sample_rate * dt))))
    keep = np.arange(0, len(t), step)
    keep = keep[(t[keep] > t[0] + s.edge) & (t[keep] < t[-1] - s.edge)]
    split = t[0] + (1.0 - s.holdout) * (t[-1] - t[0])
    if part == "fit":
        keep = keep[t[keep] < split]
    elif part == "holdout":
        keep = keep[t[keep] >= split]
    rates = loop.joint_rates(thd[keep])
    keep = keep[np.all(np.abs(rates) > s.deadband, axis=1)]
    if len(keep) < 20:
        raise InputError(f"{rec.source}: only {len(keep)} usable samples in its {part} part (joints turning "
                         f"faster than {s.deadband} rad/s)")
    payload = np.zeros(loop.n_params)
    if rec.payload is not None:
        if rec.payload.link not in robot.loop_links:
            raise InputError(f"{rec.source}: payload link {rec.payload.link!r} is not one of {list(robot.loop_links)}")
        i = list(robot.loop_links).index(rec.payload.link)
        payload[4 * i:4 * i + 4] = rec.payload.inertial()
    rows, rhs = [], []
    for k in keep:
        r = loop.motor_rows(theta[k], thd[k], thdd[k], eff[k, act], s.deadband)
        rows.append(r)
        rhs.append(-(r @ payload))
    return Samples(loop, np.vstack(rows), np.concatenate(rhs), eff[keep][:, act], theta[keep], rec.source)


# -- the physical parametrisation ---------------------------------------------------------------
def to_linear(p: np.ndarray, n_links: int) -> np.ndarray:
    """Physical (m, c_x, c_y, I_c per link; friction; gains) -> the regressor's linear parameters."""
    out = p.copy()
    for i in range(n_links):
        m, cx, cy, ic = p[4 * i:4 * i + 4]
        out[4 * i:4 * i + 4] = m, m * cx, m * cy, ic + m * (cx * cx + cy * cy)
    return out


def to_physical(theta: np.ndarray, n_links: int) -> np.ndarray:
    """Inverse of :func:`to_linear`."""
    out = theta.copy()
    for i in range(n_links):
        m, mcx, mcy, izz = theta[4 * i:4 * i + 4]
        out[4 * i:4 * i + 4] = m, mcx / m, mcy / m, izz - (mcx * mcx + mcy * mcy) / m
    return out


def _linear_jacobian(p: np.ndarray, n_links: int) -> np.ndarray:
    J = np.eye(len(p))
    for i in range(n_links):
        m, cx, cy, _ic = p[4 * i:4 * i + 4]
        r = 4 * i
        J[r + 1, r], J[r + 1, r + 1] = cx, m
        J[r + 2, r], J[r + 2, r + 2] = cy, m
        J[r + 3, r], J[r + 3, r + 1], J[r + 3, r + 2] = cx * cx + cy * cy, 2 * m * cx, 2 * m * cy
    return J


@dataclass
class Result:
    """The identified robot: parameters (linear, :func:`param_names` order), their standard errors
    (physical parametrisation), the base parameters, fit and held-out figures."""

    names: tuple[str, ...]
    theta: np.ndarray
    physical: np.ndarray
    physical_std: np.ndarray
    total_mass: float
    total_mass_std: float
    base_names: list[str]
    base_values: np.ndarray
    base_std: np.ndarray
    rank: int
    fit_rms: np.ndarray
    fit_rel: float
    holdout_rms: np.ndarray
    holdout_rel: float
    samples: int
    notes: list[str] = field(default_factory=list)

    def report(self) -> str:
        """A plain-text report: every physical parameter with its standard error, the fit, the base set."""
        lines = [f"identified from {self.samples} samples; regressor rank {self.rank} of {len(self.names)} "
                 f"(base parameters below)",
                 f"total mass {self.total_mass:.4f} +- {self.total_mass_std:.4f} kg",
                 f"fit residual RMS {np.round(self.fit_rms, 4).tolist()} N m ({100 * self.fit_rel:.2f} % of the torque RMS)",
                 f"held-out torque RMS error {np.round(self.holdout_rms, 4).tolist()} N m "
                 f"({100 * self.holdout_rel:.2f} % of the held-out torque RMS)", "parameters (physical):"]
        labels = physical_names(self.names)
        for n, v, e in zip(labels, self.physical, self.physical_std, strict=True):
            lines.append(f"  {n:36s} {v: .6g} +- {e:.2g}")
        lines.append("base parameters (identifiable combinations; value +- standard error):")
        for n, v, e in zip(self.base_names, self.base_values, self.base_std, strict=True):
            lines.append(f"  {n:36s} {v: .6g} +- {e:.2g}")
        lines += self.notes
        return "\n".join(lines)


def physical_names(names: tuple[str, ...]) -> list[str]:
    """Labels of the physical parametrisation: m (kg), com_x/com_y (m, URDF link frame), inertia_com (kg m^2)."""
    out = []
    ren = {"m": "mass", "mcx": "com_x", "mcy": "com_y", "izz": "inertia_com"}
    for n in names:
        head, _, tail = n.rpartition(".")
        out.append(f"{head}.{ren.get(tail, tail)}")
    return out


def _prior(robot_model: RobotModel, n_params: int) -> tuple[np.ndarray, np.ndarray]:
    """Table 1 as a weak prior (value, sigma) in the physical parametrisation."""
    robot = robot_model.robot
    p0 = to_physical(np.concatenate([inertial_vector(robot), np.zeros(n_params - 4 * len(robot.loop_links) - 2),
                                     np.ones(2)]), len(robot.loop_links))
    sig = []
    for i in range(len(robot.loop_links)):
        sig += [0.2 * p0[4 * i], 0.03, 0.03, 0.5 * p0[4 * i + 3]]
    n_f = n_params - len(sig) - 2
    p0[len(sig):len(sig) + n_f] = np.tile([0.05, 0.01], n_f // 2)
    sig += list(np.tile([0.1, 0.05], n_f // 2)) + [0.3, 0.3]
    return p0, np.array(sig)


def identify(robot_model: RobotModel, recordings: list[Recording], total_mass: float | None = None,
             settings: Settings | None = None) -> Result:
    """Identify the loop from ``recordings`` (each with its case; at least one with a payload fixes the
    scale of the gains). ``total_mass`` (kg): the robot weighed on a scale (torque data cannot see it)."""
    s = settings or Settings()
    if not recordings:
        raise InputError("no recordings to identify from")
    fit = [samples(robot_model, r, s, "fit") for r in recordings]
    hold = [samples(robot_model, r, s, "holdout") for r in recordings] if s.holdout > 0 else []
    loop = fit[0].loop
    names = loop.names
    n, nl = loop.n_params, len(robot_model.robot.loop_links)
    notes: list[str] = []
    if not any(r.payload is not None for r in recordings):
        notes.append("note: no recording with a payload: the scale of masses, friction and gains rests on the prior")
    W = np.vstack([f.W for f in fit])
    y = np.concatenate([f.y for f in fit])
    p0, psig = _prior(robot_model, n)
    mass = float(total_mass) if total_mass is not None else float(robot_model.robot.total_mass)
    msig = s.mass_sigma if total_mass is not None else 0.1 * mass
    if total_mass is None:
        notes.append("note: no weighed total mass: it rests on the prior (torque data do not determine it)")
    # per-recording noise level from an unweighted first pass, then the weighted estimate
    sig_rows = np.ones(len(y))
    lo = np.concatenate([np.tile([1e-3, -0.5, -0.5, 1e-7], nl), np.zeros(n - 4 * nl - 2), [0.2, 0.2]])
    hi = np.concatenate([np.tile([50.0, 0.5, 0.5, 1.0], nl), np.full(n - 4 * nl - 2, 5.0), [5.0, 5.0]])
    p = np.clip(p0, lo, hi)
    for _ in range(2):
        # the data rows enter only through their QR factor: ||W t - y||^2 = ||R t - Q'y||^2 + const
        Q, R = np.linalg.qr(W / sig_rows[:, None])
        qy = Q.T @ (y / sig_rows)
        p = _solve(R, qy, p, p0, psig, mass, msig, lo, hi, nl)
        r = W @ to_linear(p, nl) - y
        off = 0
        for f in fit:
            k = len(f.y)
            for m in range(2):
                sl = slice(off + m, off + k, 2)
                sig_rows[sl] = max(float(np.sqrt(np.mean(r[sl] ** 2))), 1e-6)
            off += k
    Q, R = np.linalg.qr(W / sig_rows[:, None])
    jac = _jacobian(R, psig, msig, nl)
    J = jac(p)
    cov = np.linalg.pinv(J.T @ J)
    std = np.sqrt(np.diag(cov))
    theta = to_linear(p, nl)
    mvec = np.zeros(n)
    mvec[0:4 * nl:4] = 1.0
    base_names, base_vals, base_std, rank = _base(loop, W / sig_rows[:, None], y / sig_rows, names)
    fit_rms, fit_rel = _torque_error(fit, theta)
    hold_rms, hold_rel = _torque_error(hold, theta) if hold else (np.full(2, math.nan), math.nan)
    return Result(names, theta, p, std, float(p[0:4 * nl:4].sum()), float(math.sqrt(mvec @ cov @ mvec)),
                  base_names, base_vals, base_std, rank, fit_rms, fit_rel, hold_rms, hold_rel, len(y) // 2, notes)


#: the effort delays :func:`identify_with_effort_delay` tries, in sample periods of the recordings
EFFORT_DELAY_PERIODS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)


def identify_with_effort_delay(robot_model: RobotModel, recordings: list[Recording], total_mass: float | None = None,
                               settings: Settings | None = None) -> tuple[Result, float, list[tuple[float, float]]]:
    """:func:`identify` at each effort delay of :data:`EFFORT_DELAY_PERIODS` (in the recordings' sample
    period) and the one whose **held-out** torque error is the smallest: (its result, the delay s,
    [(delay s, held-out relative error), ...]). The delay is a property of the drives and the bus, which
    the data show: the efforts paired with the wrong instant of the motion predict held-out torque
    worse. Needs a held-out share (``settings.holdout`` > 0)."""
    s = settings or Settings()
    if not s.holdout > 0.0:
        raise InputError("the effort delay is chosen on the held-out data: give a holdout share > 0")
    if not recordings:
        raise InputError("no recordings to identify from")
    dt = float(np.median(np.diff(np.asarray(recordings[0].joint_t, dtype=float))))
    tried: list[tuple[float, float, Result]] = []
    for k in EFFORT_DELAY_PERIODS:
        res = identify(robot_model, recordings, total_mass, replace(s, effort_delay=k * dt))
        tried.append((k * dt, res.holdout_rel, res))
    delay, _, best = min(tried, key=lambda x: x[1])
    table = [(d, e) for d, e, _ in tried]
    best.notes.append("effort delay " + f"{delay * 1e3:.3g} ms, chosen on the held-out data from " +
                      ", ".join(f"{d * 1e3:.3g} ms: {100 * e:.3f} %" for d, e in table))
    return best, delay, table


def _jacobian(R: np.ndarray, psig: np.ndarray, msig: float, nl: int):  # noqa: ANN202 - a closure
    n = R.shape[1]
    mrow = np.zeros(n)
    mrow[0:4 * nl:4] = 1.0 / msig

    def jac(pp: np.ndarray) -> np.ndarray:
        return np.vstack([R @ _linear_jacobian(pp, nl), np.diag(1.0 / psig), mrow])
    return jac


def _solve(R: np.ndarray, qy: np.ndarray, start: np.ndarray, p0: np.ndarray, psig: np.ndarray, mass: float,
           msig: float, lo: np.ndarray, hi: np.ndarray, nl: int) -> np.ndarray:
    """Bounded least squares in the physical parameters: data (QR-reduced), prior and weighed mass."""
    def resid(pp: np.ndarray) -> np.ndarray:
        return np.concatenate([R @ to_linear(pp, nl) - qy, (pp - p0) / psig, [(pp[0:4 * nl:4].sum() - mass) / msig]])

    sol = optimize.least_squares(resid, np.clip(start, lo, hi), jac=_jacobian(R, psig, msig, nl), bounds=(lo, hi),
                                 method="trf", x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=500)
    return np.asarray(sol.x)


def _torque_error(parts: list[Samples], theta: np.ndarray) -> tuple[np.ndarray, float]:
    """RMS of (predicted - reported) effort per motor (N m), and its norm relative to the efforts' RMS."""
    err, ref = [], []
    for part in parts:
        W = part.W.copy()
        W[:, -2:] = 0.0
        pred = ((W @ theta) + 0.0).reshape(-1, 2)
        # the payload's own torque (the right-hand side is minus it, per unit gain)
        pred = (pred - part.y.reshape(-1, 2)) / theta[-2:]
        err.append(pred - part.u)
        ref.append(part.u)
    e, u = np.vstack(err), np.vstack(ref)
    rms = np.sqrt(np.mean(e ** 2, axis=0))
    return rms, float(np.sqrt(np.mean(e ** 2)) / np.sqrt(np.mean(u ** 2)))


def _base(loop: FixedLoop, W: np.ndarray, y: np.ndarray, names: tuple[str, ...]
          ) -> tuple[list[str], np.ndarray, np.ndarray, int]:
    """The base parameters: independent columns by QR with pivoting (scaled), each with the dependent
    columns it absorbs; least-squares values and standard errors (noise-weighted rows)."""
    scale = column_scale(loop)
    Ws = W * scale
    base = base_columns(Ws)
    dep = np.setdiff1d(np.arange(W.shape[1]), base)
    Wb = W[:, base]
    K = np.linalg.lstsq(Wb, W[:, dep], rcond=None)[0] if len(dep) else np.zeros((len(base), 0))
    if not np.any(y):
        # no payload anywhere: the equations are homogeneous; pin the first gain at 1 for the base report
        g = W.shape[1] - 2
        keep = base[base != g]
        beta = np.linalg.lstsq(W[:, keep], -W[:, g], rcond=None)[0]
        vals = np.zeros(len(base))
        vals[np.isin(base, keep)] = beta
        vals[base == g] = 1.0
        Wb_used = W[:, keep]
    else:
        vals = np.linalg.lstsq(Wb, y, rcond=None)[0]
        Wb_used = Wb
    cov = np.linalg.pinv(Wb_used.T @ Wb_used)
    std_used = np.sqrt(np.diag(cov))
    std = np.zeros(len(base))
    std[: len(std_used)] = std_used if len(std_used) == len(base) else 0.0
    if len(std_used) != len(base):
        std[np.isin(base, keep)] = std_used
    labels = []
    for i, b in enumerate(base):
        terms = [f"{K[i, j]:+.4g} {names[d]}" for j, d in enumerate(dep) if abs(K[i, j]) > 1e-9 * max(1.0, np.abs(K).max())]
        labels.append(names[b] + (" " + " ".join(terms) if terms else ""))
    return labels, vals, std, len(base)
