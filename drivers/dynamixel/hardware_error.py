"""Decoding of the Hardware Error Status register (70) and of the status packet's error field.

Hardware Error Status bits (e-manual, X series): 0 input voltage, 2 overheating, 3 motor
encoder, 4 electrical shock, 5 overload. Bit 7 (0x80) of a status packet's error field is the
alert flag: "this servo has a hardware error, read register 70".
"""

from __future__ import annotations

__all__ = ["ALERT_BIT", "HW_ERROR_BITS", "STATUS_ERRORS", "decode_hardware_error",
           "encode_hardware_error", "status_error_text"]

HW_ERROR_BITS: dict[int, str] = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}

ALERT_BIT = 0x80

# The status packet's error number (bits 0-6), Protocol 2.0.
STATUS_ERRORS: dict[int, str] = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}


def decode_hardware_error(value: int) -> tuple[str, ...]:
    """Names of the set bits, lowest bit first; unknown bits as ``bit N``."""
    names = []
    for bit in range(8):
        if value & (1 << bit):
            names.append(HW_ERROR_BITS.get(bit, f"bit {bit}"))
    return tuple(names)


def encode_hardware_error(names: str | list[str] | tuple[str, ...]) -> int:
    """The register value for fault names (``"overload"``, ``"electrical shock"``)."""
    if isinstance(names, str):
        names = [names]
    by_name = {v.replace(" ", "_"): k for k, v in HW_ERROR_BITS.items()}
    value = 0
    for n in names:
        key = n.strip().lower().replace(" ", "_").replace("-", "_")
        if key not in by_name:
            raise KeyError(f"unknown hardware error {n!r}; known: "
                           f"{', '.join(sorted(by_name))}")
        value |= 1 << by_name[key]
    return value


def status_error_text(error: int) -> str:
    """Human text of a status packet's error byte (0 -> "")."""
    parts = []
    number = error & 0x7F
    if number:
        parts.append(STATUS_ERRORS.get(number, f"error {number}"))
    if error & ALERT_BIT:
        parts.append("hardware error alert")
    return ", ".join(parts)
