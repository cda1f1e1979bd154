"""The plant side of the CAN robot emulator: step the simulated robot in wall-clock periods.

:class:`PlantStepper` advances a :class:`~fivebar_ros.sim.plant.RollingPlant` to follow the wall clock
in whole physics steps, the package's one real-time stepper (:class:`fivebar_ros.sim.realtime.RealtimeStepper`,
also the mock driver's: a deficit beyond :data:`MAX_STEP_PERIODS` periods is dropped, so a late loop
integrates at most that much) with the actuators' joint torques, and keeps what the devices measure (physical joint names: rad,
rad/s, N.m; gyro rad/s) and a history of it. A failed step stops the plant and is kept in
:attr:`PlantStepper.error`. Not thread-safe: the emulator calls it under its lock.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping

import numpy as np

from fivebar_ros.errors import FivebarError
from fivebar_ros.sim.plant import RollingPlant, Sensors
from fivebar_ros.sim.realtime import RealtimeStepper

MAX_STEP_PERIODS = 5
"""A late loop steps the plant by at most this many periods (the rest of a deficit is dropped)."""

HISTORY = 5_000
"""Sensor snapshots kept for :meth:`PlantStepper.history`."""

TWO_PI = 2.0 * math.pi

Snapshot = tuple[float, dict[str, float], dict[str, float], float]
"""(time.time(), joint positions rad, joint velocities rad/s, gyro rate rad/s)."""


class PlantStepper:
    """``plant`` stepped every ``period`` s of ``time.monotonic()`` (``hold``: never integrated, a
    constant state for exact truth comparisons)."""

    def __init__(self, plant: RollingPlant, period: float, hold: bool = False) -> None:
        self.plant = plant
        self.period = float(period)
        self.hold = bool(hold)
        self.actuated = list(plant.robot_model.robot.actuated_joints)
        self.error = ""
        self.sensors: Sensors = plant.sensors()
        self.position: dict[str, float] = {}
        self.velocity: dict[str, float] = {}
        self.effort: dict[str, float] = {}
        self._history: deque[Snapshot] = deque(maxlen=HISTORY)
        self._pacer = RealtimeStepper(plant.physics_dt, MAX_STEP_PERIODS * self.period)
        self._measure()

    @property
    def gyro_rate(self) -> float:
        """The gyro's true rate, rad/s."""
        return float(self.sensors.gyro_rate)

    def start(self, now: float) -> None:
        """The clock starts at ``now`` (the first step integrates from here)."""
        self._pacer.start(now, self.plant.t)

    def step(self, now: float, torques: Mapping[str, float]) -> None:
        """Integrate up to ``now`` with joint-side ``torques`` (N.m by actuated joint; others 0),
        then measure and record."""
        n = self._pacer.due(now, self.plant.t)
        dt = n * self.plant.physics_dt
        if self.hold or self.error:
            self._pacer.start(now, self.plant.t)  # not integrating: the clock does not run ahead of it
        if not self.hold and not self.error and n > 0:
            torque = np.zeros(len(self.actuated))
            for joint, value in torques.items():
                torque[self.actuated.index(joint)] = value
            try:
                self.plant.step(torque, dt)
            except (FivebarError, np.linalg.LinAlgError, ValueError) as exc:
                self.error = f"plant step failed at t={self.plant.t:.4f} s: {exc}"
        self.sensors = self.plant.sensors()
        self._measure()
        self._history.append((time.time(), dict(self.position), dict(self.velocity), self.gyro_rate))

    def history(self) -> list[Snapshot]:
        """Recent snapshots, oldest first."""
        return list(self._history)

    def _measure(self) -> None:
        s = self.sensors
        last = self.position
        # the devices count turns: each reading follows the joint continuously. The plant's physical
        # view is defined to a whole turn only (its contact cases wrap their angles to [0, 2 pi)), and
        # at a landing's case change a joint's reading would jump by 2 pi, which the driver's
        # integrity check rightly rejects as a position step no joint can make
        self.position = {j: _follow(float(v), last.get(j)) for j, v in zip(s.joint_names, s.position, strict=True)}
        self.velocity = {j: float(v) for j, v in zip(s.joint_names, s.velocity, strict=True)}
        self.effort = {j: float(v) for j, v in zip(s.joint_names, s.effort, strict=True)}


def _follow(angle: float, last: float | None) -> float:
    """``angle`` (rad) plus the whole turns that put it within half a turn of ``last`` (None: as is)."""
    if last is None:
        return angle
    return angle + TWO_PI * round((last - angle) / TWO_PI)
