"""What the link does not serve, answered so that a ground station stops asking: missions and FTP.

No mission, fence or rally: lists are empty, uploads refused (QGroundControl
asks on every connect). MAVLink FTP is not served: every request is NAKed at
once (ERR_UnknownCommand), so that a client falls back (MAVProxy's ``param
fetch`` to PARAM_REQUEST_LIST). A request for ArduPilot's parameter file also
starts the parameter list, as a PARAM_REQUEST_LIST would: MAVProxy asks for
the list only at its next 1 Hz check after the NAK, a second more from first
contact to the full list.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flightsw.ground.context import LinkContext, for_us

MISSION_COUNT = mavlink.MAVLink_mission_count_message
MISSION_ACK = mavlink.MAVLink_mission_ack_message
FILE_TRANSFER_PROTOCOL = mavlink.MAVLink_file_transfer_protocol_message
# MAVLink FTP opcodes and error (mavlink.io/en/services/ftp.html).
_FTP_TERMINATE_SESSION = 1
_FTP_RESET_SESSIONS = 2
_FTP_OPEN_FILE_RO = 4
_FTP_PARAM_FILE = b"@PARAM/param.pck"  # ArduPilot's parameter file (MAVProxy's param fetch)
_FTP_ACK = 128
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7


class Unserved:
    """Empty missions and NAKed FTP, for the link's handlers.

    Parameters
    ----------
    ctx : LinkContext
        Frames out, the snapshot.
    start_param_list : callable
        Starts the parameter list unless one is being sent
        (`flightsw.ground.param_service.ParamService.start_list`).
    """

    def __init__(self, ctx: LinkContext, start_param_list: Callable[[], None]) -> None:
        self._ctx = ctx
        self._start_param_list = start_param_list

    def handlers(self) -> dict[int, Callable[[Any], None]]:
        """The messages this part answers, by id.

        Returns
        -------
        dict
            Message id -> handler.
        """
        return {mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
                mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
                mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._on_mission_count,
                mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._on_mission_item,
                mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._on_mission_item,
                mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._on_mission_item,
                mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._on_mission_item,
                mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp}

    def _on_mission_request_list(self, msg: Any) -> None:
        if for_us(msg):
            self._ctx.write(self._ctx.pack(MISSION_COUNT, 0, msg.get_srcSystem(), msg.get_srcComponent(),
                                           msg.mission_type))

    def _on_mission_clear_all(self, msg: Any) -> None:
        if for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED)

    def _on_mission_count(self, msg: Any) -> None:
        if for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED if msg.count == 0
                              else mavlink.MAV_MISSION_UNSUPPORTED)

    def _on_mission_item(self, msg: Any) -> None:
        if for_us(msg):
            self._mission_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED)

    def _mission_ack(self, msg: Any, result: int) -> None:
        self._ctx.write(self._ctx.pack(MISSION_ACK, msg.get_srcSystem(), msg.get_srcComponent(), result,
                                       msg.mission_type))

    def _on_ftp(self, msg: Any) -> None:
        if not for_us(msg):
            return
        payload = bytes(msg.payload)
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        if (opcode == _FTP_OPEN_FILE_RO and payload[12:12 + len(_FTP_PARAM_FILE)] == _FTP_PARAM_FILE
                and self._ctx.state is not None):
            self._start_param_list()
        if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS):
            reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, _FTP_ACK, 0, opcode, 0, 0, 0)
        else:
            reply = struct.pack("<HBBBBBBIB", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0,
                                0, _FTP_ERR_UNKNOWN_COMMAND)
        reply += bytes(251 - len(reply))
        self._ctx.write(self._ctx.pack(FILE_TRANSFER_PROTOCOL, 0, msg.get_srcSystem(),
                                       msg.get_srcComponent(), *reply))
