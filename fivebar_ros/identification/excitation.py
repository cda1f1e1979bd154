"""Excitation trajectories for the loop lying on its floor link: finite Fourier series on the motors.

The two motor angles (the relative angles of the actuated joints, ``mu = S theta`` with ``S`` the
motors' rate map, rad) follow ``mu_i(t) = mu0_i + sum_l a_il / (l w) sin(l w t) - b_il / (l w)
cos(l w t)`` (period ``2 pi / w``); the dependent joints follow from the loop closure (Newton on
``[closure(theta); S theta - mu] = 0``, continued from the previous sample), the rates and
accelerations from the closure's derivatives. :func:`design` chooses the coefficients for a
well-conditioned regressor (the condition number of the base-parameter regressor, columns scaled by
the Table 1 magnitudes) within the torque and speed limits, keeping the floor link on the floor
(both ends' normal forces above a margin, the friction inside the cone) and every other vertex
above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pathlib import Path

import numpy as np
import yaml
from scipy import optimize

from fivebar_ros.errors import ClosureError, InputError
from fivebar_ros.identification.loop import FixedLoop, inertial_vector
from fivebar_ros.identification.recording import Payload
from fivebar_ros.model import kinematics as kin


@dataclass(frozen=True)
class Limits:
    """Bounds an excitation keeps: motor torque (N m), joint speed (rad/s), floor margins."""

    torque: float = 4.5
    speed: float = 6.0
    min_normal: float = 10.0    # N, each end of the floor link (a margin for the model error)
    mu: float = 0.4             # floor friction coefficient assumed for the cone
    min_height: float = 0.03    # m, every vertex not on the floor
    min_det: float = 0.02       # |det [Psi; S]| / (l^2): away from the singular shapes


@dataclass(frozen=True)
class Fourier:
    """A finite Fourier series on the two motor angles (rad, rad/s): ``a``, ``b`` are 2 x H."""

    mu0: np.ndarray
    a: np.ndarray
    b: np.ndarray
    period: float

    @property
    def harmonics(self) -> int:
        return int(self.a.shape[1])

    def motor(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mu, mu_dot, mu_ddot) at times ``t`` (N,): each N x 2."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w = 2.0 * math.pi / self.period
        lw = w * np.arange(1, self.harmonics + 1)
        s, c = np.sin(np.outer(t, lw)), np.cos(np.outer(t, lw))
        mu = self.mu0 + s @ (self.a / lw).T - c @ (self.b / lw).T
        mud = c @ self.a.T + s @ self.b.T
        mudd = -s @ (self.a * lw).T + c @ (self.b * lw).T
        return mu, mud, mudd

    def as_dict(self) -> dict[str, object]:
        return {"mu0": self.mu0.tolist(), "a": self.a.tolist(), "b": self.b.tolist(), "period": self.period}

    @classmethod
    def from_dict(cls, raw: dict[str, object]) -> Fourier:
        try:
            f = cls(np.asarray(raw["mu0"], dtype=float), np.asarray(raw["a"], dtype=float),
                    np.asarray(raw["b"], dtype=float), float(raw["period"]))  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"excitation {raw!r}: needs mu0 (2), a, b (2 x H), period (s): {exc}") from exc
        if f.mu0.shape != (2,) or f.a.shape != f.b.shape or f.a.ndim != 2 or f.a.shape[0] != 2 or not f.period > 0:
            raise InputError(f"excitation: mu0 must be 2 values, a and b 2 x H, period > 0 (got {raw!r})")
        return f


def closure_shape(loop: FixedLoop, mu: np.ndarray, guess: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """theta (4,) closing the loop with motor angles ``mu`` (2,), by Newton from ``guess``."""
    S = loop._S
    th = np.array(guess, dtype=float)
    for _ in range(30):
        f = np.concatenate([kin.closure_residual(th, loop.lengths), S @ th - mu])
        if float(np.max(np.abs(f))) < tol:
            return th
        J = np.vstack([kin.psi(th, loop.lengths)[:, :4], S])
        th = th - np.linalg.solve(J, f)
    raise ClosureError(f"motor angles {np.asarray(mu).tolist()} rad: no closed shape near {np.asarray(guess).tolist()}")


def start_shape(loop: FixedLoop, mu: np.ndarray, theta0: np.ndarray, steps: int = 20) -> np.ndarray:
    """The closed shape with motor angles ``mu`` reached from the closed shape ``theta0`` by
    continuation (the motor angles moved in ``steps`` straight steps; Newton per step)."""
    th = np.asarray(theta0, dtype=float)
    m0 = loop._S @ th
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        th = closure_shape(loop, m0 + s * (np.asarray(mu, dtype=float) - m0), th)
    return th


def motion(loop: FixedLoop, traj: Fourier, t: np.ndarray, theta0: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta, theta_dot, theta_ddot (N x 4) of ``traj`` at the increasing times ``t``; ``theta0`` a
    closed shape near the first sample (the continuation's start)."""
    mu, mud, mudd = traj.motor(t)
    S = loop._S
    out = np.zeros((len(t), 3, 4))
    th = start_shape(loop, mu[0], theta0)
    for i in range(len(t)):
        th = closure_shape(loop, mu[i], th)
        J = np.vstack([kin.psi(th, loop.lengths)[:, :4], S])
        thd = np.linalg.solve(J, np.concatenate([np.zeros(2), mud[i]]))
        pdq = kin.psi_dot_qdot(th, thd, loop.lengths)
        thdd = np.linalg.solve(J, np.concatenate([-pdq, mudd[i]]))
        out[i] = th, thd, thdd
    return out[:, 0], out[:, 1], out[:, 2]


@dataclass
class Check:
    """How an excitation uses its limits (the worst sample of a period)."""

    torque: float
    speed: float
    min_normal: float
    friction_use: float
    min_height: float
    min_det: float
    cond: float
    smin: float = 0.0

    def violations(self, lim: Limits) -> list[str]:
        out = []
        if self.torque > lim.torque:
            out.append(f"peak motor torque {self.torque:.2f} N m > {lim.torque} N m")
        if self.speed > lim.speed:
            out.append(f"peak joint speed {self.speed:.2f} rad/s > {lim.speed} rad/s")
        if self.min_normal < lim.min_normal:
            out.append(f"floor-link normal force {self.min_normal:.2f} N < {lim.min_normal} N")
        if self.friction_use > 1.0:
            out.append(f"floor friction {self.friction_use:.2f} x the cone (mu {lim.mu})")
        if self.min_height < lim.min_height:
            out.append(f"a vertex {self.min_height * 1000:.1f} mm above the floor (< {lim.min_height * 1000:.0f} mm)")
        if self.min_det < lim.min_det:
            out.append(f"near a singular shape (|det| {self.min_det:.3g} < {lim.min_det})")
        return out


def evaluate(loop: FixedLoop, traj: Fourier, theta0: np.ndarray, lim: Limits, samples: int = 100,
             params: np.ndarray | None = None) -> tuple[Check, np.ndarray]:
    """Check one period of ``traj`` with the Table 1 model (or ``params``, :func:`~fivebar_ros.identification.loop.param_names`
    order; default friction 0, gains 1). Returns the check and the period's stacked regressor (2N x n)."""
    t = np.linspace(0.0, traj.period, samples, endpoint=False)
    th, thd, thdd = motion(loop, traj, t, theta0)
    if params is None:
        params = np.concatenate([inertial_vector(loop.robot), np.zeros(loop.n_params - loop.n_pi - 2), np.ones(2)])
    pi = params[:loop.n_pi]
    rows, torque, normals, fric, heights, dets = [], 0.0, [], [], [], []
    S = loop._S
    l2 = float(np.mean(loop.lengths)) ** 2
    for i in range(samples):
        r = loop.motor_rows(th[i], thd[i], thdd[i])
        u = r @ params
        torque = max(torque, float(np.max(np.abs(u))))
        rows.append(r)
        rc = loop.reactions(pi, th[i], thd[i], thdd[i], u)
        normals.append(min(rc.normal_pivot, rc.normal_far))
        fric.append(abs(rc.tangential) / max(lim.mu * (rc.normal_pivot + rc.normal_far), 1e-9))
        h = loop.case_model.vertex_heights(np.append(th[i], 0.0))
        heights.append(min(h[1], h[2], h[3]))
        dets.append(abs(np.linalg.det(np.vstack([kin.psi(th[i], loop.lengths)[:, :4], S]))) / l2)
    speed = float(np.max(np.abs(np.hstack([thd, loop.joint_rates(thd)]))))
    W = np.vstack(rows)
    sv = regressor_singular_values(loop, W)
    chk = Check(torque, speed, float(min(normals)), float(max(fric)), float(min(heights)), float(min(dets)),
                float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf, float(sv[-1]))
    return chk, W


def column_scale(loop: FixedLoop) -> np.ndarray:
    """Typical magnitude of each parameter (Table 1; friction 0.05 N m, 0.01 N m s/rad; gains 1)."""
    pi = np.abs(inertial_vector(loop.robot))
    pi = np.maximum(pi, 0.02 * np.repeat(pi[0::4], 4))  # first moments that are 0 in Table 1 still vary
    n_f = loop.n_params - loop.n_pi - 2
    return np.concatenate([pi, np.tile([0.05, 0.01], n_f // 2), np.ones(2)])


def regressor_singular_values(loop: FixedLoop, W: np.ndarray) -> np.ndarray:
    """Singular values of the base-parameter part of ``W`` without the gain columns (columns scaled by
    :func:`column_scale`; the base columns chosen by QR with column pivoting), per sqrt(row)."""
    Ws = W[:, :-2] * column_scale(loop)[:-2]
    base = base_columns(Ws)
    return np.linalg.svd(Ws[:, base], compute_uv=False) / math.sqrt(len(W))


def regressor_condition(loop: FixedLoop, W: np.ndarray) -> float:
    """Condition number of the base-parameter regressor (:func:`regressor_singular_values`)."""
    s = regressor_singular_values(loop, W)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def base_columns(W: np.ndarray, rtol: float = 1e-8) -> np.ndarray:
    """Indices of a maximal independent set of columns of ``W`` (QR with column pivoting)."""
    from scipy.linalg import qr

    _, R, perm = qr(W, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > rtol * d[0])) if d.size and d[0] > 0 else 0
    return np.sort(perm[:rank])


def design(loop: FixedLoop, theta0: np.ndarray, lim: Limits | None = None, harmonics: int = 4,
           period: float = 10.0, seed: int = 0, max_evals: int = 400, samples: int = 60) -> tuple[Fourier, Check]:
    """Fourier coefficients for a low regressor condition number and a large smallest singular value
    (the weakest parameter combination's information) within ``lim`` around the shape
    ``theta0`` (a closed shape of the loop lying on its floor link). Seeded and deterministic.

    Starts from random coefficients shrunk until feasible, then minimises log(cond) - log(s_min) plus penalties
    (Nelder-Mead). Raises :class:`InputError` if no feasible start is found.
    """
    lim = lim or Limits()
    rng = np.random.default_rng(seed)
    mu0 = loop._S @ np.asarray(theta0, dtype=float)
    n = 2 * harmonics

    def make(x: np.ndarray) -> Fourier:
        return Fourier(mu0, x[:n].reshape(2, harmonics), x[n:].reshape(2, harmonics), period)

    def cost(x: np.ndarray) -> float:
        try:
            chk, _ = evaluate(loop, make(x), theta0, lim, samples)
        except (ClosureError, InputError, np.linalg.LinAlgError):
            return 1e6
        pen = 0.0
        pen += max(0.0, chk.torque / lim.torque - 1.0) + max(0.0, chk.speed / lim.speed - 1.0)
        pen += max(0.0, (lim.min_normal - chk.min_normal) / lim.min_normal) + max(0.0, chk.friction_use - 1.0)
        pen += max(0.0, (lim.min_height - chk.min_height) / lim.min_height) + max(0.0, (lim.min_det - chk.min_det) / lim.min_det)
        # a low condition number (no parameter combination hidden behind another) and a large smallest
        # singular value (the weakest combination still well above the noise): the motion's amplitude
        return math.log(chk.cond) - math.log(max(chk.smin, 1e-12)) + 100.0 * pen

    x0 = None
    for _ in range(40):
        x = rng.normal(0.0, 0.6, 2 * n) / np.tile(np.arange(1, harmonics + 1), 4)
        for _shrink in range(8):
            if cost(x) < 1e5 and not evaluate(loop, make(x), theta0, lim, samples)[0].violations(lim):
                x0 = x
                break
            x = 0.7 * x
        if x0 is not None:
            break
    if x0 is None:
        raise InputError(f"no feasible excitation found around theta0={np.asarray(theta0).tolist()} rad within {lim}")
    res = optimize.minimize(cost, x0, method="Nelder-Mead", options={"maxfev": max_evals, "xatol": 1e-4, "fatol": 1e-4})
    best = res.x if res.fun <= cost(x0) else x0
    traj = make(best)
    chk, _ = evaluate(loop, traj, theta0, lim, samples)
    if chk.violations(lim):  # the penalty's optimum may graze a bound: shrink back inside
        for _ in range(10):
            best = 0.97 * best
            traj = make(best)
            chk, _ = evaluate(loop, traj, theta0, lim, samples)
            if not chk.violations(lim):
                break
    return traj, chk


def load_excitation(path: str | Path) -> tuple[str, np.ndarray, Fourier, Payload | None]:
    """(case, theta0 (model angles of the case, rad), trajectory, payload) of an excitation file (the
    YAML fivebar-identify --design writes: case, theta0, fourier, payload); :class:`InputError` names
    the file if it is not one."""
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        payload = Payload.from_dict(doc["payload"]) if doc.get("payload") else None
        theta0 = np.asarray(doc["theta0"], dtype=float)
        out = str(doc["case"]), theta0, Fourier.from_dict(doc["fourier"]), payload
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise InputError(f"{path} is not an excitation file (case, theta0, fourier): {exc}") from exc
    if theta0.shape != (4,) or not np.all(np.isfinite(theta0)):
        raise InputError(f"{path}: theta0 must be 4 finite angles (rad), got {theta0.tolist()}")
    return out
