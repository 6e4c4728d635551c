"""MAVLink messages the link sends that pymavlink's common dialect lacks.

PROTOCOL_VERSION (300) is in no dialect of the pymavlink installed (2.4.50;
MAVLink is deprecating it, but QGroundControl still asks for it on connect);
AVAILABLE_MODES (435) and CURRENT_MODE (436), the standard-modes
microservice, are only in its ``development`` dialect, a module as large as
``common`` that the flight process need not import. Each class here has what
`flightsw.ground.framing.TelemetryFramer` needs of a pymavlink message class
(``id``, ``crc_extra``, ``unpacker``, ``msgname``), the CRC extra computed by
mavgen's rule (`crc_extra`); tests/test_ground_clients.py checks the two
modes messages against the ``development`` dialect's classes.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

#: Size in bytes of each MAVLink base type (wire order: largest first).
_SIZES = {"uint64_t": 8, "int64_t": 8, "double": 8, "uint32_t": 4, "int32_t": 4, "float": 4,
          "uint16_t": 2, "int16_t": 2, "uint8_t": 1, "int8_t": 1, "char": 1}
_FORMATS = {"uint64_t": "Q", "int64_t": "q", "double": "d", "uint32_t": "I", "int32_t": "i",
            "float": "f", "uint16_t": "H", "int16_t": "h", "uint8_t": "B", "int8_t": "b"}


def crc_extra(name: str, fields: tuple[tuple[str, str, int], ...]) -> int:
    """A message's CRC extra by mavgen's rule, from its base fields in XML order.

    Parameters
    ----------
    name : str
        The message name (``"PROTOCOL_VERSION"``).
    fields : tuple of (str, str, int)
        ``(type, name, array length or 0)`` per field, as in the XML.

    Returns
    -------
    int
        The CRC extra byte.
    """
    crc = mavlink.x25crc((name + " ").encode())
    for ftype, fname, length in _wire_order(fields):
        crc.accumulate((ftype + " ").encode())
        crc.accumulate((fname + " ").encode())
        if length:
            crc.accumulate([length])
    return (crc.crc & 0xFF) ^ (crc.crc >> 8)


def _wire_order(fields):
    return sorted(fields, key=lambda f: -_SIZES[f[0]])  # stable: XML order within a size


def _message_class(msg_id: int, name: str, fields: tuple[tuple[str, str, int], ...]) -> Any:
    wire = _wire_order(fields)
    fmt = "<" + "".join((f"{n}s" if t == "char" else f"{n}{_FORMATS[t]}") if n else _FORMATS[t]
                        for t, _, n in wire)
    cls: Any = type(f"MAVLink_{name.lower()}_message", (), {
        "id": msg_id, "msgname": name, "crc_extra": crc_extra(name, fields),
        "unpacker": struct.Struct(fmt), "ordered_fieldnames": [f[1] for f in wire]})
    return cls


#: PROTOCOL_VERSION (300): version, min_version, max_version (100 MAVLink 1, 200 MAVLink 2), hashes.
PROTOCOL_VERSION = _message_class(300, "PROTOCOL_VERSION", (
    ("uint16_t", "version", 0), ("uint16_t", "min_version", 0), ("uint16_t", "max_version", 0),
    ("uint8_t", "spec_version_hash", 8), ("uint8_t", "library_version_hash", 8)))
#: AVAILABLE_MODES (435): one mode of the vehicle's, with its name.
AVAILABLE_MODES = _message_class(435, "AVAILABLE_MODES", (
    ("uint8_t", "number_modes", 0), ("uint8_t", "mode_index", 0), ("uint8_t", "standard_mode", 0),
    ("uint32_t", "custom_mode", 0), ("uint32_t", "properties", 0), ("char", "mode_name", 35)))
#: CURRENT_MODE (436): the mode now, and the one asked for.
CURRENT_MODE = _message_class(436, "CURRENT_MODE", (
    ("uint8_t", "standard_mode", 0), ("uint32_t", "custom_mode", 0),
    ("uint32_t", "intended_custom_mode", 0)))
