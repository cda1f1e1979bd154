"""The excitation player: what the robot lying on its floor link is commanded, sample by sample.

:class:`ExcitationPlayer` is the ROS-free core of the excitation node (``fivebar_ros.nodes.excitation``):
each joint sample (the four encoder angles and rates as the driver reports them, physical names,
rad and rad/s) gives the two motor efforts (N m, ``robot.actuated_joints`` order) to command. Modes:

- ``excitation``: hold the excitation's start shape for ``hold`` s (the robot lying still: the gyro's
  rest), then track the Fourier excitation with :class:`~fivebar_ros.identification.plant.TrackingController`
  (computed torque on Table 1, the known payload included, plus PD on the motor angles) for
  ``duration`` s;
- ``hold``: hold the start shape for ``duration`` s (a rest for the gyro bias, under the motors);
- ``jog``: hold the start shape and add a ``jog_amplitude`` N m, 1 Hz sine on the first motor for the
  first half of ``duration``, then on the second (the torque-sign check of fivebar-calibrate).

Saturation is a step of its own: the law's torque is clipped at ``torque_limit`` per motor, and every
clipped sample is counted (:attr:`ExcitationPlayer.saturated`, with the largest excess) so that the
node can report it. After the end (``hold + duration`` s) the reference stops where it is (rates zero)
and :attr:`Command.done` is set; :meth:`ExcitationPlayer.stop` gives the safe command, zero torque.
Time is the samples' own stamps (s), from the first sample on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fivebar_ros.errors import InputError
from fivebar_ros.identification.excitation import Fourier, start_shape
from fivebar_ros.identification.loop import FixedLoop, inertial_vector
from fivebar_ros.identification.plant import TrackingController
from fivebar_ros.identification.recording import Payload
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import RobotModel

#: the player's modes
MODES = ("excitation", "hold", "jog")


@dataclass(frozen=True)
class PlayerSettings:
    """The player's settings (SI): mode, durations (s), torque limit (N m per motor), PD gains
    (N m/rad, N m s/rad), the jog's amplitude (N m). The damping gain is low enough for the loop's
    delays (sensor and command latency up to 5 ms each plus a period of jitter, the realistic set's
    bounds): on the mock with those latencies kd = 3 N m s/rad oscillated into the torque limit,
    1.5 tracks; the limit leaves the excitation design's 4.5 N m a margin for the model error."""

    mode: str = "excitation"
    duration: float = 20.0
    hold: float = 0.0
    torque_limit: float = 5.0
    kp: float = 40.0
    kd: float = 1.5
    jog_amplitude: float = 0.5

    def checked(self) -> PlayerSettings:
        """Self, or :class:`InputError` naming the first bad value."""
        if self.mode not in MODES:
            raise InputError(f"mode={self.mode!r} must be one of {list(MODES)}")
        for name in ("duration", "torque_limit", "kp", "kd"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f"{name}={v!r} must be a finite number > 0")
        for name in ("hold", "jog_amplitude"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"{name}={v!r} must be a finite number >= 0")
        if self.jog_amplitude > self.torque_limit:
            raise InputError(f"jog_amplitude={self.jog_amplitude!r} N m exceeds torque_limit={self.torque_limit!r} N m")
        return self


@dataclass(frozen=True)
class Command:
    """One sample's answer: efforts (N m, actuated joints' order), whether the law was clipped, and
    whether the run is over (the reference then holds still)."""

    effort: tuple[float, float]
    saturated: bool
    done: bool


class ExcitationPlayer:
    """Commands for the robot lying on the floor link of ``case`` (see the module docstring).

    ``traj`` and ``theta0`` (model angles of ``case``, a closed shape near the trajectory's start, rad)
    come from an excitation file (fivebar-identify --design); ``payload`` is the known mass clamped on
    a link during the run (the controller's model includes it).
    """

    def __init__(self, model: RobotModel, case: str, traj: Fourier, theta0: np.ndarray,
                 settings: PlayerSettings, payload: Payload | None = None) -> None:
        self.settings = settings.checked()
        self.model = model
        self.loop = FixedLoop(model, case)
        self.traj = traj
        self.encoders = tuple(model.robot.encoder_joints)
        self.start = start_shape(self.loop, traj.motor(0.0)[0][0], np.asarray(theta0, dtype=float))
        params = np.concatenate([inertial_vector(model.robot), np.zeros(self.loop.n_params - self.loop.n_pi - 2),
                                 np.ones(2)])
        if payload is not None:
            i = list(model.robot.loop_links).index(payload.link)
            params[4 * i:4 * i + 4] += payload.inertial()
        s = self.settings
        self._params = params
        self.law = TrackingController(self.loop, traj, self.start, params, kp=s.kp, kd=s.kd,
                                      torque_limit=math.inf)
        self._end_law: TrackingController | None = None
        self._t0: float | None = None
        self._last: float | None = None  # s, the stamp of the newest sample answered
        self._theta = self.start.copy()
        #: samples whose law torque was clipped, and the largest excess over the limit (N m)
        self.saturated = 0
        self.max_excess = 0.0
        self.samples = 0

    @property
    def end(self) -> float:
        """s after the first sample at which the run is over."""
        s = self.settings
        return (s.hold + s.duration) if s.mode == "excitation" else s.duration

    def _trajectory_time(self, t: float) -> float:
        """s along the excitation (0 while holding; frozen at the end)."""
        s = self.settings
        if s.mode != "excitation":
            return 0.0
        return min(max(t - s.hold, 0.0), s.duration)

    def is_new(self, stamp: float) -> bool:
        """Whether a sample stamped ``stamp`` (s) is newer than every one answered so far. A sample
        again (the lockstep mock re-sends its first sample until it is answered, and a copy can arrive
        after the answer) is not answered twice: its answer would reach the command gate after the
        next tick's and stand in for it."""
        return self._last is None or float(stamp) > self._last

    def command(self, stamp: float, names: tuple[str, ...] | list[str], position: np.ndarray,
                velocity: np.ndarray) -> Command:
        """The efforts for the sample at ``stamp`` (s): ``position``, ``velocity`` (rad, rad/s) of the
        joints ``names`` (the four encoder joints, any order). :class:`InputError` for a sample that
        lacks an encoder joint or holds a non-finite value."""
        idx = [list(names).index(j) if j in names else -1 for j in self.encoders]
        if -1 in idx:
            raise InputError(f"joint sample names {list(names)} lack some of {list(self.encoders)}")
        x = np.asarray(position, dtype=float)[idx]
        xd = np.asarray(velocity, dtype=float)[idx]
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xd))):
            raise InputError(f"joint sample at {stamp:.6f} s is not finite: {x.tolist()}, {xd.tolist()}")
        if self._t0 is None:
            self._t0 = float(stamp)
        self._last = float(stamp) if self._last is None else max(self._last, float(stamp))
        t = float(stamp) - self._t0
        th = self._theta + np.asarray(kin.wrap_angle(self.loop.model_angles(x[None])[0] - self._theta))
        self._theta = th
        thd = self.loop.model_rates(xd[None])[0]
        tt = self._trajectory_time(t)
        u = self._hold_or_track(tt, th, thd, t >= self.end)
        if self.settings.mode == "jog" and t < self.end:
            u[0 if t < self.end / 2 else 1] += self.settings.jog_amplitude * math.sin(2.0 * math.pi * t)
        return self._saturate(u, t >= self.end)

    def _hold_or_track(self, tt: float, th: np.ndarray, thd: np.ndarray, done: bool) -> np.ndarray:
        """The law's torque (N m) at trajectory time ``tt``; after the end the reference stands still
        where the excitation left it (computed torque of that shape, PD with zero rate reference)."""
        if done:
            if self._end_law is None:
                mu = self.law.reference(tt)[0]
                still = Fourier(mu, np.zeros((2, 1)), np.zeros((2, 1)), self.traj.period)
                self._end_law = TrackingController(self.loop, still, th, self._params, kp=self.settings.kp,
                                                   kd=self.settings.kd, torque_limit=math.inf)
            return np.asarray(self._end_law(1.0e3, th, thd), dtype=float)
        return np.asarray(self.law(tt, th, thd), dtype=float)

    def _saturate(self, u: np.ndarray, done: bool) -> Command:
        """The saturation step: clip at the limit, count and remember the excess."""
        lim = self.settings.torque_limit
        excess = float(np.max(np.abs(u))) - lim
        self.samples += 1
        clipped = excess > 0.0
        if clipped:
            self.saturated += 1
            self.max_excess = max(self.max_excess, excess)
        v = np.clip(u, -lim, lim)
        return Command((float(v[0]), float(v[1])), clipped, done)

    @staticmethod
    def stop() -> tuple[float, float]:
        """The safe command: zero torque on both motors."""
        return (0.0, 0.0)

    def summary(self) -> str:
        """One line: samples, clipped samples and the largest excess."""
        return (f"{self.samples} samples, {self.saturated} clipped at {self.settings.torque_limit:g} N m"
                + (f" (largest excess {self.max_excess:.3f} N m)" if self.saturated else ""))
