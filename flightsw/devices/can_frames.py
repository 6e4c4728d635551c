"""CAN frame codec of the pitch-axis ICD: typed values <-> 8-byte frames.

The DBC file ``configs/pitch_axis.dbc`` is the definition of every frame
(icd.md, "CAN bus"). It is loaded once with cantools; the signal layout
(start bit, length, signedness, scale, offset, range) of each message is then
compiled into shift/mask tuples so that the per-cycle path is plain integer
and float arithmetic with no dictionaries. The tests check this fast path
against cantools' own ``encode_message``/``decode_message`` on random frames.
(tools/bench_can.py: encode + CRC about 1-2 us against 7 us through cantools,
which also builds a dict per frame; the margin is for slower flight computers.)

Every frame ends with a CRC-8/SAE-J1850 in byte 7 over the 11-bit identifier
as two bytes little-endian followed by data bytes 0..6.

- ``encode_*`` refuse values they cannot represent (NaN, inf, out of range)
  with ``ValueError``; nothing is clamped. The caller decides what to send
  instead (the fin driver sends neutral).
- ``decode_*`` unpack a frame without integrity checks.
- `FrameReceiver` is the checked receive path: it drops frames with a wrong
  length, a wrong CRC, a counter that did not advance, a value out of range or
  an unknown identifier, counts each kind, and counts sequence gaps.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable, Sequence
from enum import IntEnum
from pathlib import Path
from typing import NamedTuple, cast

import cantools

__all__ = [
    "DBC_PATH",
    "FRAME_LENGTH_BYTES",
    "GYRO_PITCH_RATE_ID",
    "FIN_CMD_ID",
    "FIN_POS_ID",
    "NODE_STATUS_BASE_ID",
    "DEFAULT_MAX_PITCH_RATE_RAD_S",
    "FIN_ENCODING_LIMIT_RAD",
    "FIN_QUANTUM_RAD",
    "REJECTION_KINDS",
    "NodeId",
    "NodeState",
    "GyroSample",
    "FinFrame",
    "NodeStatus",
    "crc8_sae_j1850",
    "frame_crc",
    "node_status_id",
    "FrameCodec",
    "load_codec",
    "CODEC",
    "encode_gyro_pitch_rate",
    "decode_gyro_pitch_rate",
    "encode_fin_cmd",
    "encode_fin_pos",
    "decode_fin_frame",
    "encode_node_status",
    "decode_node_status",
    "FrameReceiver",
]

#: The machine-readable ICD; configs/ sits next to the flightsw package.
DBC_PATH = Path(__file__).resolve().parents[2] / "configs" / "pitch_axis.dbc"

FRAME_LENGTH_BYTES = 8  # icd.md: classic CAN, 8 data bytes
GYRO_PITCH_RATE_ID = 0x100
FIN_CMD_ID = 0x101
FIN_POS_ID = 0x102
NODE_STATUS_BASE_ID = 0x700  # icd.md: NODE_STATUS id = 0x700 + node

#: Receiver plausibility limit on |pitch rate|. NOT IN PAPER: the airframe's
#: pitch rates stay well below 5 rad/s; 20 rad/s rejects only garbage.
DEFAULT_MAX_PITCH_RATE_RAD_S = 20.0

#: Kinds of rejected frames, in the order `FrameReceiver.counters` lists them.
REJECTION_KINDS = ("length", "crc", "stale_counter", "range", "unknown_id")

#: Frames whose seq echoes another frame's instead of counting on its own:
#: FIN_CMD carries the seq of the gyro sample it was computed from, FIN_POS the
#: seq of the last FIN_CMD applied (icd.md). The ICD's "drop a frame whose
#: counter did not advance" cannot apply to them: every cycle without a new
#: sample (failsafe, watchdog, shutdown) repeats the seq, and the servos would
#: drop exactly the neutral commands that must reach them. So the alive-counter
#: check covers GYRO_PITCH_RATE and NODE_STATUS only (README, "ICD notes").
ECHO_SEQ_IDS = frozenset((FIN_CMD_ID, FIN_POS_ID))


class NodeId(IntEnum):
    """Node numbers of icd.md."""

    FCC = 1
    GYRO = 2
    FIN_SERVOS = 3


class NodeState(IntEnum):
    """NODE_STATUS.state values of icd.md."""

    BOOT = 0
    OPERATIONAL = 1
    DEGRADED = 2
    FAULT = 3


class GyroSample(NamedTuple):
    """One GYRO_PITCH_RATE frame."""

    pitch_rate_rad_s: float
    seq: int
    valid: bool
    sensor_fault: bool
    over_range: bool


class FinFrame(NamedTuple):
    """One FIN_CMD or FIN_POS frame; fins in DBC order fin1..fin4."""

    fins_rad: tuple[float, float, float, float]
    seq: int


class NodeStatus(NamedTuple):
    """One NODE_STATUS frame."""

    node: NodeId | int      # a NodeId when decoded; the HIL link fills in plain ints
    uptime_s: int
    state: NodeState | int  # likewise
    seq: int


# --- CRC-8/SAE-J1850 -------------------------------------------------------
# Parameters from icd.md (= the reveng catalogue entry CRC-8/SAE-J1850).
_CRC_POLY = 0x1D
_CRC_INIT = 0xFF
_CRC_XOROUT = 0xFF


def _crc_table(poly: int) -> tuple[int, ...]:
    """CRC of every single byte, MSB first (not reflected)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table(_CRC_POLY)


def crc8_sae_j1850(data: bytes | bytearray | Iterable[int]) -> int:
    """CRC-8/SAE-J1850 of ``data``.

    Parameters
    ----------
    data : bytes-like or iterable of int 0..255

    Returns
    -------
    int
        The CRC, 0..255. ``crc8_sae_j1850(b"123456789") == 0x4B``.
    """
    table = _CRC_TABLE
    crc = _CRC_INIT
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ _CRC_XOROUT


def _crc_seed(arbitration_id: int) -> int:
    """Internal CRC register after the two identifier bytes (before xorout)."""
    crc = _CRC_TABLE[_CRC_INIT ^ (arbitration_id & 0xFF)]
    return _CRC_TABLE[crc ^ (arbitration_id >> 8)]


def frame_crc(arbitration_id: int, data: bytes | bytearray) -> int:
    """The ICD frame CRC: over the 11-bit id (2 bytes LE) and data bytes 0..6.

    Parameters
    ----------
    arbitration_id : int
        11-bit CAN identifier.
    data : bytes-like
        At least 7 bytes; bytes from index 7 on are ignored.

    Returns
    -------
    int
        The value byte 7 of the frame must hold.
    """
    if not 0 <= arbitration_id <= 0x7FF:
        raise ValueError(f"arbitration_id {arbitration_id:#x} is not an 11-bit identifier")
    if len(data) < 7:
        raise ValueError(f"frame CRC needs data bytes 0..6, got {len(data)} bytes")
    table = _CRC_TABLE
    crc = _crc_seed(arbitration_id)
    for i in range(7):
        crc = table[crc ^ data[i]]
    return crc ^ _CRC_XOROUT


def node_status_id(node: int) -> int:
    """CAN identifier of NODE_STATUS for ``node`` (icd.md: 0x700 + node)."""
    try:
        return NODE_STATUS_BASE_ID + NodeId(node)
    except ValueError:
        raise ValueError(
            f"node {node!r} is not an ICD node; nodes are "
            + ", ".join(f"{n.name} {n.value}" for n in NodeId)
        ) from None


# --- layout compiled from the DBC -------------------------------------------
class _Field(NamedTuple):
    """One DBC signal as shift/mask arithmetic (Intel byte order)."""

    name: str
    start_bit: int
    mask: int
    sign_bit: int  # 0 for unsigned signals
    scale: float
    offset: float
    minimum: float
    maximum: float


def _compile_field(message, name: str) -> _Field:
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
    return _Field(
        name=name,
        start_bit=signal.start,
        mask=(1 << length) - 1,
        sign_bit=(1 << (length - 1)) if signal.is_signed else 0,
        scale=signal.scale,
        offset=signal.offset,
        minimum=minimum,
        maximum=maximum,
    )


class _Layout(NamedTuple):
    frame_id: int
    name: str
    crc_seed: int
    fields: dict[str, _Field]


def _compile_message(db, frame_id: int, expected_name: str, signal_names: Sequence[str]) -> _Layout:
    try:
        message = db.get_message_by_frame_id(frame_id)
    except KeyError:
        raise ValueError(f"DBC has no message with id {frame_id:#x} ({expected_name})") from None
    if message.name != expected_name or message.length != FRAME_LENGTH_BYTES:
        raise ValueError(
            f"DBC message {frame_id:#x} is {message.name} with {message.length} bytes; "
            f"the ICD needs {expected_name} with {FRAME_LENGTH_BYTES} bytes"
        )
    fields = {name: _compile_field(message, name) for name in signal_names}
    crc = fields["crc"]
    if crc.start_bit != 56 or crc.mask != 0xFF:
        raise ValueError(f"DBC {message.name}.crc must be bits 56..63 (byte 7)")
    return _Layout(frame_id, message.name, _crc_seed(frame_id), fields)


def _raw(field: _Field, value: float, what: str) -> int:
    """Scaled value -> two's complement raw, exactly as cantools rounds it."""
    # The chained comparison is False for NaN, so NaN and inf are refused here.
    if not field.minimum <= value <= field.maximum:
        raise ValueError(
            f"{what} = {value!r} is outside [{field.minimum}, {field.maximum}] "
            "or not finite; refused (nothing is clamped)"
        )
    return round((value - field.offset) / field.scale) & field.mask


def _unsigned(u: int, field: _Field) -> int:
    return (u >> field.start_bit) & field.mask


def _raw_limit(limit: float, field: _Field) -> int:
    """Largest |raw| whose value is within ``limit`` (offset-free fields).

    Limits are compared in raw units: 600 * 1e-4 is 0.06000000000000001, so a
    float comparison would drop a frame carrying exactly the limit.
    """
    return math.floor(limit / field.scale + 1e-6)


def _seq_raw(seq: int) -> int:
    seq = operator.index(seq)
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"seq = {seq} is not a uint8 counter (0..255)")
    return seq


_FIN_NAMES = ("fin1", "fin2", "fin3", "fin4")
_BYTE = tuple(bytes((i,)) for i in range(256))


class FrameCodec:
    """Encoder/decoder of the four ICD messages, compiled from a DBC.

    Parameters
    ----------
    database : cantools.database.can.Database
        The loaded DBC; it stays the definition (``self.database``).
    """

    def __init__(self, database) -> None:
        self.database = database
        self._gyro = _compile_message(
            database,
            GYRO_PITCH_RATE_ID,
            "GYRO_PITCH_RATE",
            ("pitch_rate", "seq", "status_valid", "status_sensor_fault", "status_over_range", "crc"),
        )
        fin_signals = (*_FIN_NAMES, "seq", "crc")
        self._fin_cmd = _compile_message(database, FIN_CMD_ID, "FIN_CMD", fin_signals)
        self._fin_pos = _compile_message(database, FIN_POS_ID, "FIN_POS", fin_signals)
        self._node_status = {
            node_status_id(node): _compile_message(
                database, node_status_id(node), f"NODE_STATUS_{node.name}", ("uptime", "state", "seq", "crc")
            )
            for node in NodeId
        }
        g = self._gyro.fields
        self._g_rate = g["pitch_rate"]
        self._g_seq = g["seq"].start_bit
        self._g_valid = g["status_valid"].start_bit
        self._g_fault = g["status_sensor_fault"].start_bit
        self._g_over = g["status_over_range"].start_bit
        f = self._fin_cmd.fields
        if self._fin_pos.fields != f:
            raise ValueError("DBC FIN_POS must have the same layout as FIN_CMD (icd.md)")
        self._fins = tuple(f[name] for name in _FIN_NAMES)
        self._fin_seq = f["seq"].start_bit
        fin1 = self._fins[0]
        if fin1.minimum != -fin1.maximum or any(
            (fld.mask, fld.scale, fld.minimum, fld.maximum) != (fin1.mask, fin1.scale, fin1.minimum, fin1.maximum)
            for fld in self._fins
        ):
            raise ValueError("DBC fin1..fin4 must share one length, scale and symmetric range")
        # The four fins share one layout, so decoding needs only their shifts.
        self._fin_shifts = tuple(fld.start_bit for fld in self._fins)
        self._fin_mask = fin1.mask
        self._fin_sign = fin1.sign_bit
        self._fin_wrap = fin1.mask + 1
        self._fin_scale = fin1.scale
        self._fin_offset = fin1.offset
        #: Largest |fin| the frame can carry, from the DBC range (0.2047 rad).
        self.fin_encoding_limit_rad = self._fins[0].maximum
        #: Resolution of a fin value, the DBC scale (1e-4 rad).
        self.fin_quantum_rad = self._fins[0].scale
        n = next(iter(self._node_status.values())).fields
        if any(layout.fields != n for layout in self._node_status.values()):
            raise ValueError("DBC NODE_STATUS_* messages must share one layout")
        self._n_uptime = n["uptime"]
        self._n_state = n["state"]
        self._n_seq = n["seq"].start_bit

    # -- helpers -------------------------------------------------------------
    @staticmethod
    def _finish(seed: int, u: int) -> bytes:
        """Data bytes 0..6 from ``u`` plus the CRC in byte 7."""
        head = u.to_bytes(7, "little")
        table = _CRC_TABLE
        crc = seed
        for byte in head:
            crc = table[crc ^ byte]
        return head + _BYTE[crc ^ _CRC_XOROUT]

    @staticmethod
    def _check_length(data: bytes | bytearray, name: str) -> None:
        if len(data) != FRAME_LENGTH_BYTES:
            raise ValueError(f"{name} frame must have {FRAME_LENGTH_BYTES} bytes, got {len(data)}")

    # -- GYRO_PITCH_RATE -----------------------------------------------------
    def encode_gyro_pitch_rate(
        self,
        pitch_rate_rad_s: float,
        seq: int,
        *,
        valid: bool = True,
        sensor_fault: bool = False,
        over_range: bool = False,
    ) -> bytes:
        """Encode GYRO_PITCH_RATE (id 0x100).

        Parameters
        ----------
        pitch_rate_rad_s : float
            Pitch rate, rad/s; quantised to the DBC scale (1e-6 rad/s).
        seq : int
            Sample counter 0..255.
        valid, sensor_fault, over_range : bool
            Status bits 0, 1, 2.

        Returns
        -------
        bytes
            The 8 data bytes, CRC in byte 7.

        Raises
        ------
        ValueError
            NaN, inf or a rate outside the int32 signal range; seq not 0..255.
        """
        rate = self._g_rate
        u = (
            (_raw(rate, pitch_rate_rad_s, "pitch_rate_rad_s") << rate.start_bit)
            | (_seq_raw(seq) << self._g_seq)
            | ((1 if valid else 0) << self._g_valid)
            | ((1 if sensor_fault else 0) << self._g_fault)
            | ((1 if over_range else 0) << self._g_over)
        )
        return self._finish(self._gyro.crc_seed, u)

    def _decode_gyro_u(self, u: int, raw_limit: int) -> GyroSample | None:
        """Sample from the frame as an int; None when |raw rate| > raw_limit."""
        rate = self._g_rate
        raw = (u >> rate.start_bit) & rate.mask
        if raw & rate.sign_bit:
            raw -= rate.mask + 1
        if raw > raw_limit or raw < -raw_limit:
            return None
        return GyroSample(
            raw * rate.scale + rate.offset,
            (u >> self._g_seq) & 0xFF,
            bool((u >> self._g_valid) & 1),
            bool((u >> self._g_fault) & 1),
            bool((u >> self._g_over) & 1),
        )

    def decode_gyro_pitch_rate(self, data: bytes | bytearray) -> GyroSample:
        """Unpack GYRO_PITCH_RATE without integrity checks (see `FrameReceiver`)."""
        self._check_length(data, "GYRO_PITCH_RATE")
        # raw_limit = the field mask: no raw value is beyond it, so never None
        return cast(GyroSample, self._decode_gyro_u(int.from_bytes(data, "little"), self._g_rate.mask))

    # -- FIN_CMD / FIN_POS ---------------------------------------------------
    def _encode_fins(self, layout: _Layout, fins_rad: Sequence[float], seq: int, fin_limit_rad: float | None) -> bytes:
        if len(fins_rad) != 4:
            raise ValueError(f"{layout.name} needs 4 fin values (fin1..fin4), got {len(fins_rad)}")
        if fin_limit_rad is not None:
            if not 0.0 <= fin_limit_rad <= self.fin_encoding_limit_rad:
                raise ValueError(
                    f"fin_limit_rad = {fin_limit_rad!r} must be within [0, {self.fin_encoding_limit_rad}]"
                )
            for i, value in enumerate(fins_rad):
                if not -fin_limit_rad <= value <= fin_limit_rad:
                    raise ValueError(
                        f"{layout.name} fin{i + 1} = {value!r} rad is beyond the limit "
                        f"±{fin_limit_rad} rad or not finite; refused (send neutral instead)"
                    )
        f1, f2, f3, f4 = self._fins
        u = (
            (_raw(f1, fins_rad[0], f"{layout.name} fin1 [rad]") << f1.start_bit)
            | (_raw(f2, fins_rad[1], f"{layout.name} fin2 [rad]") << f2.start_bit)
            | (_raw(f3, fins_rad[2], f"{layout.name} fin3 [rad]") << f3.start_bit)
            | (_raw(f4, fins_rad[3], f"{layout.name} fin4 [rad]") << f4.start_bit)
            | (_seq_raw(seq) << self._fin_seq)
        )
        return self._finish(layout.crc_seed, u)

    def encode_fin_cmd(self, fins_rad: Sequence[float], seq: int, *, fin_limit_rad: float | None = None) -> bytes:
        """Encode FIN_CMD (id 0x101).

        Parameters
        ----------
        fins_rad : sequence of 4 float
            fin1..fin4 deflections, rad (numbering and sign in the DBC
            comment); rounded to the 1e-4 rad quantum.
        seq : int
            seq of the GYRO_PITCH_RATE sample the command was computed from.
        fin_limit_rad : float, optional
            Refuse any |fin| above this; default the encoding range ±0.2047 rad.

        Raises
        ------
        ValueError
            NaN, inf or a fin beyond the limit (nothing is clamped), or a bad seq.
        """
        return self._encode_fins(self._fin_cmd, fins_rad, seq, fin_limit_rad)

    def encode_fin_pos(self, fins_rad: Sequence[float], seq: int, *, fin_limit_rad: float | None = None) -> bytes:
        """Encode FIN_POS (id 0x102); same rules as `encode_fin_cmd`.

        ``seq`` is the seq of the last FIN_CMD applied.
        """
        return self._encode_fins(self._fin_pos, fins_rad, seq, fin_limit_rad)

    def _decode_fins_u(self, u: int, raw_limit: int) -> FinFrame | None:
        """Fins from the frame as an int; None when any |raw fin| > raw_limit."""
        mask = self._fin_mask
        sign = self._fin_sign
        wrap = self._fin_wrap
        scale = self._fin_scale
        offset = self._fin_offset
        fins = []
        for shift in self._fin_shifts:
            raw = (u >> shift) & mask
            if raw & sign:
                raw -= wrap
            if raw > raw_limit or raw < -raw_limit:
                return None
            fins.append(raw * scale + offset)
        # four fin shifts, so four values; no cast on this per-frame path
        return FinFrame(tuple(fins), (u >> self._fin_seq) & 0xFF)  # type: ignore[arg-type]

    def decode_fin_frame(self, data: bytes | bytearray) -> FinFrame:
        """Unpack FIN_CMD or FIN_POS without integrity checks (see `FrameReceiver`)."""
        self._check_length(data, "FIN_CMD/FIN_POS")
        # raw_limit = the field mask: no raw value is beyond it, so never None
        return cast(FinFrame, self._decode_fins_u(int.from_bytes(data, "little"), self._fin_mask))

    # -- NODE_STATUS -----------------------------------------------------------
    def encode_node_status(self, node: int, uptime_s: int, state: int, seq: int) -> bytes:
        """Encode NODE_STATUS of ``node`` (id ``node_status_id(node)``).

        Parameters
        ----------
        node : int
            `NodeId` (1 FCC, 2 gyro, 3 fin servos).
        uptime_s : int
            Whole seconds since boot (pass ``int(elapsed_s)``), 0..2**32-1.
        state : int
            `NodeState` 0..3.
        seq : int
            Frame counter 0..255.
        """
        layout = self._node_status[node_status_id(node)]
        uptime_s = operator.index(uptime_s)
        state = NodeState(state)  # ValueError names the bad state
        u = (
            (_raw(self._n_uptime, uptime_s, "uptime_s") << self._n_uptime.start_bit)
            | (_raw(self._n_state, state, "state") << self._n_state.start_bit)
            | (_seq_raw(seq) << self._n_seq)
        )
        return self._finish(layout.crc_seed, u)

    def decode_node_status(self, arbitration_id: int, data: bytes | bytearray) -> NodeStatus:
        """Unpack NODE_STATUS without integrity checks (see `FrameReceiver`).

        Raises
        ------
        ValueError
            Not a NODE_STATUS id, wrong length, or a state outside `NodeState`.
        """
        if arbitration_id not in self._node_status:
            raise ValueError(f"{arbitration_id:#x} is not a NODE_STATUS identifier")
        self._check_length(data, "NODE_STATUS")
        u = int.from_bytes(data, "little")
        status = self._decode_node_u(arbitration_id, u)
        if status is None:
            raise ValueError(f"NODE_STATUS state {_unsigned(u, self._n_state)} is not a NodeState (0..3)")
        return status

    def _decode_node_u(self, arbitration_id: int, u: int) -> NodeStatus | None:
        state = _unsigned(u, self._n_state)
        if state > NodeState.FAULT:
            return None
        return NodeStatus(
            NodeId(arbitration_id - NODE_STATUS_BASE_ID),
            _unsigned(u, self._n_uptime),
            NodeState(state),
            (u >> self._n_seq) & 0xFF,
        )


def load_codec(dbc_path: str | Path = DBC_PATH) -> FrameCodec:
    """Load a DBC with cantools and compile a `FrameCodec` (startup only)."""
    path = Path(dbc_path)
    if not path.is_file():
        raise FileNotFoundError(f"DBC file {path} not found (the ICD's CAN definition)")
    return FrameCodec(cantools.database.load_file(str(path)))


#: The codec of configs/pitch_axis.dbc, loaded once at import.
CODEC = load_codec()
FIN_ENCODING_LIMIT_RAD = CODEC.fin_encoding_limit_rad
FIN_QUANTUM_RAD = CODEC.fin_quantum_rad

encode_gyro_pitch_rate = CODEC.encode_gyro_pitch_rate
decode_gyro_pitch_rate = CODEC.decode_gyro_pitch_rate
encode_fin_cmd = CODEC.encode_fin_cmd
encode_fin_pos = CODEC.encode_fin_pos
decode_fin_frame = CODEC.decode_fin_frame
encode_node_status = CODEC.encode_node_status
decode_node_status = CODEC.decode_node_status


class FrameReceiver:
    """Checked receive path for a set of message ids; counts what it drops.

    For each frame, in order: unknown id -> ``unknown_id``; dlc != 8 ->
    ``length``; CRC mismatch -> ``crc``; seq equal to the last accepted seq of
    that id -> ``stale_counter`` (alive counters only: not FIN_CMD and FIN_POS,
    whose seq is an echo, see `ECHO_SEQ_IDS`); value out of range -> ``range``.
    An accepted alive-counter frame whose seq is not last + 1 (mod 256) also
    counts a ``seq_gap`` and adds the number of frames skipped to
    ``frames_lost``. Only accepted frames
    update the last seq, so a dropped frame shows up as a gap afterwards.
    Limits are inclusive and compared on the raw integers, so a frame carrying
    exactly the limit passes.

    Parameters
    ----------
    message_ids : iterable of int
        Identifiers this receiver handles (GYRO_PITCH_RATE_ID, FIN_CMD_ID,
        FIN_POS_ID, node_status_id(node)); every other id is ``unknown_id``.
    max_pitch_rate_rad_s : float
        Largest plausible |pitch rate|; default 20 rad/s.
    fin_limit_rad : float
        Largest plausible |fin| in FIN_CMD/FIN_POS; default the encoding
        range 0.2047 rad (only raw -2048 = -0.2048 rad exceeds it).
    codec : FrameCodec
        Layout to decode with; default the project DBC.
    """

    def __init__(
        self,
        message_ids: Iterable[int],
        *,
        max_pitch_rate_rad_s: float = DEFAULT_MAX_PITCH_RATE_RAD_S,
        fin_limit_rad: float | None = None,
        codec: FrameCodec = CODEC,
    ) -> None:
        if not (max_pitch_rate_rad_s > 0.0 and math.isfinite(max_pitch_rate_rad_s)):
            raise ValueError(f"max_pitch_rate_rad_s = {max_pitch_rate_rad_s!r} must be finite and > 0")
        if fin_limit_rad is None:
            fin_limit_rad = codec.fin_encoding_limit_rad
        if not (fin_limit_rad > 0.0 and math.isfinite(fin_limit_rad)):
            raise ValueError(f"fin_limit_rad = {fin_limit_rad!r} must be finite and > 0")
        self.max_pitch_rate_rad_s = float(max_pitch_rate_rad_s)
        self.fin_limit_rad = float(fin_limit_rad)
        self._codec = codec
        self._rate_raw_limit = _raw_limit(self.max_pitch_rate_rad_s, codec._g_rate)
        self._fin_raw_limit = _raw_limit(self.fin_limit_rad, codec._fins[0])
        decoders: dict[int, tuple[int, int, Callable[[int, int], GyroSample | FinFrame | NodeStatus | None]]] = {
            GYRO_PITCH_RATE_ID: (codec._gyro.crc_seed, codec._g_seq, self._checked_gyro),
            FIN_CMD_ID: (codec._fin_cmd.crc_seed, codec._fin_seq, self._checked_fins),
            FIN_POS_ID: (codec._fin_pos.crc_seed, codec._fin_seq, self._checked_fins),
        }
        for frame_id, layout in codec._node_status.items():
            decoders[frame_id] = (layout.crc_seed, codec._n_seq, self._checked_node)
        self._routes = {}
        for frame_id in message_ids:
            if frame_id not in decoders:
                raise ValueError(
                    f"message id {frame_id!r} is not in the ICD; known: "
                    + ", ".join(f"{i:#x}" for i in decoders)
                )
            self._routes[frame_id] = decoders[frame_id]
        self._last_seq: dict[int, int] = {}
        self._counts = dict.fromkeys(("accepted", *REJECTION_KINDS, "seq_gap", "frames_lost"), 0)

    def _checked_gyro(self, frame_id: int, u: int) -> GyroSample | None:
        return self._codec._decode_gyro_u(u, self._rate_raw_limit)

    def _checked_fins(self, frame_id: int, u: int) -> FinFrame | None:
        return self._codec._decode_fins_u(u, self._fin_raw_limit)

    def _checked_node(self, frame_id: int, u: int) -> NodeStatus | None:
        return self._codec._decode_node_u(frame_id, u)

    def accept(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> GyroSample | FinFrame | NodeStatus | None:
        """Check one received frame.

        Parameters
        ----------
        arbitration_id : int
        data : bytes-like
            The frame's data bytes (``len(data)`` is the dlc).
        is_extended_id : bool
            29-bit frames are never ICD frames (``unknown_id``).

        Returns
        -------
        GyroSample, FinFrame, NodeStatus or None
            The typed value, or None when the frame was dropped (and counted).
        """
        counts = self._counts
        route = None if is_extended_id else self._routes.get(arbitration_id)
        if route is None:
            counts["unknown_id"] += 1
            return None
        if len(data) != FRAME_LENGTH_BYTES:
            counts["length"] += 1
            return None
        crc_seed, seq_bit, checked = route
        table = _CRC_TABLE
        crc = crc_seed
        for i in range(7):
            crc = table[crc ^ data[i]]
        if crc ^ _CRC_XOROUT != data[7]:
            counts["crc"] += 1
            return None
        u = int.from_bytes(data, "little")
        seq = (u >> seq_bit) & 0xFF
        last = self._last_seq.get(arbitration_id)
        alive = arbitration_id not in ECHO_SEQ_IDS
        if seq == last and alive:
            counts["stale_counter"] += 1
            return None
        value = checked(arbitration_id, u)
        if value is None:
            counts["range"] += 1
            return None
        if alive and last is not None and seq != (last + 1) & 0xFF:
            counts["seq_gap"] += 1
            counts["frames_lost"] += (seq - last - 1) & 0xFF
        self._last_seq[arbitration_id] = seq
        counts["accepted"] += 1
        return value

    def counters(self) -> dict[str, int]:
        """Copy of the counters: accepted, each rejection kind, seq_gap, frames_lost."""
        return dict(self._counts)

    def last_seq(self, arbitration_id: int) -> int | None:
        """seq of the last accepted frame of ``arbitration_id`` (None before the first)."""
        return self._last_seq.get(arbitration_id)
