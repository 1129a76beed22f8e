"""The exception tree shared by every layer.

Each error carries the context a user needs to fix it: the file, line and field of bad input,
or the device and register of a hardware fault. ``str(err)`` is the one line the CLI prints.

``UserError`` (exit 2) is bad input the user can fix; every other ``RigError`` (exit 1) is a
runtime failure: a device gone, a solver that failed.
"""

from __future__ import annotations


class RigError(Exception):
    """Base of every error the rig reports to a user."""

    exit_code = 1

    def __init__(self, message: str, *, where: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.where = where

    def __str__(self) -> str:
        return f"{self.where}: {self.message}" if self.where else self.message


class UserError(RigError):
    """Bad input (arguments, files, configuration): exit code 2."""

    exit_code = 2


class UsageError(UserError):
    """A bad command-line argument."""


class LocatedError(UserError):
    """Bad input in a file: carries file, line and field."""

    def __init__(
        self, message: str, *, file: str | None = None, line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.file, self.line, self.field = file, line, field
        super().__init__(message, where=_location(file, line, field))


class ConfigError(LocatedError):
    """A bad rig configuration file."""


class FormatError(LocatedError):
    """A data file that does not follow its format (design section 4)."""


class DeviceError(RigError):
    """A device failed: carries the device (URL or servo id) and the register involved."""

    def __init__(
        self, message: str, *, device: str | None = None, register: str | None = None,
    ) -> None:
        self.device, self.register = device, register
        where = device
        if register:
            where = f"{device} register {register}" if device else f"register {register}"
        super().__init__(message, where=where)


class DeviceTimeout(DeviceError):
    """A device did not answer in time (after any retries)."""


class DeviceCommError(DeviceError):
    """Corrupt communication: CRC errors, malformed packets, a port that vanished."""


class HardwareFault(DeviceError):
    """A device reports a hardware fault (e.g. a servo's hardware-error status bits)."""

    def __init__(
        self, message: str, *, device: str | None = None, register: str | None = None,
        faults: tuple[str, ...] = (),
    ) -> None:
        self.faults = faults
        super().__init__(message, device=device, register=register)


class DeviceNotFound(DeviceError):
    """No device at the given URL (unplugged camera, missing serial port)."""


class LimitError(UserError):
    """A command outside a device's limits, refused before anything was written."""

    def __init__(
        self, message: str, *, device: str | None = None, register: str | None = None,
    ) -> None:
        self.device, self.register = device, register
        super().__init__(message, where=device)


class CalibrationError(RigError):
    """A calibration could not be solved (too few views, degenerate geometry)."""


class SolverError(RigError):
    """A numerical solver failed or gave an unusable answer."""


def _location(file: str | None, line: int | None, field: str | None) -> str | None:
    parts = []
    if file:
        parts.append(f"{file}:{line}" if line else file)
    if field:
        parts.append(field)
    return ": ".join(parts) or None
