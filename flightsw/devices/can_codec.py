"""CAN frame codec of the pitch-axis ICD: typed values <-> 8-byte frames.

The DBC file ``configs/pitch_axis.dbc`` is the definition of every frame
(icd.md, "CAN bus"). It is loaded with cantools on first use (:func:`icd_codec`),
not at import; the signal layout (start bit, length, signedness, scale,
offset, range) of each message is then compiled into shift/mask tuples so
that the per-cycle path is plain integer and float arithmetic with no
dictionaries. The tests check this fast path against cantools' own
``encode_message``/``decode_message`` on random frames. (tools/bench_can.py:
encode + CRC about 1-2 us against 7 us through cantools, which also builds a
dict per frame; the margin is for slower flight computers.)

Every frame ends with the CRC of :mod:`~flightsw.devices.can_crc` in byte 7.

- ``encode_*`` refuse values they cannot represent (NaN, inf, out of range)
  with ``ValueError``; nothing is clamped. The caller decides what to send
  instead (the fin driver sends neutral).
- ``decode_*`` unpack a frame without integrity checks; the checked receive
  path is :class:`~flightsw.devices.can_receiver.FrameReceiver`.

The signal layouts are compiled by :mod:`~flightsw.devices.can_layout`; the
shipped DBC's codec as module attributes (``CODEC``, ``FIN_QUANTUM_RAD``,
``encode_fin_cmd`` ...) is :mod:`~flightsw.devices.can_icd`.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence
from pathlib import Path
from typing import cast

from flightsw.configs import DBC_FILE
from flightsw.devices.can_crc import CRC_TABLE, CRC_XOROUT
from flightsw.devices.can_layout import Layout, compile_message, raw_limit, raw_value, seq_raw, unsigned_value
from flightsw.devices.link import FinFrame, GyroSample, NodeId, NodeState, NodeStatus

__all__ = [
    "DBC_PATH",
    "FRAME_LENGTH_BYTES",
    "GYRO_PITCH_RATE_ID",
    "FIN_CMD_ID",
    "FIN_POS_ID",
    "NODE_STATUS_BASE_ID",
    "node_status_id",
    "FrameCodec",
    "load_codec",
    "icd_codec",
]

#: The machine-readable ICD, shipped as package data (flightsw.configs).
DBC_PATH = DBC_FILE

FRAME_LENGTH_BYTES = 8  # icd.md: classic CAN, 8 data bytes
GYRO_PITCH_RATE_ID = 0x100
FIN_CMD_ID = 0x101
FIN_POS_ID = 0x102
NODE_STATUS_BASE_ID = 0x700  # icd.md: NODE_STATUS id = 0x700 + node


def node_status_id(node: int) -> int:
    """CAN identifier of NODE_STATUS for ``node`` (icd.md: 0x700 + node).

    Parameters
    ----------
    node : int
        A `NodeId` (1 FCC, 2 gyro, 3 fin servos).

    Returns
    -------
    int
        The 11-bit identifier.

    Raises
    ------
    ValueError
        ``node`` is not an ICD node.
    """
    try:
        return NODE_STATUS_BASE_ID + NodeId(node)
    except ValueError:
        raise ValueError(
            f"node {node!r} is not an ICD node; nodes are "
            + ", ".join(f"{n.name} {n.value}" for n in NodeId)
        ) from None


_FIN_NAMES = ("fin1", "fin2", "fin3", "fin4")
_BYTE = tuple(bytes((i,)) for i in range(256))


class FrameCodec:
    """Encoder/decoder of the four ICD messages, compiled from a DBC.

    Parameters
    ----------
    database : cantools.database.can.Database
        The loaded DBC; it stays the definition (``self.database``).

    Attributes
    ----------
    fin_encoding_limit_rad : float
        Largest |fin| FIN_CMD/FIN_POS can carry, the DBC range (0.2047 rad).
    fin_quantum_rad : float
        Resolution of a fin value, the DBC scale (1e-4 rad).

    Raises
    ------
    ValueError
        The DBC lacks a message or signal of the ICD, or lays one out in a way
        the compiled codec cannot follow.
    """

    def __init__(self, database) -> None:
        self.database = database
        self._gyro = compile_message(
            database,
            GYRO_PITCH_RATE_ID,
            "GYRO_PITCH_RATE",
            ("pitch_rate", "seq", "status_valid", "status_sensor_fault", "status_over_range", "crc"),
            FRAME_LENGTH_BYTES,
        )
        fin_signals = (*_FIN_NAMES, "seq", "crc")
        self._fin_cmd = compile_message(database, FIN_CMD_ID, "FIN_CMD", fin_signals, FRAME_LENGTH_BYTES)
        self._fin_pos = compile_message(database, FIN_POS_ID, "FIN_POS", fin_signals, FRAME_LENGTH_BYTES)
        self._node_status = {
            node_status_id(node): compile_message(
                database, node_status_id(node), f"NODE_STATUS_{node.name}", ("uptime", "state", "seq", "crc"),
                FRAME_LENGTH_BYTES,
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
        table = CRC_TABLE
        crc = seed
        for byte in head:
            crc = table[crc ^ byte]
        return head + _BYTE[crc ^ CRC_XOROUT]

    @staticmethod
    def _check_length(data: bytes | bytearray, name: str) -> None:
        if len(data) != FRAME_LENGTH_BYTES:
            raise ValueError(f"{name} frame must have {FRAME_LENGTH_BYTES} bytes, got {len(data)}")

    # -- what the checked receive path needs -----------------------------------
    @property
    def node_status_ids(self) -> tuple[int, ...]:
        """The NODE_STATUS identifiers, in `NodeId` order."""
        return tuple(self._node_status)

    def receive_layout(self, arbitration_id: int) -> tuple[int, int]:
        """What checking a frame of ``arbitration_id`` needs: its CRC seed and its seq's start bit.

        Parameters
        ----------
        arbitration_id : int
            An ICD identifier: GYRO_PITCH_RATE_ID, FIN_CMD_ID, FIN_POS_ID or a NODE_STATUS id.

        Returns
        -------
        (crc_seed, seq_start_bit) : tuple of int
            The CRC register after the identifier bytes, and the bit the uint8 seq starts at.

        Raises
        ------
        KeyError
            Not an ICD identifier.
        """
        if arbitration_id == GYRO_PITCH_RATE_ID:
            return self._gyro.crc_seed, self._g_seq
        if arbitration_id in (FIN_CMD_ID, FIN_POS_ID):
            layout = self._fin_cmd if arbitration_id == FIN_CMD_ID else self._fin_pos
            return layout.crc_seed, self._fin_seq
        return self._node_status[arbitration_id].crc_seed, self._n_seq

    def pitch_rate_raw_limit(self, limit_rad_s: float) -> int:
        """Largest |raw pitch rate| within ``limit_rad_s``, for `unpack_gyro_pitch_rate`.

        Parameters
        ----------
        limit_rad_s : float
            Largest plausible |pitch rate|, rad/s.

        Returns
        -------
        int
            The limit in raw units (inclusive).
        """
        return raw_limit(limit_rad_s, self._g_rate)

    def fin_raw_limit(self, limit_rad: float) -> int:
        """Largest |raw fin| within ``limit_rad``, for `unpack_fins`.

        Parameters
        ----------
        limit_rad : float
            Largest plausible |fin|, rad.

        Returns
        -------
        int
            The limit in raw units (inclusive).
        """
        return raw_limit(limit_rad, self._fins[0])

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
            (raw_value(rate, pitch_rate_rad_s, "pitch_rate_rad_s") << rate.start_bit)
            | (seq_raw(seq) << self._g_seq)
            | ((1 if valid else 0) << self._g_valid)
            | ((1 if sensor_fault else 0) << self._g_fault)
            | ((1 if over_range else 0) << self._g_over)
        )
        return self._finish(self._gyro.crc_seed, u)

    def unpack_gyro_pitch_rate(self, u: int, raw_limit: int) -> GyroSample | None:
        """The sample in a GYRO_PITCH_RATE frame read as one integer (the receiver's per-frame path).

        Parameters
        ----------
        u : int
            The 8 data bytes as a little-endian integer.
        raw_limit : int
            Largest plausible |raw rate| (see `pitch_rate_raw_limit`).

        Returns
        -------
        GyroSample or None
            None when |raw rate| > ``raw_limit``.
        """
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
        """Unpack GYRO_PITCH_RATE without integrity checks (see `FrameReceiver`).

        Parameters
        ----------
        data : bytes-like
            The 8 data bytes.

        Returns
        -------
        GyroSample
            The sample as the frame holds it.

        Raises
        ------
        ValueError
            Not 8 bytes.
        """
        self._check_length(data, "GYRO_PITCH_RATE")
        # raw_limit = the field mask: no raw value is beyond it, so never None
        return cast(GyroSample, self.unpack_gyro_pitch_rate(int.from_bytes(data, "little"), self._g_rate.mask))

    # -- FIN_CMD / FIN_POS ---------------------------------------------------
    def _encode_fins(self, layout: Layout, fins_rad: Sequence[float], seq: int, fin_limit_rad: float | None) -> bytes:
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
            (raw_value(f1, fins_rad[0], f"{layout.name} fin1 [rad]") << f1.start_bit)
            | (raw_value(f2, fins_rad[1], f"{layout.name} fin2 [rad]") << f2.start_bit)
            | (raw_value(f3, fins_rad[2], f"{layout.name} fin3 [rad]") << f3.start_bit)
            | (raw_value(f4, fins_rad[3], f"{layout.name} fin4 [rad]") << f4.start_bit)
            | (seq_raw(seq) << self._fin_seq)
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

        Returns
        -------
        bytes
            The 8 data bytes, CRC in byte 7.

        Raises
        ------
        ValueError
            NaN, inf or a fin beyond the limit (nothing is clamped), or a bad seq.
        """
        return self._encode_fins(self._fin_cmd, fins_rad, seq, fin_limit_rad)

    def encode_fin_pos(self, fins_rad: Sequence[float], seq: int, *, fin_limit_rad: float | None = None) -> bytes:
        """Encode FIN_POS (id 0x102); same rules as `encode_fin_cmd`.

        Parameters
        ----------
        fins_rad : sequence of 4 float
            fin1..fin4 measured positions, rad.
        seq : int
            seq of the last FIN_CMD applied.
        fin_limit_rad : float, optional
            Refuse any |fin| above this; default the encoding range ±0.2047 rad.

        Returns
        -------
        bytes
            The 8 data bytes, CRC in byte 7.

        Raises
        ------
        ValueError
            NaN, inf or a fin beyond the limit (nothing is clamped), or a bad seq.
        """
        return self._encode_fins(self._fin_pos, fins_rad, seq, fin_limit_rad)

    def unpack_fins(self, u: int, raw_limit: int) -> FinFrame | None:
        """The fins in a FIN_CMD or FIN_POS frame read as one integer (the receiver's per-frame path).

        Parameters
        ----------
        u : int
            The 8 data bytes as a little-endian integer.
        raw_limit : int
            Largest plausible |raw fin| (see `fin_raw_limit`).

        Returns
        -------
        FinFrame or None
            None when any |raw fin| > ``raw_limit``.
        """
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
        """Unpack FIN_CMD or FIN_POS without integrity checks (see `FrameReceiver`).

        Parameters
        ----------
        data : bytes-like
            The 8 data bytes.

        Returns
        -------
        FinFrame
            The fins and seq as the frame holds them.

        Raises
        ------
        ValueError
            Not 8 bytes.
        """
        self._check_length(data, "FIN_CMD/FIN_POS")
        # raw_limit = the field mask: no raw value is beyond it, so never None
        return cast(FinFrame, self.unpack_fins(int.from_bytes(data, "little"), self._fin_mask))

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

        Returns
        -------
        bytes
            The 8 data bytes, CRC in byte 7.

        Raises
        ------
        ValueError
            Not an ICD node or state, or a value outside its signal.
        """
        layout = self._node_status[node_status_id(node)]
        uptime_s = operator.index(uptime_s)
        state = NodeState(state)  # ValueError names the bad state
        u = (
            (raw_value(self._n_uptime, uptime_s, "uptime_s") << self._n_uptime.start_bit)
            | (raw_value(self._n_state, state, "state") << self._n_state.start_bit)
            | (seq_raw(seq) << self._n_seq)
        )
        return self._finish(layout.crc_seed, u)

    def decode_node_status(self, arbitration_id: int, data: bytes | bytearray) -> NodeStatus:
        """Unpack NODE_STATUS without integrity checks (see `FrameReceiver`).

        Parameters
        ----------
        arbitration_id : int
            The frame's identifier, ``node_status_id(node)``.
        data : bytes-like
            The 8 data bytes.

        Returns
        -------
        NodeStatus
            The status as the frame holds it.

        Raises
        ------
        ValueError
            Not a NODE_STATUS id, wrong length, or a state outside `NodeState`.
        """
        if arbitration_id not in self._node_status:
            raise ValueError(f"{arbitration_id:#x} is not a NODE_STATUS identifier")
        self._check_length(data, "NODE_STATUS")
        u = int.from_bytes(data, "little")
        status = self.unpack_node_status(arbitration_id, u)
        if status is None:
            raise ValueError(f"NODE_STATUS state {unsigned_value(u, self._n_state)} is not a NodeState (0..3)")
        return status

    def unpack_node_status(self, arbitration_id: int, u: int) -> NodeStatus | None:
        """The status in a NODE_STATUS frame read as one integer (the receiver's per-frame path).

        Parameters
        ----------
        arbitration_id : int
            A NODE_STATUS identifier (one of `node_status_ids`).
        u : int
            The 8 data bytes as a little-endian integer.

        Returns
        -------
        NodeStatus or None
            None when the state is not a `NodeState`.
        """
        state = unsigned_value(u, self._n_state)
        if state > NodeState.FAULT:
            return None
        return NodeStatus(
            NodeId(arbitration_id - NODE_STATUS_BASE_ID),
            unsigned_value(u, self._n_uptime),
            NodeState(state),
            (u >> self._n_seq) & 0xFF,
        )


def load_codec(dbc_path: str | Path = DBC_PATH) -> FrameCodec:
    """Load a DBC with cantools and compile a `FrameCodec` (startup only).

    Parameters
    ----------
    dbc_path : str or Path, optional
        The DBC; default the project's ``configs/pitch_axis.dbc``.

    Returns
    -------
    FrameCodec
        A new codec of that DBC.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        The DBC does not describe the ICD's frames (see `FrameCodec`).
    """
    import cantools  # here, not at import: parsing is a start-up cost, paid by who needs frames

    path = Path(dbc_path)
    if not path.is_file():
        raise FileNotFoundError(f"DBC file {path} not found (the ICD's CAN definition)")
    return FrameCodec(cantools.database.load_file(str(path)))


_icd_codec: FrameCodec | None = None


def icd_codec() -> FrameCodec:
    """The codec of the shipped DBC (configs/pitch_axis.dbc), loaded on the first call.

    Returns
    -------
    FrameCodec
        The same object on every call.
    """
    global _icd_codec
    if _icd_codec is None:
        _icd_codec = load_codec()
    return _icd_codec
