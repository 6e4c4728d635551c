"""The wire between the flight and the ground-link process: shared-memory layout, socket-pair records.

Shared memory (a memfd, both sides map it):

========  ======================================================  ===========
offset    content                                                 written by
========  ======================================================  ===========
0         u32 requests sent (bumped after each request record)    ground
64        state: u64 seq, the `STATE_WIRE` fields, u32 CRC-32     flight
1024      ground-link counters (`COUNTER_NAMES`), u32 CRC-32      ground
2048      signing streams: u8 count, (u8 link id, u8 system,       ground
          u8 component, u64 timestamp) x ``MAX_STREAMS``, CRC-32
========  ======================================================  ===========

A reader that catches a region mid-write sees a bad CRC and keeps the last
good copy; no lock and no memory-ordering assumption is needed. The socket
pair (AF_UNIX, SOCK_SEQPACKET: one record per send) carries requests one way
and replies and events the other; the flight side reads it only when the
request counter moved, and never waits on it.
"""

from __future__ import annotations

import struct
import zlib

from flightsw.ground.vehicle import N_PARAMS, STATE_WIRE, Reply, VehicleState, state_from_flat

# Shared memory.
_STATE = struct.Struct("<Q" + "".join(f * n for f, n in STATE_WIRE))  # seq, then the snapshot
SHM_SIZE = 4096
REQUESTS_OFFSET = 0
STATE_OFFSET = 64
COUNTERS_OFFSET = 1024
STREAMS_OFFSET = 2048
_U32 = struct.Struct("<I")
_CRC_SIZE = 4
COUNTER_NAMES = ("rx_bytes", "rx_messages", "rx_bad", "rx_truncated", "rx_unknown",
                 "rx_budget_hits", "rx_bad_datagrams", "rx_floods", "rx_flood_dropped",
                 "unsigned_rejected", "bad_signature_rejected",
                 "tx_messages", "tx_dropped", "link_errors", "handler_errors",
                 "state_torn_reads", "requests_dropped")
_COUNTERS = struct.Struct("<" + "Q" * len(COUNTER_NAMES))
assert STATE_OFFSET + _STATE.size + _CRC_SIZE <= COUNTERS_OFFSET
MAX_STREAMS = 16
_STREAM = struct.Struct("<BBBQ")
STREAMS_SIZE = 1 + MAX_STREAMS * _STREAM.size
assert COUNTERS_OFFSET + _COUNTERS.size + _CRC_SIZE <= STREAMS_OFFSET
assert STREAMS_OFFSET + STREAMS_SIZE + _CRC_SIZE <= SHM_SIZE

# Socket-pair records: a tag byte, then the fields.
TAG_REQUEST = b"R"    # ground -> flight: request id, kind, index, value
TAG_REPLY = b"A"      # flight -> ground: request id, result, reason, parameter values
TAG_EVENT = b"S"      # flight -> ground: severity, UTF-8 text
TAG_READY = b"H"      # ground -> flight, once: the link is up; its description
TAG_FAILED = b"E"     # ground -> flight, once: the link could not start; a FAILED_* byte, why
TAG_SETTINGS = b"G"   # flight -> ground, once, to a process started early: GroundSettings as JSON
FAILED_CONFIG = b"C"  # its settings were refused (ConfigError)
FAILED_SYSTEM = b"S"  # the port or the OS refused (GroundLinkStartError)
_REQUEST = struct.Struct("<cIBid")
_REPLY = struct.Struct("<cIBI" + "d" * N_PARAMS)
_EVENT_HEAD = struct.Struct("<cB")
EVENT_TEXT_MAX = 1000  # bytes; STATUSTEXT splits long texts into chunks
RECORD_MAX = 2048

STATE_SIZE = _STATE.size
COUNTERS_SIZE = _COUNTERS.size
REQUEST_SIZE = _REQUEST.size
REPLY_SIZE = _REPLY.size


def read_request_count(buf) -> int:
    """The ground side's count of requests sent.

    Parameters
    ----------
    buf : mmap.mmap or bytearray
        The shared memory.

    Returns
    -------
    int
        The u32 at ``REQUESTS_OFFSET`` (it wraps).
    """
    return _U32.unpack_from(buf, REQUESTS_OFFSET)[0]


def write_request_count(buf, count: int) -> None:
    """Publish the count of requests sent (the ground side, after each request record).

    Parameters
    ----------
    buf : mmap.mmap or bytearray
        The shared memory.
    count : int
        The count, modulo 2**32.
    """
    _U32.pack_into(buf, REQUESTS_OFFSET, count & 0xFFFFFFFF)


def write_crc_region(buf, offset: int, data: bytes) -> None:
    """Write ``data`` and its CRC-32 at ``offset`` in one slice assignment.

    Parameters
    ----------
    buf : mmap.mmap or bytearray
        The shared memory.
    offset : int
        The region's start (``STATE_OFFSET``, ...).
    data : bytes
        The region's body.
    """
    end = offset + len(data) + _CRC_SIZE
    buf[offset:end] = data + _U32.pack(zlib.crc32(data))


def read_crc_region(buf, offset: int, size: int) -> bytes | None:
    """The body of a region, if it was not caught mid-write.

    Parameters
    ----------
    buf : mmap.mmap or bytearray
        The shared memory.
    offset : int
        The region's start.
    size : int
        Its body's size (``STATE_SIZE``, ...), without the CRC.

    Returns
    -------
    bytes or None
        The ``size`` bytes at ``offset`` if their CRC-32 holds, else None (torn).
    """
    data = bytes(buf[offset:offset + size + _CRC_SIZE])
    body = data[:size]
    if _U32.unpack_from(data, size)[0] != zlib.crc32(body):
        return None
    return body


def pack_state(seq: int, flat) -> bytes:
    """The state region's body.

    Parameters
    ----------
    seq : int
        Bumped on each publication: a reader tells a new snapshot from the last.
    flat : sequence
        `flightsw.ground.vehicle.flat_of_state` (`FlightAccess.flat`).

    Returns
    -------
    bytes
        ``STATE_SIZE`` bytes.
    """
    return _STATE.pack(seq, *flat)


def unpack_state(body: bytes) -> tuple[int, VehicleState]:
    """Read the state region's body.

    Parameters
    ----------
    body : bytes
        What `read_crc_region` gave.

    Returns
    -------
    tuple of (int, VehicleState)
        The publication's sequence number and the snapshot.
    """
    values = _STATE.unpack(body)
    return values[0], state_from_flat(values[1:])


def pack_counters(counters: dict) -> bytes:
    """The counters region's body.

    Parameters
    ----------
    counters : dict
        By name; those of ``COUNTER_NAMES`` are written (a missing one as 0,
        each capped at 2**64 - 1).

    Returns
    -------
    bytes
        ``COUNTERS_SIZE`` bytes.
    """
    return _COUNTERS.pack(*(min(int(counters.get(k, 0)), 2**64 - 1) for k in COUNTER_NAMES))


def unpack_counters(body: bytes) -> dict:
    """Read the counters region's body.

    Parameters
    ----------
    body : bytes
        What `read_crc_region` gave.

    Returns
    -------
    dict
        ``COUNTER_NAMES`` -> count.
    """
    return dict(zip(COUNTER_NAMES, _COUNTERS.unpack(body)))


def pack_streams(streams) -> bytes:
    """The signing-streams region's body.

    Parameters
    ----------
    streams : iterable of tuple
        ``(link id, system, component, timestamp)`` per stream.

    Returns
    -------
    bytes
        ``STREAMS_SIZE`` bytes holding the newest ``MAX_STREAMS`` streams.
    """
    newest = sorted(streams, key=lambda s: s[3])[-MAX_STREAMS:]
    body = bytes((len(newest),)) + b"".join(_STREAM.pack(*s) for s in newest)
    return body.ljust(STREAMS_SIZE, b"\0")


def unpack_streams(body: bytes) -> tuple:
    """Read the signing-streams region's body.

    Parameters
    ----------
    body : bytes
        What `read_crc_region` gave.

    Returns
    -------
    tuple
        ``(link id, system, component, timestamp)`` per stream.
    """
    return tuple(_STREAM.unpack_from(body, 1 + k * _STREAM.size) for k in range(body[0]))


def pack_request(request_id: int, kind: int, index: int, value: float) -> bytes:
    """A request record (ground -> flight).

    Parameters
    ----------
    request_id : int
        The ground side's id for it, echoed in the reply.
    kind : int
        ``REQ_*``.
    index : int
        The custom mode or parameter index.
    value : float
        The parameter's new value.

    Returns
    -------
    bytes
        ``REQUEST_SIZE`` bytes, tagged ``TAG_REQUEST``.
    """
    return _REQUEST.pack(TAG_REQUEST, request_id, kind, index, value)


def unpack_request(record: bytes) -> tuple[int, int, int, float]:
    """Read a request record.

    Parameters
    ----------
    record : bytes
        ``REQUEST_SIZE`` bytes tagged ``TAG_REQUEST``.

    Returns
    -------
    tuple of (int, int, int, float)
        Request id, kind, index, value.
    """
    _, request_id, kind, index, value = _REQUEST.unpack(record)
    return request_id, kind, index, value


def pack_reply(request_id: int, reply: Reply) -> bytes:
    """A reply record (flight -> ground).

    Parameters
    ----------
    request_id : int
        The request's id.
    reply : Reply
        What the flight side decided.

    Returns
    -------
    bytes
        ``REPLY_SIZE`` bytes, tagged ``TAG_REPLY``.
    """
    return _REPLY.pack(TAG_REPLY, request_id, reply.result, reply.reason, *reply.params)


def unpack_reply(record: bytes) -> tuple[int, Reply]:
    """Read a reply record.

    Parameters
    ----------
    record : bytes
        ``REPLY_SIZE`` bytes tagged ``TAG_REPLY``.

    Returns
    -------
    tuple of (int, Reply)
        The request's id and the reply.
    """
    values = _REPLY.unpack(record)
    return values[1], Reply(values[2], values[3], tuple(values[4:]))


def pack_event(severity: int, text: str) -> bytes:
    """An event record (flight -> ground): an operator text for STATUSTEXT.

    Parameters
    ----------
    severity : int
        MAV_SEVERITY (`flightsw.base.events.Severity`).
    text : str
        The text; cut at ``EVENT_TEXT_MAX`` bytes of UTF-8.

    Returns
    -------
    bytes
        The record, tagged ``TAG_EVENT``.
    """
    data = text.encode("utf-8", "replace")[:EVENT_TEXT_MAX]
    return _EVENT_HEAD.pack(TAG_EVENT, severity & 0xFF) + data


def unpack_event(record: bytes) -> tuple[int, str]:
    """Read an event record.

    Parameters
    ----------
    record : bytes
        A record tagged ``TAG_EVENT``.

    Returns
    -------
    tuple of (int, str)
        Severity and text.
    """
    return record[1], record[_EVENT_HEAD.size:].decode("utf-8", "replace")
