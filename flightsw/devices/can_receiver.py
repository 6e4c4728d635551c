"""The checked CAN receive path: bad frames dropped and counted, good ones typed.

:class:`FrameReceiver` takes every frame the flight computer (or the
simulated devices) receive, checks it against the ICD (length, CRC, alive
counter, range, identifier) and returns a typed value or None. Each kind of
rejection has its own counter; a bad frame never reaches the caller.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from flightsw.devices.can_codec import (
    FIN_CMD_ID,
    FIN_POS_ID,
    FRAME_LENGTH_BYTES,
    GYRO_PITCH_RATE_ID,
    FrameCodec,
    icd_codec,
)
from flightsw.devices.can_crc import CRC_TABLE, CRC_XOROUT
from flightsw.devices.link import FinFrame, GyroSample, NodeStatus

__all__ = ["DEFAULT_MAX_PITCH_RATE_RAD_S", "REJECTION_KINDS", "ECHO_SEQ_IDS", "FrameReceiver"]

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
    codec : FrameCodec, optional
        Layout to decode with; default the project DBC (`icd_codec`).

    Raises
    ------
    ValueError
        A limit that is not finite and > 0, or an id that is not in the ICD.
    """

    def __init__(
        self,
        message_ids: Iterable[int],
        *,
        max_pitch_rate_rad_s: float = DEFAULT_MAX_PITCH_RATE_RAD_S,
        fin_limit_rad: float | None = None,
        codec: FrameCodec | None = None,
    ) -> None:
        if codec is None:
            codec = icd_codec()
        if not (max_pitch_rate_rad_s > 0.0 and math.isfinite(max_pitch_rate_rad_s)):
            raise ValueError(f"max_pitch_rate_rad_s = {max_pitch_rate_rad_s!r} must be finite and > 0")
        if fin_limit_rad is None:
            fin_limit_rad = codec.fin_encoding_limit_rad
        if not (fin_limit_rad > 0.0 and math.isfinite(fin_limit_rad)):
            raise ValueError(f"fin_limit_rad = {fin_limit_rad!r} must be finite and > 0")
        self.max_pitch_rate_rad_s = float(max_pitch_rate_rad_s)
        self.fin_limit_rad = float(fin_limit_rad)
        self._codec = codec
        self._rate_raw_limit = codec.pitch_rate_raw_limit(self.max_pitch_rate_rad_s)
        self._fin_raw_limit = codec.fin_raw_limit(self.fin_limit_rad)
        decoders: dict[int, Callable[[int, int], GyroSample | FinFrame | NodeStatus | None]] = {
            GYRO_PITCH_RATE_ID: self._checked_gyro,
            FIN_CMD_ID: self._checked_fins,
            FIN_POS_ID: self._checked_fins,
        }
        for frame_id in codec.node_status_ids:
            decoders[frame_id] = self._checked_node
        self._routes: dict[int, tuple[int, int, Callable[[int, int], GyroSample | FinFrame | NodeStatus | None]]] = {}
        for frame_id in message_ids:
            if frame_id not in decoders:
                raise ValueError(
                    f"message id {frame_id!r} is not in the ICD; known: "
                    + ", ".join(f"{i:#x}" for i in decoders)
                )
            self._routes[frame_id] = (*codec.receive_layout(frame_id), decoders[frame_id])
        self._last_seq: dict[int, int] = {}
        self._counts = dict.fromkeys(("accepted", *REJECTION_KINDS, "seq_gap", "frames_lost"), 0)

    def _checked_gyro(self, frame_id: int, u: int) -> GyroSample | None:
        return self._codec.unpack_gyro_pitch_rate(u, self._rate_raw_limit)

    def _checked_fins(self, frame_id: int, u: int) -> FinFrame | None:
        return self._codec.unpack_fins(u, self._fin_raw_limit)

    def _checked_node(self, frame_id: int, u: int) -> NodeStatus | None:
        return self._codec.unpack_node_status(frame_id, u)

    def accept(
        self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
    ) -> GyroSample | FinFrame | NodeStatus | None:
        """Check one received frame.

        Parameters
        ----------
        arbitration_id : int
            The frame's identifier.
        data : bytes-like
            The frame's data bytes (``len(data)`` is the dlc).
        is_extended_id : bool, optional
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
        table = CRC_TABLE
        crc = crc_seed
        for i in range(7):
            crc = table[crc ^ data[i]]
        if crc ^ CRC_XOROUT != data[7]:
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
        """Copy of the counters.

        Returns
        -------
        dict of str to int
            accepted, each of `REJECTION_KINDS`, seq_gap, frames_lost.
        """
        return dict(self._counts)

    def last_seq(self, arbitration_id: int) -> int | None:
        """seq of the last accepted frame of ``arbitration_id``.

        Parameters
        ----------
        arbitration_id : int
            One of the receiver's message ids.

        Returns
        -------
        int or None
            None before the first accepted frame.
        """
        return self._last_seq.get(arbitration_id)
