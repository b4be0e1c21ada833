"""Typed exceptions of vinejax.

Every user mistake surfaces as a subclass of :class:`VinejaxError` with a one-line message that
says what is wrong and, where it helps, what to do. The CLI catches ``VinejaxError`` and prints
``vinejax: error: <message>`` with a non-zero exit code instead of a traceback.
"""

from __future__ import annotations


class VinejaxError(Exception):
    """Base class of every error vinejax raises on purpose."""


class InputError(VinejaxError, ValueError):
    """Bad user input: wrong shape, NaN, out of range, missing field, malformed file."""


class ImageError(InputError):
    """An image that cannot be read or is unusable (missing, greyscale, too small)."""


class RobotModelError(VinejaxError):
    """A URDF that does not parse, an unknown link or joint name, an unsupported joint type."""


class CalibrationError(VinejaxError):
    """Calibration cannot run or cannot be trusted (too few samples, degenerate poses, ...)."""


class DriverError(VinejaxError):
    """Hardware-facing failure: a port that does not open, a servo that does not answer."""


class ServoFault(DriverError):
    """A servo reported a hardware error or did not answer properly.

    ``hardware_bits`` is the servo's Hardware Error Status (address 70; 0 when the fault is a
    communication error: no status packet, corrupt packets, a refused write)."""

    def __init__(self, servo_id: int, joint: str, reason: str, hardware_bits: int = 0):
        self.servo_id = servo_id
        self.joint = joint
        self.reason = reason
        self.hardware_bits = int(hardware_bits)
        super().__init__(f"servo {servo_id} ({joint}): {reason}")


class LimitError(VinejaxError):
    """A motion goal outside the joint limits or below the table plane; it was not sent."""


class CameraError(DriverError):
    """The camera cannot be opened, stopped delivering frames, or a recording is unusable."""
