"""Who the vehicle is: AUTOPILOT_VERSION (capabilities, version, uid), PROTOCOL_VERSION and AVAILABLE_MODES.

Sent when a ground station asks (MAV_CMD_REQUEST_MESSAGE and the older
REQUEST_AUTOPILOT_CAPABILITIES / REQUEST_PROTOCOL_VERSION,
:mod:`flightsw.ground.commands`).
"""

from __future__ import annotations

import hashlib
import socket

from pymavlink.dialects.v20 import common as mavlink

from flightsw.control.modes import Mode
from flightsw.ground import messages as extra
from flightsw.ground.context import LinkContext, is_small_int

AUTOPILOT_VERSION = mavlink.MAVLink_autopilot_version_message
_ZEROS_8 = (0,) * 8
_ZEROS_18 = (0,) * 18

#: AUTOPILOT_VERSION.capabilities: what this link does, with the default
#: parameter encoding. Integer parameters go byte-wise (the int32's bytes in the
#: float field), as PX4 does and MAVSDK and QGroundControl decode for a
#: non-ArduPilot autopilot; sets are read either way (`param_from_wire`).
#: Missions are answered (empty), so MISSION_INT.
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


def capabilities(param_encoding: str) -> int:
    """AUTOPILOT_VERSION.capabilities for ``[mavlink].param_encoding``.

    Parameters
    ----------
    param_encoding : str
        "bytewise" or "c_cast".

    Returns
    -------
    int
        `CAPABILITIES`, with PARAM_ENCODE_C_CAST instead of _BYTEWISE for "c_cast".
    """
    if param_encoding == "c_cast":
        return ((CAPABILITIES & ~mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    return CAPABILITIES


#: The modes, AVAILABLE_MODES index order (from 1); BOOT and FAILSAFE cannot be commanded.
_NOT_USER_SELECTABLE = 2  # MAV_MODE_PROPERTY_NOT_USER_SELECTABLE (development dialect)
MODES = ((Mode.BOOT, _NOT_USER_SELECTABLE), (Mode.STANDBY, 0), (Mode.ACTIVE, 0),
         (Mode.FAILSAFE, _NOT_USER_SELECTABLE))


def _project_version() -> tuple[int, tuple[int, ...]]:
    """AUTOPILOT_VERSION's flight_sw_version (major, minor, patch, FIRMWARE_VERSION_TYPE)
    and flight_custom_version (the version text, 8 bytes) from the installed
    distribution; 0.0.0 dev when run from a source tree without one."""
    try:
        from importlib.metadata import PackageNotFoundError, version
        text = version("dmpfc-pitch")
    except PackageNotFoundError:
        text = "0.0.0"
    parts = [int(p) if p.isdigit() else 0 for p in (text.split(".") + ["0", "0"])[:3]]
    kind = mavlink.FIRMWARE_VERSION_TYPE_DEV if "dev" in text else mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    number = (min(parts[0], 255) << 24 | min(parts[1], 255) << 16 | min(parts[2], 255) << 8 | kind)
    return number, tuple(text.encode()[:8].ljust(8, b"\0"))


_FLIGHT_SW_VERSION, _VERSION_TEXT = _project_version()


def _vehicle_uid() -> int:
    """A uid stable across restarts of this computer: from /etc/machine-id (the host name without one)."""
    try:
        with open("/etc/machine-id", "rb") as f:
            seed = f.read().strip()
    except OSError:
        seed = b""
    seed = seed or socket.gethostname().encode()
    return int.from_bytes(hashlib.blake2b(b"flightsw-uid:" + seed, digest_size=8).digest(), "little") or 1


class Identity:
    """The identity messages, sent on request.

    Parameters
    ----------
    ctx : LinkContext
        Frames out.
    capabilities : int
        AUTOPILOT_VERSION.capabilities (`capabilities`).
    """

    def __init__(self, ctx: LinkContext, capabilities: int) -> None:
        self._ctx = ctx
        self.capabilities = capabilities
        self._uid = _vehicle_uid()

    def send_autopilot_version(self) -> None:
        """AUTOPILOT_VERSION: capabilities, uid, flight software version."""
        self._ctx.write(self._ctx.pack(AUTOPILOT_VERSION, self.capabilities, self._uid, _FLIGHT_SW_VERSION,
                                       0, 0, 0, 0, 0, *_VERSION_TEXT, *_ZEROS_8, *_ZEROS_8, *_ZEROS_18))

    def send_protocol_version(self) -> None:
        """PROTOCOL_VERSION: MAVLink 2 (200), 1.0 up to 2.0."""
        self._ctx.write(self._ctx.pack(extra.PROTOCOL_VERSION, 200, 100, 200, *_ZEROS_8, *_ZEROS_8))

    def send_available_modes(self, index: float) -> None:
        """AVAILABLE_MODES: the mode at ``index`` (from 1), or all of them.

        Parameters
        ----------
        index : float
            MAV_CMD_REQUEST_MESSAGE's param2: 1..4 one mode, anything else all.
        """
        if is_small_int(index) and 1 <= index <= len(MODES):
            which = [int(index)]
        else:  # 0 (or anything else): all of them
            which = list(range(1, len(MODES) + 1))
        for k in which:
            mode, properties = MODES[k - 1]
            self._ctx.write(self._ctx.pack(extra.AVAILABLE_MODES, int(mode), properties, len(MODES), k,
                                           mavlink.MAV_STANDARD_MODE_NON_STANDARD, mode.name.encode()))
