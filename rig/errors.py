"""The rig's exception tree (defined in `drivers.errors`, the bottom layer, re-exported here)."""

from drivers.errors import (
    CalibrationError,
    ConfigError,
    DeviceCommError,
    DeviceError,
    DeviceNotFound,
    DeviceTimeout,
    FormatError,
    HardwareFault,
    LimitError,
    RigError,
    SolverError,
    UsageError,
    UserError,
)

__all__ = [
    "CalibrationError",
    "ConfigError",
    "DeviceCommError",
    "DeviceError",
    "DeviceNotFound",
    "DeviceTimeout",
    "FormatError",
    "HardwareFault",
    "LimitError",
    "RigError",
    "SolverError",
    "UsageError",
    "UserError",
]
