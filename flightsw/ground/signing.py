"""MAVLink 2 message signing for the ground link: the key file and the accept rule.

Key file
--------
One secret key per vehicle, shared with the ground station. The file holds
either the 32 key bytes raw, or the same 32 bytes as 64 hex digits (surrounding
whitespace ignored). It must be a regular file that neither group nor others
may read or write (``chmod 600``); anything else is refused with an error that
says why, so a key never flies that other users could have read. Make one with::

    (umask 077; python -c "import secrets; print(secrets.token_hex(32))" > fcc_signing.key)

The flight software reads it from ``[mavlink].signing_key_file`` (or
``flightsw run --set mavlink.signing_key_file='PATH'``); tools/monitor.py
takes ``--key PATH``. Copy it to the ground station over a trusted channel
and keep it out of the repository and of logs.

Accept rule
-----------
With a key, every message the FCC sends is signed, and a received message
that is unsigned, carries a wrong signature or replays an old timestamp is
dropped and counted, unless it is on the harmless list (HEARTBEAT, TIMESYNC,
RADIO_STATUS, parameter *reads*): commands and parameter sets must be signed.

pymavlink's own ``check_signature`` records a stream's timestamp before it
checks the signature, so one forged packet with a timestamp far ahead would
lock the real ground station out; `install_signing` replaces it with a check
that records the timestamp only for a good signature (MAVLink signing spec).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from pathlib import Path

from flightsw.base.errors import SigningKeyError

KEY_BYTES = 32

#: 1 January 2015 00:00 UTC: the epoch of MAVLink signing timestamps.
SIGNING_EPOCH_UNIX_S = 1420070400
#: A new stream may start at most this far behind our timestamp (pymavlink, spec: 1 minute).
NEW_STREAM_TOLERANCE_10US = 60 * 100_000

# Message ids (MAVLink common.xml) accepted unsigned: none of them changes the vehicle.
MSG_HEARTBEAT = 0
MSG_PARAM_REQUEST_READ = 20
MSG_PARAM_REQUEST_LIST = 21
MSG_RADIO_STATUS = 109
MSG_TIMESYNC = 111
HARMLESS_UNSIGNED_IDS = frozenset({MSG_HEARTBEAT, MSG_PARAM_REQUEST_READ, MSG_PARAM_REQUEST_LIST,
                                   MSG_RADIO_STATUS, MSG_TIMESYNC})

_SIGNATURE_TIMESTAMP = struct.Struct("<IH")


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file (see the module docstring for the format).

    Parameters
    ----------
    path : str or Path
        The key file.

    Returns
    -------
    bytes
        The 32-byte secret key.

    Raises
    ------
    SigningKeyError
        The file is missing, not a regular file, readable or writable by
        group or others, or does not hold exactly one 32-byte key.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {path}: no such file") from None
    except OSError as exc:
        raise SigningKeyError(f"signing key file {path}: cannot open: {exc.strerror}") from None
    try:
        st = os.fstat(fd)  # checked on the open file: no race with a swapped path
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"signing key file {path}: not a regular file")
        if st.st_mode & 0o077:
            raise SigningKeyError(
                f"signing key file {path}: mode {stat.S_IMODE(st.st_mode):04o} lets group/others "
                f"access the key; run `chmod 600 {path}` (and consider the key exposed)")
        data = os.read(fd, 4 * KEY_BYTES)
    finally:
        os.close(fd)
    if len(data) == KEY_BYTES:
        key = data
    else:
        text = data.strip()
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) != KEY_BYTES:
            raise SigningKeyError(
                f"signing key file {path}: expected {KEY_BYTES} raw bytes or {2 * KEY_BYTES} hex "
                f"digits, got {len(data)} bytes")
    if key == bytes(KEY_BYTES):
        raise SigningKeyError(f"signing key file {path}: the key is all zeros")
    return key


def write_signing_key(path: str | Path, key: bytes) -> None:
    """Write ``key`` as hex to a new file readable by its owner only (mode 0600).

    Parameters
    ----------
    path : str or Path
        The file; it must not exist yet.
    key : bytes
        The 32-byte secret key.
    """
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    fd = os.open(Path(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(key.hex() + "\n")


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp.

    Returns
    -------
    int
        10 us units since 2015-01-01 00:00 UTC, from the wall clock.
    """
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


def verify_signature(signing, frame, src_system: int, src_component: int) -> bool:
    """Check the signature of one signed MAVLink 2 frame.

    A stream's timestamp must increase; a new stream may start at most a
    minute behind our timestamp. The stream's timestamp is recorded only once
    the signature is good.

    Parameters
    ----------
    signing : pymavlink MAVLinkSigning
        The key, our timestamp and the newest timestamp seen per stream.
    frame : bytes-like
        The whole frame, header to signature.
    src_system, src_component : int
        The sender's ids from the header (with the link id: the stream).

    Returns
    -------
    bool
        True for a good signature with a fresh timestamp.
    """
    tlow, thigh = _SIGNATURE_TIMESTAMP.unpack_from(frame, len(frame) - 12)
    timestamp = tlow + (thigh << 32)
    stream = (frame[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False  # replay or reordering
    elif timestamp + NEW_STREAM_TOLERANCE_10US < signing.timestamp:
        return False  # a new stream from the past
    digest = hashlib.sha256(signing.secret_key + bytes(frame[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(frame[-6:])):
        return False
    signing.stream_timestamps[stream] = timestamp
    if timestamp > signing.timestamp:
        signing.timestamp = timestamp
    return True


class SigningPolicy:
    """The accept rule of one link, with counts of what it dropped.

    Parameters
    ----------
    signing : pymavlink MAVLinkSigning
        The link's signing state, whose signatures `verify_signature` checks.
    accept_unsigned_ids : collection of int, default HARMLESS_UNSIGNED_IDS
        Message ids let through unsigned or badly signed.

    Attributes
    ----------
    unsigned_rejected, bad_signature_rejected, unsigned_accepted : int
        Frames dropped unsigned, dropped badly signed, let through unsigned.
    """

    __slots__ = ("signing", "accept", "unsigned_rejected", "bad_signature_rejected",
                 "unsigned_accepted", "_badsig_seen")

    def __init__(self, signing, accept_unsigned_ids=HARMLESS_UNSIGNED_IDS) -> None:
        self.signing = signing
        self.accept = frozenset(accept_unsigned_ids)
        self.unsigned_rejected = 0
        self.bad_signature_rejected = 0
        self.unsigned_accepted = 0
        self._badsig_seen = 0

    def judge(self, msg_id: int, signed: bool, good_signature: bool) -> bool:
        """Whether a received frame may be acted on (its signature checked already).

        Parameters
        ----------
        msg_id : int
            The frame's message id.
        signed : bool
            It carries a signature.
        good_signature : bool
            `verify_signature` passed it.

        Returns
        -------
        bool
            True for a good signature or a harmless id; otherwise False,
            counted as unsigned or badly signed.
        """
        if good_signature:
            return True
        return self._unsigned(msg_id, bad_signature=signed)

    def _unsigned(self, msg_id: int, bad_signature: bool) -> bool:
        if msg_id in self.accept:
            self.unsigned_accepted += 1
            return True
        if bad_signature:
            self.bad_signature_rejected += 1
        else:
            self.unsigned_rejected += 1
        return False


def install_signing(mav, key: bytes, *, accept_unsigned_ids=HARMLESS_UNSIGNED_IDS,
                    link_id: int = 0) -> SigningPolicy:
    """Turn on signing for a pymavlink ``MAVLink`` object.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The codec object (``mavutil`` connections: pass ``conn.mav``).
    key : bytes
        The 32-byte secret key.
    accept_unsigned_ids : collection of int
        Message ids let through unsigned or badly signed; all others are
        dropped and counted.
    link_id : int, default 0
        The link id put into outgoing signatures.

    Returns
    -------
    SigningPolicy
        The rule pymavlink's parser now applies (and counts in); its
        `SigningPolicy.judge` applies the same rule to frames split elsewhere
        (after `verify_signature`).
    """
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes, got {len(key)}")
    signing = mav.signing
    policy = SigningPolicy(signing, accept_unsigned_ids)

    def allow_unsigned(_mav, msg_id: int) -> bool:
        # pymavlink calls this for every message without a good signature,
        # right after counting a bad one: the count tells the two cases apart.
        bad = signing.badsig_count != policy._badsig_seen
        policy._badsig_seen = signing.badsig_count
        return policy._unsigned(msg_id, bad_signature=bad)

    def check_signature(msgbuf, src_system: int, src_component: int) -> bool:
        return verify_signature(signing, msgbuf, src_system, src_component)

    signing.secret_key = bytes(key)
    signing.sign_outgoing = True
    signing.link_id = link_id
    signing.timestamp = max(signing.timestamp, signing_timestamp_now())
    signing.allow_unsigned_callback = allow_unsigned
    mav.check_signature = check_signature  # decode() looks it up on the instance
    return policy


def refresh_timestamp(mav) -> None:
    """Keep outgoing signing timestamps at least at the wall clock (call about 1 Hz).

    pymavlink adds one unit per signed packet, which falls behind real time;
    a receiver refuses a new stream more than a minute behind its own clock.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The codec object whose ``signing.timestamp`` to bring forward.
    """
    now = signing_timestamp_now()
    if now > mav.signing.timestamp:
        mav.signing.timestamp = now
