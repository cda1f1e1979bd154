"""The one real-time stepper: how much plant time a simulated robot owes to a wall clock.

Both simulated robots that run on the wall clock use it: the mock driver's clock thread
(fivebar_ros/nodes/mock_driver.py, ``clock: thread``) and the CAN robot emulator
(:class:`fivebar_ros.sim.plant_stepper.PlantStepper`). The plant follows wall time since its start in
whole physics steps; a loop that ran late catches up over the next calls (at most ``max_steps`` per
call), and a deficit beyond ``max_lag`` is dropped and counted: the plant slows down instead of
jumping (a jump would integrate a torque held far longer than the actuators held it).

Times are in seconds of any monotonic clock (``time.perf_counter`` / ``time.monotonic``); nothing
here reads a clock itself, so the tests run it on a synthetic one.
"""

from __future__ import annotations

import math

from fivebar_ros.errors import ConfigError


class RealtimeStepper:
    """Whole ``step``-second physics steps owed to a plant whose time should follow a wall clock."""

    def __init__(self, step: float, max_lag: float, max_steps: int | None = None) -> None:
        for name, v in (("step", step), ("max_lag", max_lag)):
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"{name}={v!r} must be a finite number of seconds > 0")
        if max_steps is not None and max_steps < 1:
            raise ConfigError(f"max_steps={max_steps!r} must be >= 1 (or None: no cap)")
        self.step = float(step)
        self.max_lag = float(max_lag)
        self.max_steps = max_steps
        #: wall time at which plant time would be 0 (moves forward when a deficit is dropped)
        self.ref = 0.0
        #: calls that dropped a deficit beyond max_lag
        self.overruns = 0

    def start(self, now: float, plant_t: float = 0.0) -> None:
        """The plant is at ``plant_t`` s at wall time ``now``."""
        self.ref = float(now) - float(plant_t)

    def lag(self, now: float, plant_t: float) -> float:
        """Plant time behind the wall clock (s; negative: ahead)."""
        return (float(now) - self.ref) - float(plant_t)

    def due(self, now: float, plant_t: float) -> int:
        """Physics steps to integrate now: the lag in whole steps (rounded), after dropping what
        exceeds ``max_lag`` (counted in :attr:`overruns`), capped at ``max_steps``; 0 if ahead."""
        lag = self.lag(now, plant_t)
        if lag > self.max_lag:
            self.overruns += 1
            self.ref += lag - self.max_lag
            lag = self.max_lag
        n = int(round(lag / self.step))
        if self.max_steps is not None:
            n = min(n, self.max_steps)
        return max(n, 0)
