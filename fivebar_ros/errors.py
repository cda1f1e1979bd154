"""The package's one exception hierarchy.

Every error raised by fivebar_ros derives from :class:`FivebarError` and names the value that was
wrong, so that a log line alone tells what to fix.
"""

from __future__ import annotations


class FivebarError(Exception):
    """Base class of every error fivebar_ros raises on purpose."""


class ConfigError(FivebarError, ValueError):
    """A configuration file or parameter has a missing, malformed or out-of-range value."""


class ModelError(FivebarError, ValueError):
    """The robot model cannot be built or evaluated (e.g. an unknown contact case)."""


class ClosureError(ModelError):
    """A shape that cannot close the 5R loop (Fig. 8, area c) or a solver that did not converge."""


class SingularError(FivebarError):
    """A control-law matrix is singular or ill-conditioned beyond its limit."""


class InputError(FivebarError, ValueError):
    """A state, measurement or command holds NaN/inf or has the wrong shape."""


class CanError(FivebarError):
    """Error on the CAN side (bus, device, protocol)."""


class CanFrameError(CanError, ValueError):
    """A malformed or unknown CAN frame."""


class DeviceConfigError(ConfigError):
    """The device table is invalid."""
