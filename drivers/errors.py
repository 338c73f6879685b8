"""The typed errors every device raises.

Each error says what happened and in what state the device is left, so that
the acquisition engine (and a person reading a log) can decide whether to
retry, re-home, or stop. All derive from :class:`DeviceError`.
"""

from __future__ import annotations

__all__ = [
    "DeviceError",
    "NotConnected",
    "Disconnected",
    "LimitViolation",
    "DeviceTimeout",
    "NotHomed",
    "CaptureError",
    "ConfigurationError",
]


class DeviceError(Exception):
    """A device failed.

    Parameters
    ----------
    device : the device's name (e.g. "stage.tilt", "camera")
    what : what happened
    state : the state the device is left in (e.g. "stopped at 12.500 deg, homed")
    """

    def __init__(self, device: str, what: str, state: str | None = None):
        self.device = device
        self.what = what
        self.state = state
        text = f"{device}: {what}"
        if state:
            text += f" (state: {state})"
        super().__init__(text)


class NotConnected(DeviceError):
    """A method that needs the device was called before connect() or after close()."""


class Disconnected(DeviceError):
    """The device went away (a port vanished, a camera was unplugged)."""


class LimitViolation(DeviceError, ValueError):
    """A target outside the axis limits; raised before any motion."""


class DeviceTimeout(DeviceError, TimeoutError):
    """An operation did not finish within its timeout."""


class NotHomed(DeviceError):
    """A move was asked of an axis that must be homed first."""


class CaptureError(DeviceError):
    """A capture failed or returned an unusable frame."""


class ConfigurationError(DeviceError, ValueError):
    """A device was configured with values it cannot use."""
