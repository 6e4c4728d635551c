"""The MAVLink parameter service: PARAM_REQUEST_LIST / _READ / PARAM_SET, and the list streamed a few a tick.

The table itself (names, types, what a set does) is :mod:`flightsw.ground.params`;
a set goes to the vehicle as a request and is answered with the value now set
and any other it moved. The list also goes out unasked, once when the link
starts and on a ground station's first HEARTBEAT (again after
``silence_ns`` without one), so a client has it before its own fetch asks:
one listening before the vehicle starts (MAVProxy started first) has it from
first contact, and one that connects later before its own 1 Hz fetch asks
(MAVProxy's HEARTBEAT comes some 0.1 s before its request, on timers of the
same phase).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flightsw.ground import events as ev
from flightsw.ground.context import LinkContext, for_us, text_of
from flightsw.ground.params import MAV_PARAM_TYPE_INT32, SPECS, param_from_wire
from flightsw.ground.vehicle import REQ_PARAM_SET, Reply, Vehicle

GROUND_SILENCE_NS = 5_000_000_000  # a GCS HEARTBEAT after this long (or the first) is a new contact
PARAM_VALUE = mavlink.MAVLink_param_value_message
_PARAM_INDEX = {s.name: i for i, s in enumerate(SPECS)}


class ParamService:
    """The parameter list, reads and sets, for the link's handlers.

    Parameters
    ----------
    ctx : LinkContext
        Frames out, the snapshot, the events.
    vehicle : Vehicle
        Where a set is carried out (`Vehicle.request`).
    int_to_wire : callable
        An INT32 parameter's value as the PARAM_VALUE float carries it (`flightsw.ground.params.int_encoder`).
    per_tick : int
        PARAM_VALUE of a streamed list a call.
    silence_ns : int, optional
        A ground station's HEARTBEAT after this long without one is a new contact
        (default ``GROUND_SILENCE_NS``).

    Attributes
    ----------
    per_tick : int
        As given.
    silence_ns : int
        As given; tests set it small.
    """

    def __init__(self, ctx: LinkContext, vehicle: Vehicle, int_to_wire: Callable[[int], float],
                 per_tick: int, silence_ns: int = GROUND_SILENCE_NS) -> None:
        self._ctx = ctx
        self._vehicle = vehicle
        self._int_to_wire = int_to_wire
        self.per_tick = per_tick
        self.silence_ns = silence_ns
        self._cursor = 0   # the next value of a list being streamed; -1: none. The link starts with one
        self._gcs_heartbeat_ns: int | None = None

    @property
    def streaming(self) -> bool:
        """A list is being streamed."""
        return self._cursor >= 0

    def start_list(self) -> None:
        """Stream the list from its start, unless one is being streamed already."""
        if self._cursor < 0:
            self._cursor = 0

    def handlers(self) -> dict[int, Callable[[Any], None]]:
        """The messages this service answers, by id.

        Returns
        -------
        dict
            Message id -> handler.
        """
        return {mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.on_heartbeat,
                mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self.on_request_list,
                mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self.on_request_read,
                mavlink.MAVLINK_MSG_ID_PARAM_SET: self.on_set}

    def on_heartbeat(self, msg: Any) -> None:
        """A ground station's HEARTBEAT, first or after a silence: a new contact gets the list.

        Parameters
        ----------
        msg : MAVLink_heartbeat_message
            Anyone's HEARTBEAT; only a ground station's (MAV_TYPE_GCS) counts.
        """
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        now_ns, last_ns = self._ctx.clock_ns(), self._gcs_heartbeat_ns
        if (last_ns is None or now_ns - last_ns > self.silence_ns) and self._cursor < 0:
            self._cursor = 0
        self._gcs_heartbeat_ns = now_ns

    def on_request_list(self, msg: Any) -> None:
        """PARAM_REQUEST_LIST: stream the list from its start.

        Parameters
        ----------
        msg : MAVLink_param_request_list_message
            The request.
        """
        if for_us(msg) and self._ctx.state is not None:
            self._cursor = 0

    def on_request_read(self, msg: Any) -> None:
        """PARAM_REQUEST_READ: one value, by index or (index -1) by name.

        Parameters
        ----------
        msg : MAVLink_param_request_read_message
            The request.
        """
        state = self._ctx.state
        if not for_us(msg) or state is None:
            return
        index = msg.param_index
        if index < 0:
            index = _PARAM_INDEX.get(text_of(msg.param_id), -1)
        if 0 <= index < len(SPECS):
            self.send(index, state.params)

    def on_set(self, msg: Any) -> None:
        """PARAM_SET: the vehicle decides; the answer is the value now set, then any it moved too.

        Parameters
        ----------
        msg : MAVLink_param_set_message
            The request.
        """
        if not for_us(msg):
            return
        name = text_of(msg.param_id)
        index = _PARAM_INDEX.get(name, -1)
        if index < 0:
            self._ctx.events.emit(ev.PARAM_UNKNOWN, name=name)
            return

        def answer(reply: Reply) -> None:
            # The value now set (unchanged if refused), then any it moved too
            # (PITCH_REF_RAD also switches REF_SOURCE).
            self.send(index, reply.params)
            for i in range(len(SPECS)):
                if i != index and reply.reason >> i & 1:
                    self.send(i, reply.params)

        value = float(msg.param_value)
        if SPECS[index].param_type == MAV_PARAM_TYPE_INT32:
            value = param_from_wire(value)
        self._vehicle.request(REQ_PARAM_SET, index, value, answer)

    def send(self, index: int, values: tuple) -> None:
        """One PARAM_VALUE.

        Parameters
        ----------
        index : int
            The parameter's index in ``SPECS``.
        values : tuple
            The parameter values (a snapshot's or a reply's).
        """
        spec = SPECS[index]
        value = values[index]
        if spec.param_type == MAV_PARAM_TYPE_INT32:
            value = self._int_to_wire(value)
        self._ctx.write(self._ctx.pack(PARAM_VALUE, value, len(SPECS), index,
                                       spec.name.encode(), spec.param_type))

    def stream(self) -> None:
        """Send up to `per_tick` values of the list being streamed (the link calls it with a state)."""
        n = len(SPECS)
        state = self._ctx.state
        assert state is not None  # called only with a state (GroundLink.__call__)
        values = state.params
        for _ in range(self.per_tick):
            self.send(self._cursor, values)
            self._cursor += 1
            if self._cursor >= n:
                self._cursor = -1
                return
