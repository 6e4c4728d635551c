"""The DBC's signal layouts compiled into shift/mask arithmetic, for the ICD's frame codec.

A cantools message and its signals (start bit, length, signedness, scale,
offset, range) become plain tuples at start-up, so that
`flightsw.devices.can_codec.FrameCodec`'s per-cycle path is integer and float
arithmetic with no dictionaries; the raw-value helpers here refuse what a
signal cannot represent (nothing is clamped).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import NamedTuple

from flightsw.devices.can_crc import crc_seed

__all__ = ["Field", "Layout", "compile_field", "compile_message", "raw_value", "unsigned_value", "raw_limit",
           "seq_raw"]


class Field(NamedTuple):
    """One DBC signal as shift/mask arithmetic (Intel byte order)."""

    name: str
    start_bit: int
    mask: int
    sign_bit: int  # 0 for unsigned signals
    scale: float
    offset: float
    minimum: float
    maximum: float


def compile_field(message, name: str) -> Field:
    """Compile one signal of a DBC message into shift/mask arithmetic.

    Parameters
    ----------
    message : cantools.database.can.Message
        The message.
    name : str
        The signal's name.

    Returns
    -------
    Field
        Its start bit, mask, sign bit, scale, offset and range.

    Raises
    ------
    ValueError
        No such signal, or one the compiled codec cannot follow (not a little-endian integer, an offset,
        no range).
    """
    try:
        signal = message.get_signal_by_name(name)
    except KeyError:
        raise ValueError(f"DBC message {message.name} has no signal {name!r}") from None
    if signal.byte_order != "little_endian" or signal.is_float or signal.is_multiplexer:
        raise ValueError(
            f"DBC signal {message.name}.{name} must be a little-endian integer "
            "signal for the compiled codec"
        )
    if signal.offset != 0:
        # The ICD has no offsets; range limits are compared in raw units.
        raise ValueError(f"DBC signal {message.name}.{name} has an offset; the ICD signals have none")
    length = signal.length
    minimum = signal.minimum
    maximum = signal.maximum
    if minimum is None or maximum is None:
        raise ValueError(f"DBC signal {message.name}.{name} needs a [min|max] range")
    return Field(
        name=name,
        start_bit=signal.start,
        mask=(1 << length) - 1,
        sign_bit=(1 << (length - 1)) if signal.is_signed else 0,
        scale=signal.scale,
        offset=signal.offset,
        minimum=minimum,
        maximum=maximum,
    )


class Layout(NamedTuple):
    """One ICD message compiled: its identifier, name, CRC seed and fields by signal name."""

    frame_id: int
    name: str
    crc_seed: int
    fields: dict[str, Field]


def compile_message(db, frame_id: int, expected_name: str, signal_names: Sequence[str],
                    length_bytes: int) -> Layout:
    """Compile the DBC message ``frame_id`` and its signals; the CRC must be byte 7.

    Parameters
    ----------
    db : cantools.database.can.Database
        The loaded DBC.
    frame_id : int
        The message's CAN identifier.
    expected_name : str
        Its name in the ICD.
    signal_names : sequence of str
        The signals to compile (``crc`` among them).
    length_bytes : int
        The frame length the ICD requires.

    Returns
    -------
    Layout
        The message's fields and CRC seed.

    Raises
    ------
    ValueError
        The DBC has no such message, or one of another name, length or layout.
    """
    try:
        message = db.get_message_by_frame_id(frame_id)
    except KeyError:
        raise ValueError(f"DBC has no message with id {frame_id:#x} ({expected_name})") from None
    if message.name != expected_name or message.length != length_bytes:
        raise ValueError(
            f"DBC message {frame_id:#x} is {message.name} with {message.length} bytes; "
            f"the ICD needs {expected_name} with {length_bytes} bytes"
        )
    fields = {name: compile_field(message, name) for name in signal_names}
    crc = fields["crc"]
    if crc.start_bit != 56 or crc.mask != 0xFF:
        raise ValueError(f"DBC {message.name}.crc must be bits 56..63 (byte 7)")
    return Layout(frame_id, message.name, crc_seed(frame_id), fields)


def raw_value(field: Field, value: float, what: str) -> int:
    """Scaled value -> two's complement raw, exactly as cantools rounds it.

    Parameters
    ----------
    field : Field
        The signal.
    value : float
        The value, in the signal's unit.
    what : str
        What it is, for the error.

    Returns
    -------
    int
        The raw bits (masked to the signal's length).

    Raises
    ------
    ValueError
        Outside the signal's range, NaN or inf: refused, nothing is clamped.
    """
    # The chained comparison is False for NaN, so NaN and inf are refused here.
    if not field.minimum <= value <= field.maximum:
        raise ValueError(
            f"{what} = {value!r} is outside [{field.minimum}, {field.maximum}] "
            "or not finite; refused (nothing is clamped)"
        )
    return round((value - field.offset) / field.scale) & field.mask


def unsigned_value(u: int, field: Field) -> int:
    """The signal's raw bits in the frame's integer ``u``, unsigned.

    Parameters
    ----------
    u : int
        The frame's data bytes as a little-endian integer.
    field : Field
        The signal.

    Returns
    -------
    int
        Its raw bits.
    """
    return (u >> field.start_bit) & field.mask


def raw_limit(limit: float, field: Field) -> int:
    """Largest |raw| whose value is within ``limit`` (offset-free fields).

    Limits are compared in raw units: 600 * 1e-4 is 0.06000000000000001, so a
    float comparison would drop a frame carrying exactly the limit.

    Parameters
    ----------
    limit : float
        The limit, in the signal's unit.
    field : Field
        The signal.

    Returns
    -------
    int
        The raw limit.
    """
    return math.floor(limit / field.scale + 1e-6)


def seq_raw(seq: int) -> int:
    """A frame's uint8 counter, checked.

    Parameters
    ----------
    seq : int
        The counter.

    Returns
    -------
    int
        ``seq`` itself.

    Raises
    ------
    ValueError
        Not in 0..255.
    """
    seq = operator.index(seq)
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"seq = {seq} is not a uint8 counter (0..255)")
    return seq
