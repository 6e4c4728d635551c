"""The shipped ICD's frame codec as module attributes, made on first access (PEP 562).

``CODEC`` (the `FrameCodec` of ``configs/pitch_axis.dbc``, `icd_codec`),
``FIN_ENCODING_LIMIT_RAD``, ``FIN_QUANTUM_RAD`` and the functions
``encode_gyro_pitch_rate`` ... ``decode_node_status`` (that codec's bound
methods): importing this module parses nothing; the first of them loads the DBC.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from flightsw.devices.can_codec import icd_codec

__all__ = ["CODEC", "FIN_ENCODING_LIMIT_RAD", "FIN_QUANTUM_RAD", "encode_gyro_pitch_rate",
           "decode_gyro_pitch_rate", "encode_fin_cmd", "encode_fin_pos", "decode_fin_frame",
           "encode_node_status", "decode_node_status"]

#: Module attributes made from `icd_codec` on first access: name -> the codec's attribute
#: (None: the codec itself).
_FROM_ICD_CODEC = {
    "CODEC": None,
    "FIN_ENCODING_LIMIT_RAD": "fin_encoding_limit_rad",
    "FIN_QUANTUM_RAD": "fin_quantum_rad",
    "encode_gyro_pitch_rate": "encode_gyro_pitch_rate",
    "decode_gyro_pitch_rate": "decode_gyro_pitch_rate",
    "encode_fin_cmd": "encode_fin_cmd",
    "encode_fin_pos": "encode_fin_pos",
    "decode_fin_frame": "decode_fin_frame",
    "encode_node_status": "encode_node_status",
    "decode_node_status": "decode_node_status",
}

if TYPE_CHECKING:  # declared for the type checker; made by __getattr__
    from collections.abc import Callable

    from flightsw.devices.can_codec import FrameCodec
    from flightsw.devices.link import FinFrame, GyroSample, NodeStatus

    CODEC: FrameCodec
    FIN_ENCODING_LIMIT_RAD: float
    FIN_QUANTUM_RAD: float
    encode_gyro_pitch_rate: Callable[..., bytes]
    decode_gyro_pitch_rate: Callable[[bytes | bytearray], GyroSample]
    encode_fin_cmd: Callable[..., bytes]
    encode_fin_pos: Callable[..., bytes]
    decode_fin_frame: Callable[[bytes | bytearray], FinFrame]
    encode_node_status: Callable[[int, int, int, int], bytes]
    decode_node_status: Callable[[int, bytes | bytearray], NodeStatus]


def __getattr__(name: str) -> Any:
    """``CODEC``, ``FIN_QUANTUM_RAD``, ``encode_fin_cmd``, ...: loads the DBC on the first of them (PEP 562)."""
    if name not in _FROM_ICD_CODEC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    attribute = _FROM_ICD_CODEC[name]
    codec = icd_codec()
    value = codec if attribute is None else getattr(codec, attribute)  # a name of this table: no duck typing
    globals()[name] = value  # from now on a plain module attribute
    return value
