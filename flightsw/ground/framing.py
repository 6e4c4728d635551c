"""MAVLink 2 framing in a few C calls: `FrameReader` splits what arrives, `TelemetryFramer` frames what goes out.

pymavlink's message classes (field layout, CRC extra, ids) and enums are the
definition of the protocol; its ``MAVLink`` object keeps the sequence number
and signing state. Its own ``parse_buffer`` and ``*_send`` go through a dozen
Python layers per packet, some 50-60 us each woken with cold caches on the
reference machine (2-core VM), against the few microseconds these take; the
tests check both against pymavlink's parser, signed and unsigned. Signatures
are checked by :mod:`flightsw.ground.signing`.
"""

from __future__ import annotations

import hashlib
import re
import struct

from pymavlink.dialects.v20 import common as mavlink

from flightsw.ground.signing import verify_signature

_MAGIC = re.compile(b"[\xfd\xfe]")  # MAVLink 2 / MAVLink 1 start bytes
_MAX_FRAME = 280                     # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature
_HEADER = struct.Struct("<BBBBBBBHB")   # MAVLink 2: magic, len, incompat, compat, seq, sys, comp, id
_CRC = struct.Struct("<H")
_LINK_TIMESTAMP = struct.Struct("<BQ")  # link id + 48-bit timestamp (first 7 bytes)
if mavlink.mcrf4xx is not None:  # fastcrc, C
    _crc16 = mavlink.mcrf4xx
else:  # pragma: no cover - pymavlink without fastcrc: pure Python, slow
    def _crc16(data: bytes, initial: int) -> int:
        return mavlink.x25crc(data).crc


class FrameReader:
    """Splits received bytes into MAVLink frames and decodes the ones wanted.

    A few C calls per frame: a regex for the start byte, the header bytes,
    CRC-16/MCRF4XX with the CRC extra of pymavlink's message class. Only
    frames whose id is in ``wanted_ids`` are decoded (payload zero-extended
    and unpacked with the class's wire ``Struct`` into a pymavlink message
    object); the rest, e.g. the ground station's 1 Hz HEARTBEAT, is counted
    and skipped. pymavlink's ``parse_buffer`` does the same job through a
    dozen Python layers per packet, about 50 us each woken with cold caches
    on the reference machine. A bad CRC resynchronises at the next byte, not
    after the frame the corrupt header claimed.

    Parameters
    ----------
    wanted_ids : collection of int
        Message ids to decode (a numeric array comes out as a list, as from pymavlink).
    datagram : bool
        True for UDP: a frame cut short at the end of a datagram is dropped
        (counted as truncated) instead of swallowing the next datagram's
        start; False for a byte stream: it waits for the rest.
    policy : SigningPolicy, optional
        With signing: every signed frame's signature is checked, and wanted
        frames are judged by the policy (unsigned or badly signed commands
        and sets are dropped and counted there).

    Attributes
    ----------
    messages, bad, truncated, unknown : int
        Frames with a good CRC; garbage runs, bad CRC or flags; datagrams
        ending inside a frame; ids outside the dialect (skipped unchecked).
    trusted : int
        Good frames that prove the sender: all of them without signing, those
        with a good signature with it (``udpin`` answers the last such sender).
    """

    def __init__(self, wanted_ids, datagram: bool, policy=None) -> None:
        self.datagram = datagram
        self.policy = policy
        self._rest = b""
        self._extra = {i: bytes((cls.crc_extra,)) for i, cls in mavlink.mavlink_map.items()}
        self._wanted = {}
        for msg_id in wanted_ids:
            cls = mavlink.mavlink_map[msg_id]
            strings = tuple(k for k, f in enumerate(cls.fieldtypes) if f == "char")
            self._wanted[msg_id] = (cls, cls.unpacker, cls.unpacker.size, tuple(cls.orders), strings,
                                    _array_slices(cls))
        self.messages = 0
        self.bad = 0
        self.truncated = 0
        self.unknown = 0
        self.trusted = 0

    def feed(self, data: bytes) -> list:
        """Split ``data`` (after what an earlier call left of a byte stream) into frames.

        Parameters
        ----------
        data : bytes
            One datagram, or what one read of a byte stream gave.

        Returns
        -------
        list
            The frames with a wanted id, good CRC and (with signing) passed by
            the policy, decoded as pymavlink message objects, in order.
        """
        buf = self._rest + data if self._rest else data
        n = len(buf)
        i = 0
        out = []
        extra = self._extra
        while True:
            found = _MAGIC.search(buf, i)
            if found is None:
                if i < n:
                    self.bad += 1
                i = n
                break
            j = found.start()
            if j > i:
                self.bad += 1
            total, head, length, flags, msg_id = _extent(buf, j, n)
            if total < 0:
                self.bad += 1
                i = j + 1
                continue
            if total == 0:  # not all there: a frame to wait for, unless a whole one follows
                k = self._whole_frame_after(buf, j + 1, n)
                if k is None:
                    i = j
                    break
                self.bad += 1  # a false start (noise): the frame after it is not held back
                i = k
                continue
            crc_extra = extra.get(msg_id)
            if crc_extra is None:  # no CRC extra to check it by: skipped, unless it is noise
                k = self._whole_frame_after(buf, j + 1, n, before=j + total)  # hiding a frame
                if k is None:
                    self.unknown += 1
                    i = j + total
                else:
                    self.bad += 1
                    i = k
                continue
            end = j + head + length
            if not _crc_ok(buf, j, end, crc_extra):
                self.bad += 1
                i = j + 1
                continue
            self.messages += 1
            i = j + total
            msg = self._accept(buf, j, head, length, total, flags, msg_id)
            if msg is not None:
                out.append(msg)
        rest = buf[i:]
        if self.datagram:
            if rest:
                self.truncated += 1
            self._rest = b""
        else:
            self._rest = rest[-_MAX_FRAME:]
        return out

    def _accept(self, buf: bytes, j: int, head: int, length: int, total: int, flags: int, msg_id: int):
        """A good frame at ``j``: counted as trusted or not, and decoded if wanted (and passed)."""
        if head == 10:
            seq, src_system, src_component = buf[j + 4], buf[j + 5], buf[j + 6]
        else:
            seq, src_system, src_component = buf[j + 2], buf[j + 3], buf[j + 4]
        policy = self.policy
        if policy is None:
            self.trusted += 1
        else:
            good = bool(flags) and verify_signature(policy.signing, buf[j:j + total], src_system,
                                                    src_component)
            self.trusted += good
        wanted = self._wanted.get(msg_id)
        if wanted is None:
            return None
        if policy is not None and not policy.judge(msg_id, bool(flags), good):
            return None
        cls, unpacker, size, orders, strings, arrays = wanted
        payload = buf[j + head:j + head + length]
        if length < size:  # MAVLink 2 drops trailing zero bytes
            payload += bytes(size - length)
        wire = unpacker.unpack(payload[:size])
        if arrays is not None:  # numeric arrays: one field per array, as pymavlink gives
            wire = [wire[k] if isinstance(k, int) else list(wire[k]) for k in arrays]
        fields = [wire[k] for k in orders]
        for k in strings:
            fields[k] = fields[k].rstrip(b"\0")
        msg = cls(*fields)
        msg._header = mavlink.MAVLink_header(msg_id, flags, 0, length, seq, src_system, src_component)
        return msg

    def _whole_frame_after(self, buf: bytes, start: int, n: int, before: int | None = None
                           ) -> int | None:
        """Where the first whole frame with a good CRC starts at or after ``start``
        (and before ``before``), if any."""
        extra = self._extra
        while (found := _MAGIC.search(buf, start, n if before is None else before)) is not None:
            k = found.start()
            total, head, length, _, msg_id = _extent(buf, k, n)
            crc_extra = extra.get(msg_id) if total > 0 else None
            if crc_extra is not None and _crc_ok(buf, k, k + head + length, crc_extra):
                return k
            start = k + 1
        return None


def _array_slices(cls) -> tuple | None:
    """Where each wire field of ``cls`` is in its unpacked tuple (a slice for a
    numeric array), or None when it has no numeric array."""
    kinds = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # wire order
    if all(lengths[n] == 0 or kinds[n] == "char" for n in cls.ordered_fieldnames):
        return None
    out: list = []
    k = 0
    for name in cls.ordered_fieldnames:
        n = lengths[name]
        if n and kinds[name] != "char":
            out.append(slice(k, k + n))
            k += n
        else:
            out.append(k)
            k += 1
    return tuple(out)


_NOT_YET = (0, 0, 0, 0, 0)
_NOT_A_HEADER = (-1, 0, 0, 0, 0)


def _extent(buf: bytes, j: int, n: int) -> tuple[int, int, int, int, int]:
    """(total, header, payload length, incompat flags, id) of the frame whose start
    byte is at ``j``; total 0 while it is not all in ``buf[:n]``, -1 for flags no
    MAVLink 2 frame has."""
    if buf[j] == 0xFD:
        if n - j < 10:
            return _NOT_YET
        length, flags = buf[j + 1], buf[j + 2]
        if flags & ~mavlink.MAVLINK_IFLAG_SIGNED:
            return _NOT_A_HEADER
        msg_id = buf[j + 7] | buf[j + 8] << 8 | buf[j + 9] << 16
        head = 10
        total = 12 + length + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if flags else 0)
    else:
        if n - j < 6:
            return _NOT_YET
        length, flags, msg_id, head = buf[j + 1], 0, buf[j + 5], 6
        total = 8 + length
    return (total if n - j >= total else 0), head, length, flags, msg_id


def _crc_ok(buf: bytes, j: int, end: int, crc_extra: bytes) -> bool:
    """CRC-16/MCRF4XX over the frame at ``j`` (header after the start byte and
    payload, up to ``end``) with the message's CRC extra."""
    return _crc16(buf[j + 1:end] + crc_extra, 0xFFFF) == buf[end] | buf[end + 1] << 8


class TelemetryFramer:
    """MAVLink 2 frames built in a few C calls.

    pymavlink's ``*_send`` creates a message and a header object and runs
    several Python layers per packet (some 60 us woken with cold caches on
    the reference machine). This framer packs the payload with the message
    class's own wire ``Struct`` (fields in wire order, largest type first),
    truncates trailing zero bytes (MAVLink 2), adds the header,
    CRC-16/MCRF4XX with the class's CRC extra and, when signing, the
    signature; sequence number, packet count and signing timestamp are those
    of the pymavlink ``MAVLink`` object it is given. The tests check every
    type sent against pymavlink's parser, signed and unsigned.

    Parameters
    ----------
    mav : pymavlink MAVLink
        Keeps the sequence number, ids and signing state of what is sent.
    """

    def __init__(self, mav) -> None:
        self.mav = mav
        self._extra: dict[int, bytes] = {}

    def pack(self, cls, *wire_fields) -> bytes:
        """One frame of message class ``cls``; takes the next sequence number.

        Parameters
        ----------
        cls : type
            A pymavlink ``MAVLink_*_message`` class.
        *wire_fields : object
            Its fields in wire order (``ordered_fieldnames``), strings as bytes.

        Returns
        -------
        bytes
            The whole MAVLink 2 frame, signed when signing is on.
        """
        mav = self.mav
        payload = cls.unpacker.pack(*wire_fields).rstrip(b"\0") or b"\0"  # MAVLink 2 truncation
        signing = mav.signing
        signed = signing.sign_outgoing
        msg_id = cls.id
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        mav.total_packets_sent += 1
        frame = _HEADER.pack(0xFD, len(payload), 1 if signed else 0, 0, seq, mav.srcSystem,
                             mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16) + payload
        extra = self._extra.get(msg_id)
        if extra is None:
            extra = self._extra[msg_id] = bytes((cls.crc_extra,))
        frame += _CRC.pack(_crc16(frame[1:] + extra, 0xFFFF))
        if signed:  # MAVLink 2 signing: sha256(key + frame + link id + timestamp)[:6]
            frame += _LINK_TIMESTAMP.pack(signing.link_id, signing.timestamp)[:7]
            signing.timestamp += 1
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
        return frame
