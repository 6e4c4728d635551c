"""Commands: COMMAND_LONG / COMMAND_INT, their COMMAND_ACK, and the small services (PING, TIMESYNC, intervals).

MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_DO_SET_MODE go to the vehicle as
requests, which decides and answers (COMMAND_ACK ACCEPTED, DENIED or
TEMPORARILY_REJECTED, the reason in ``result_param2``: ``flightsw.ground.vehicle.DENY_*``);
a command refused here for its parameters is DENIED with a STATUSTEXT saying
why. The services (`Commands.services`): MAV_CMD_REQUEST_MESSAGE, the older
REQUEST_AUTOPILOT_CAPABILITIES and REQUEST_PROTOCOL_VERSION, SET/GET_MESSAGE_INTERVAL
(and REQUEST_DATA_STREAM) on `flightsw.ground.telemetry.Telemetry`'s streams, and
DO_SET_STANDARD_MODE (refused: no standard mode fits a pitch-axis loop).
Anything else is UNSUPPORTED.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flightsw.base.events import Event, Occurrence
from flightsw.ground import events as ev
from flightsw.ground import messages as extra
from flightsw.ground.context import LinkContext, for_us, is_small_int
from flightsw.ground.identity import AUTOPILOT_VERSION, Identity
from flightsw.ground.rates import RateRefused, rate_for_hz, rate_for_interval
from flightsw.ground.telemetry import DATA_STREAMS, MSG_NAMES, Telemetry
from flightsw.ground.vehicle import DENY_BAD_PARAM, DENY_MODE, REQ_ARM, REQ_DISARM, REQ_SET_MODE, Reply, Vehicle

COMMAND_ACK = mavlink.MAVLink_command_ack_message
PING = mavlink.MAVLink_ping_message
TIMESYNC = mavlink.MAVLink_timesync_message


class Commands:
    """COMMAND_LONG / COMMAND_INT and the services, for the link's handlers.

    Parameters
    ----------
    ctx : LinkContext
        Frames out, the snapshot, the events.
    vehicle : Vehicle
        Where arming and modes are decided (`Vehicle.request`).
    telemetry : Telemetry
        The streams whose rates the interval commands read and set.
    identity : Identity
        The identity messages a request may ask for.
    on_rates : callable
        Called after a stream rate changed (the link's log budget follows the streams).
    """

    def __init__(self, ctx: LinkContext, vehicle: Vehicle, telemetry: Telemetry, identity: Identity,
                 on_rates: Callable[[], None]) -> None:
        self._ctx = ctx
        self._vehicle = vehicle
        self._telemetry = telemetry
        self._identity = identity
        self._on_rates = on_rates
        #: MAV_CMD -> its handler, besides arming and modes.
        self.services: dict[int, Callable[[Any], None]] = {
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._on_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._on_request_capabilities,
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._on_request_protocol_version,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._on_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._on_get_message_interval,
            mavlink.MAV_CMD_DO_SET_STANDARD_MODE: self._on_set_standard_mode,
        }

    def handlers(self) -> dict[int, Callable[[Any], None]]:
        """The messages this part answers, by id.

        Returns
        -------
        dict
            Message id -> handler.
        """
        return {mavlink.MAVLINK_MSG_ID_TIMESYNC: self.on_timesync,
                mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self.on_command_long,
                mavlink.MAVLINK_MSG_ID_COMMAND_INT: self.on_command_long,  # same params 1-4
                mavlink.MAVLINK_MSG_ID_PING: self.on_ping,
                mavlink.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self.on_request_data_stream}

    # -------------------------------------------------------------- commands
    def on_command_long(self, msg: Any) -> None:
        """COMMAND_LONG (or COMMAND_INT): arming, modes, the services; anything else UNSUPPORTED.

        Parameters
        ----------
        msg : MAVLink_command_long_message or MAVLink_command_int_message
            The command.
        """
        if not for_us(msg):
            return
        command = msg.command
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                self._forward(REQ_ARM, 0, msg)
            elif msg.param1 == 0.0:
                self._forward(REQ_DISARM, 0, msg)
            else:
                self._refuse(msg, DENY_BAD_PARAM, ev.ARM_BAD_PARAM, param1=msg.param1)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            base, custom = msg.param1, msg.param2
            if not (is_small_int(base) and int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                self._refuse(msg, DENY_BAD_PARAM, ev.SET_MODE_NOT_CUSTOM)
            elif not is_small_int(custom):
                self._refuse(msg, DENY_MODE, ev.SET_MODE_REFUSED, mode=custom)
            else:
                self._forward(REQ_SET_MODE, int(custom), msg)
        elif command in self.services:
            self.services[command](msg)
        else:
            self._ack(command, mavlink.MAV_RESULT_UNSUPPORTED, 0, msg)

    def _forward(self, kind: int, index: int, msg: Any) -> None:
        """The vehicle decides; its texts come back as events."""
        command, system, component = msg.command, msg.get_srcSystem(), msg.get_srcComponent()

        def answer(reply: Reply) -> None:
            self._ctx.write(self._ctx.pack(COMMAND_ACK, command, reply.result, 0, reply.reason,
                                           system, component))

        self._vehicle.request(kind, index, 0.0, answer)

    def _refuse(self, msg: Any, deny: int, event: Event, **fields: object) -> None:
        self._ack(msg.command, mavlink.MAV_RESULT_DENIED, deny, msg)
        self._ctx.events.tell(Occurrence(event, fields))

    def _ack(self, command: int, result: int, reason: int, msg: Any) -> None:
        self._ctx.write(self._ctx.pack(COMMAND_ACK, command, result, 0, reason, msg.get_srcSystem(),
                                       msg.get_srcComponent()))

    # ------------------------------------------------------------ services
    def on_timesync(self, msg: Any) -> None:
        """TIMESYNC: a request (tc1 = 0) is answered with our time; tc1 != 0 is someone's answer.

        Parameters
        ----------
        msg : MAVLink_timesync_message
            The message.
        """
        if msg.tc1 == 0:
            self._ctx.write(self._ctx.pack(TIMESYNC, self._ctx.clock_ns(), msg.ts1))

    def on_ping(self, msg: Any) -> None:
        """PING: a request (no target) is answered; one with a target is someone's answer.

        Parameters
        ----------
        msg : MAVLink_ping_message
            The message.
        """
        if msg.target_system == 0 and msg.target_component == 0:
            self._ctx.write(self._ctx.pack(PING, msg.time_usec, msg.seq, msg.get_srcSystem(),
                                           msg.get_srcComponent()))

    def _on_request_message(self, msg: Any) -> None:
        msg_id = int(msg.param1) if is_small_int(msg.param1) else -1
        identity, telemetry = self._identity, self._telemetry
        send = {AUTOPILOT_VERSION.id: identity.send_autopilot_version,
                extra.PROTOCOL_VERSION.id: identity.send_protocol_version,
                extra.AVAILABLE_MODES.id: lambda: identity.send_available_modes(msg.param2),
                extra.CURRENT_MODE.id: telemetry.send_current_mode}.get(msg_id)
        if send is None and msg_id in telemetry.streams and self._ctx.state is not None:
            send = telemetry.send_once(msg_id)
        if send is None:
            self._ack(msg.command, mavlink.MAV_RESULT_DENIED, 0, msg)
            return
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        send()

    def _on_request_capabilities(self, msg: Any) -> None:
        if msg.param1 == 1.0 or msg.param1 == 0.0:  # 0: MAVSDK's older form; 1: request
            self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
            self._identity.send_autopilot_version()
        else:
            self._ack(msg.command, mavlink.MAV_RESULT_DENIED, 0, msg)

    def _on_request_protocol_version(self, msg: Any) -> None:
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        self._identity.send_protocol_version()

    def _on_set_standard_mode(self, msg: Any) -> None:
        # None of MAV_STANDARD_MODE (position hold, orbit, cruise, ...) is a mode of a
        # pitch-axis loop: AVAILABLE_MODES lists the custom ones.
        self._refuse(msg, DENY_MODE, ev.STANDARD_MODE_REFUSED)

    def _on_get_message_interval(self, msg: Any) -> None:
        msg_id = int(msg.param1) if is_small_int(msg.param1) else -1
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        self._telemetry.send_message_interval(msg_id)

    def _on_set_message_interval(self, msg: Any) -> None:
        msg_id = int(msg.param1) if is_small_int(msg.param1) else -1
        telemetry = self._telemetry
        if msg_id not in telemetry.streams:
            self._refuse(msg, DENY_BAD_PARAM, ev.INTERVAL_NOT_STREAMED, message=msg.param1)
            return
        try:
            rate = (telemetry.default_rates[msg_id] if msg.param2 == 0
                    else rate_for_interval(msg.param2, telemetry.rate_hz))
            self._set_rates({msg_id: rate})
        except RateRefused as exc:
            self._refuse(msg, DENY_BAD_PARAM, ev.INTERVAL_REFUSED, message=MSG_NAMES.get(msg_id), reason=exc)
            return
        self._ack(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, msg)
        telemetry.send_message_interval(msg_id)

    def on_request_data_stream(self, msg: Any) -> None:
        """REQUEST_DATA_STREAM: the MAVLink 1 way to set the rates of a group of streams.

        Parameters
        ----------
        msg : MAVLink_request_data_stream_message
            The request.
        """
        if not for_us(msg):
            return
        ids = DATA_STREAMS.get(msg.req_stream_id)
        if ids is None:
            return
        try:
            rate = rate_for_hz(msg.req_message_rate, self._telemetry.rate_hz) if msg.start_stop else 0
            self._set_rates(dict.fromkeys(ids, rate))
        except RateRefused as exc:
            self._ctx.events.emit(ev.DATA_STREAM_REFUSED, stream=msg.req_stream_id, reason=exc)

    def _set_rates(self, rates: dict[int, int]) -> None:
        self._telemetry.set_rates(rates)
        self._on_rates()
