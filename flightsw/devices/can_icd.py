"""The shipped ICD's frame codec as module attributes, made on first access (PEP 562).

``CODEC`` (the `FrameCodec` of ``configs/pitch_axis.dbc``, `icd_codec`),
``FIN_ENCODING_LIMIT_RAD``, ``FIN_QUANTUM_RAD`` and the functions
``encode_gyro_pitch_rate`` ... ``decode_node_status`` (that codec's bound
methods): importing this module parses nothing; the first of them loads the DBC.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from flightsw.devices.can_codec import FrameCodec, icd_codec

__all__ = ["CODEC", "FIN_ENCODING_LIMIT_RAD", "FIN_QUANTUM_RAD", "encode_gyro_pitch_rate",
           "decode_gyro_pitch_rate", "encode_fin_cmd", "encode_fin_pos", "decode_fin_frame",
           "encode_node_status", "decode_node_status"]

#: Module attributes made from `icd_codec` on first access: name -> what of the codec it is.
_FROM_ICD_CODEC: dict[str, Callable[[FrameCodec], Any]] = {
    "CODEC": lambda codec: codec,
    "FIN_ENCODING_LIMIT_RAD": lambda codec: codec.fin_encoding_limit_rad,
    "FIN_QUANTUM_RAD": lambda codec: codec.fin_quantum_rad,
    "encode_gyro_pitch_rate": lambda codec: codec.encode_gyro_pitch_rate,
    "decode_gyro_pitch_rate": lambda codec: codec.decode_gyro_pitch_rate,
    "encode_fin_cmd": lambda codec: codec.encode_fin_cmd,
    "encode_fin_pos": lambda codec: codec.encode_fin_pos,
    "decode_fin_frame": lambda codec: codec.decode_fin_frame,
    "encode_node_status": lambda codec: codec.encode_node_status,
    "decode_node_status": lambda codec: codec.decode_node_status,
}

if TYPE_CHECKING:  # declared for the type checker; made by __getattr__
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
    value = _FROM_ICD_CODEC[name](icd_codec())
    globals()[name] = value  # from now on a plain module attribute
    return value
