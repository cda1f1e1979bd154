"""The sensor-noise convention of the package: one definition for every simulated sensor.

A gyro's white rate noise is given as a density N (rad/s/sqrt(Hz), the datasheet's "rate noise
density"; its angle random walk is N in rad/sqrt(s)). Sampled at ``rate_hz`` the per-sample standard
deviation is ``N * sqrt(rate_hz)``, so that the integral of the samples (phi from the gyro) has the
standard deviation ``N * sqrt(t)`` after t seconds whatever the rate (IEEE Std 952 angle random walk).
The mock driver's gyro, the estimator's synthetic inputs and the CAN robot emulator all use it.
"""

from __future__ import annotations

import math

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
