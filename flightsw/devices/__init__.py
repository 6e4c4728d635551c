"""The devices layer: the gyro and fin servos as typed values, over CAN or MAVLink HIL.

Drivers at the edge: they turn frames into typed samples (and bad frames into
counted rejections) and fin commands back into frames. The rest of the flight
software sees one interface, :class:`DeviceLink` (:mod:`~flightsw.devices.link`),
and picks a transport by name from :data:`~flightsw.devices.transports.TRANSPORTS`.

What a transport implements
---------------------------
A subclass of :class:`DeviceLink`. The base class owns the receive loops
(``poll``, ``wait_for_sample`` with its deadline, ``take_sample``); the
transport supplies:

``_receive(timeout_s) -> bool``
    Wait up to ``timeout_s`` for one unit of input (a frame, a datagram) and
    take it in, without blocking when ``timeout_s`` is 0. A gyro sample that
    passed the transport's checks goes to ``_accept_sample(sample,
    timestamp_s, time_usec)``, which applies the gyro stream's end-to-end
    rules (:mod:`~flightsw.devices.e2e`) and makes it the newest sample; a
    rejected input of the gyro stream adds 1 to ``stream_errors``. Fin
    positions go to ``fin_position`` and ``fin_position_rx_ns``, device status
    to ``node_status``. Bad input is counted, never raised. False when nothing
    came in time.
``send_fin_cmd(fins_rad, seq) -> bool``
    Send the four fin deflections computed from the sample ``seq``; never
    block; False (counted) when not sent.
``send_fcc_status(uptime_s, state) -> bool``
    Send the FCC's own status (NODE_STATUS of node 1, or its counterpart).
``counters() -> dict``
    ``accepted``, each rejection kind, ``send_errors`` and the transport's
    notes, passed through ``_add_stream_counters`` (the stream rules' own).
``close()``
    Release the bus or socket.

and the class attributes ``kind`` (its name in health texts),
``rejection_kinds`` (which counters are rejected input),
``provides_fin_position`` and ``fin_quantum_rad`` (the resolution of a fin
command on the wire, 0 for none). Then it gets an entry in ``TRANSPORTS`` and
the simulator its side (``hil.sim.transports.SIM_TRANSPORTS``).

Modules: ``link`` (the interface and its values), ``transports`` (by name),
``can_link`` with ``can_bus``, ``can_codec`` (with ``can_layout``, the DBC's
compiled signals, and ``can_icd``, the shipped codec's module attributes),
``can_crc`` and ``can_receiver`` (CAN), ``mavlink_hil`` (MAVLink HIL),
``settings`` ([bus], [device_link], [gyro_stream]), ``e2e`` (the gyro stream's per-sample rules and its
state machine), ``stream_rate`` (the stream judged as a whole: no faster than the gyro), ``bus_health``,
``events`` (the layer's declared events).

Allowed imports: flightsw.base, flightsw.timing, flightsw.configs.
"""

from flightsw.devices.link import DeviceLink

__all__ = ["DeviceLink"]
