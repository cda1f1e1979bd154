"""The sensor-noise convention of the package: one definition for every simulated sensor.

A gyro's white rate noise is given as a density N (rad/s/sqrt(Hz), the datasheet's "rate noise
density"; its angle random walk is N in rad/sqrt(s)). Sampled at ``rate_hz`` the per-sample standard
deviation is ``N * sqrt(rate_hz)``, so that the integral of the samples (phi from the gyro) has the
standard deviation ``N * sqrt(t)`` after t seconds whatever the rate (IEEE Std 952 angle random walk).
The mock driver's gyro, the estimator's synthetic inputs and the CAN robot emulator all use it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fivebar_ros.errors import ConfigError


def white_noise_sigma(density: float, rate_hz: float) -> float:
    """Per-sample standard deviation (rad/s) of white noise of ``density`` (rad/s/sqrt(Hz)) sampled at
    ``rate_hz`` (Hz): ``density * sqrt(rate_hz)``; :class:`ConfigError` on a negative or non-finite
    density or a non-positive rate."""
    if not (math.isfinite(density) and density >= 0.0):
        raise ConfigError(f"noise density={density!r} must be a finite number >= 0")
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ConfigError(f"sample rate rate_hz={rate_hz!r} must be a finite number > 0")
    return density * math.sqrt(rate_hz)


def white_noise_variance(density: float, rate_hz: float) -> float:
    """Per-sample variance ((rad/s)^2) of :func:`white_noise_sigma` (the Imu message's covariance)."""
    return white_noise_sigma(density, rate_hz) ** 2


def measure(position: np.ndarray, velocity: np.ndarray, gyro_rate: float, *, frozen: bool, encoder_counts: int,
            gyro_bias: float, gyro_sigma: float, gyro_range: float, rng: Any) -> tuple[np.ndarray, np.ndarray, float]:
    """What the simulated robot's sensors read, from the plant's noise-free view (the mock driver's
    measurement; :mod:`fivebar_ros.sim.lockstep` replays it): encoder angles (rad, quantised to
    ``encoder_counts`` per turn when > 0, wrapped to (-pi, pi]), their rates (rad/s) and the gyro rate
    (rad/s) + ``gyro_bias`` + white noise of ``gyro_sigma`` (one ``rng.standard_normal()`` draw per
    call when > 0), clipped at +-``gyro_range``. ``frozen`` (the robot held still before its release):
    zero rates, the gyro reads bias and noise only."""
    from fivebar_ros.model import kinematics as kin

    pos, vel, gyro = position, velocity, gyro_rate
    if frozen:
        vel = np.zeros_like(vel)
        gyro = 0.0
    if encoder_counts > 0:
        res = 2.0 * math.pi / encoder_counts
        pos = np.round(pos / res) * res
    pos = np.asarray(kin.wrap_angle(pos))
    gyro = gyro + gyro_bias + (gyro_sigma * float(rng.standard_normal()) if gyro_sigma > 0 else 0.0)
    return pos, vel, min(max(gyro, -gyro_range), gyro_range)
