"""The one sensor-noise convention (fivebar_ros/model/sensors.py), checked by its meaning: the
integral of the sampled noise has the angle random walk density * sqrt(t) at any sample rate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fivebar_ros.errors import ConfigError
from fivebar_ros.model.sensors import white_noise_sigma, white_noise_variance


@pytest.mark.parametrize("rate_hz", [250.0, 500.0, 1000.0])
def test_integrated_noise_has_the_angle_random_walk_of_its_density(rate_hz: float) -> None:
    density, duration, runs = math.radians(0.01), 1.0, 4000
    rng = np.random.default_rng(7)
    n = int(duration * rate_hz)
    samples = rng.standard_normal((runs, n)) * white_noise_sigma(density, rate_hz)
    angle = samples.sum(axis=1) / rate_hz  # rectangle rule, as the estimator integrates per sample
    # the sample std of 4000 runs is within 3 standard errors (sqrt(1/(2 runs)) = 1.1 %) of the truth
    assert np.std(angle) == pytest.approx(density * math.sqrt(duration), rel=0.035)


def test_variance_is_sigma_squared_and_zero_density_is_exact() -> None:
    assert white_noise_variance(2.4e-4, 500.0) == pytest.approx(white_noise_sigma(2.4e-4, 500.0) ** 2)
    assert white_noise_sigma(0.0, 500.0) == 0.0


@pytest.mark.parametrize("density, rate", [(-1e-4, 500.0), (math.nan, 500.0), (1e-4, 0.0), (1e-4, math.inf)])
def test_bad_values_are_refused_with_the_value(density: float, rate: float) -> None:
    with pytest.raises(ConfigError, match="must be a finite number"):
        white_noise_sigma(density, rate)
