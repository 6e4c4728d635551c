"""The simulated devices over MAVLink instead of CAN: PX4's HIL convention (icd.md).

:class:`MavlinkDeviceFrames` is a :class:`hil.sim.link.SimDeviceLink` like
:class:`hil.sim.can_frames.DeviceFrames`, so the simulator node's lockstep and
real-time loops run unchanged:

* a gyro sample goes out as HIL_SENSOR (``ygyro`` = pitch rate, ``time_usec`` =
  simulation time of the sample; over-range or faulty samples go out with the
  ``ygyro`` bit cleared in ``fields_updated``, which the flight software
  treats as no sample);
* HIL_ACTUATOR_CONTROLS comes back (``controls[0..3]`` x fin limit = fins,
  ``time_usec`` = the answered sample's) and is handed on as a FinFrame whose
  seq is the sample number mod 256, as on CAN;
* the devices' NODE_STATUS becomes the simulator's HEARTBEAT (system 2), which
  also tells the flight software where to answer; FIN_POS has no HIL
  counterpart and is not sent.
"""

from __future__ import annotations

import math
import os
import select
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.base.errors import ConfigError  # noqa: E402
from flightsw.devices.link import FinFrame, NodeState, NodeStatus  # noqa: E402
from flightsw.devices.mavlink_hil import YGYRO_UPDATED, parse_datagram  # noqa: E402
from hil.sim.link import SimDeviceLink  # noqa: E402

DEFAULT_SIM_URL = "udpout:127.0.0.1:4560"
SIM_SYSTEM_ID = 2


def parse_sim_url(url: str) -> tuple[str, int]:
    """Where the simulator sends: ``udpout:HOST:PORT`` -> (host, port).

    Parameters
    ----------
    url : str
        The ``--mavlink-url``.

    Returns
    -------
    (host, port) : tuple

    Raises
    ------
    ConfigError
        Not of that form (a ValueError).
    """
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind != "udpout" or not host or not port.isdigit():
        raise ConfigError(f"simulator MAVLink endpoint {url!r}: expected udpout:HOST:PORT (e.g. {DEFAULT_SIM_URL})")
    return host, int(port)


class MavlinkDeviceFrames(SimDeviceLink):
    """HIL_SENSOR out, HIL_ACTUATOR_CONTROLS in, on one UDP socket (see module docstring).

    Real time needs no seq offset (the base's `realtime_seq_offset`, 0): an
    answer's seq is made from the ``time_usec`` it echoes, so a command from
    before the start cannot pass for the answer to sample 0. The flight
    software answers HIL_SENSOR only (`commands_before_samples` False), so in
    real time the simulator streams HIL_SENSOR from the start, as a PX4 SITL
    simulator does; lockstep keeps its handshake (sample 0 until answered).

    Parameters
    ----------
    url : str
        ``udpout:HOST:PORT``, where the flight software listens (`parse_sim_url`).
    sample_time_s : float
        T_s: an answer's ``time_usec`` divided by it is the answered sample's number.
    fin_limit_rad : float
        The fin limit: ``controls[i]`` of 1 is this deflection.
    clock_ns : callable, optional
        Monotonic time in ns for receive times (default ``time.monotonic_ns``).
    """

    commands_before_samples = False

    def __init__(self, url: str, *, sample_time_s: float, fin_limit_rad: float,
                 clock_ns=time.monotonic_ns) -> None:
        super().__init__(clock_ns)
        self.dest = parse_sim_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if self.dest[0].startswith("127.") else "", 0))
        self.sock.setblocking(False)
        self._mav = mavlink.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=1)
        self._mav.robust_parsing = True
        self._sample_us = sample_time_s * 1e6
        self.fin_limit_rad = fin_limit_rad
        self._last_packet = b""
        self._counts = {"accepted": 0, "garbage": 0, "other_messages": 0}

    def _send(self, packet: bytes) -> bool:
        try:
            self.sock.sendto(packet, self.dest)
            return True
        except OSError:
            self.send_errors += 1
            return False

    def send_gyro(self, rate_rad_s: float, seq: int, *, over_range: bool, sensor_fault: bool,
                  t_s: float = 0.0, flip_mask: int = 0) -> bool:
        """HIL_SENSOR with ``ygyro`` = the rate; an invalid sample has the ``ygyro`` bit cleared.

        Parameters
        ----------
        rate_rad_s : float
            The measured pitch rate, rad/s.
        seq : int
            The sample's seq (not carried: the answer's seq comes from ``time_usec``).
        over_range, sensor_fault : bool
            The gyro's status; either makes the sample invalid.
        t_s : float, optional
            The sample's simulation time, s (``time_usec``).
        flip_mask : int, optional
            Ignored: bit errors are a CAN fault.

        Returns
        -------
        bool
            False when the socket refused it (counted).
        """
        fields = 0 if (over_range or sensor_fault or not math.isfinite(rate_rad_s)) else YGYRO_UPDATED
        msg = self._mav.hil_sensor_encode(round(t_s * 1e6), 0.0, 0.0, -9.80665, 0.0, rate_rad_s, 0.0,
                                          0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, fields)
        self._last_packet = msg.pack(self._mav)
        return self._send(self._last_packet)

    def resend_gyro(self) -> bool:
        """Send the last HIL_SENSOR again, unchanged.

        Returns
        -------
        bool
            False when the socket refused it (counted).
        """
        return self._send(self._last_packet)

    def send_fin_pos(self, positions_rad, seq: int) -> bool:
        """Nothing: PX4's HIL convention has no FIN_POS.

        Parameters
        ----------
        positions_rad : sequence of 4 float
            fin1..fin4 positions, rad (unused).
        seq : int
            seq of the last command applied (unused).

        Returns
        -------
        bool
            True.
        """
        return True  # no FIN_POS in PX4's HIL convention

    def send_status(self, node, uptime_s: int, state) -> bool:
        """The simulator's HEARTBEAT (system 2) for either device; it also tells the flight software where to answer.

        Parameters
        ----------
        node : NodeId
            GYRO or FIN_SERVOS (one HEARTBEAT stands for both).
        uptime_s : int
            Whole seconds of simulated time (unused).
        state : NodeState
            The device's state (sent as MAV_STATE_ACTIVE).

        Returns
        -------
        bool
            False when the socket refused it (counted).
        """
        msg = self._mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
        return self._send(msg.pack(self._mav))

    def receive(self, timeout_s: float):
        """One datagram within ``timeout_s``: a HIL_ACTUATOR_CONTROLS is a fin command, a HEARTBEAT the FCC's status.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s; 0 reads only what is queued.

        Returns
        -------
        (FinFrame or None, rx_ns) : tuple
            ``(None, 0)`` on timeout.
        """
        ready, _, _ = select.select((self.sock,), (), (), timeout_s if timeout_s > 0 else 0.0)
        if not ready:
            return None, 0
        try:
            data, _ = self.sock.recvfrom(2048)
        except BlockingIOError:
            return None, 0
        rx_ns = self._clock_ns()
        messages, errors = parse_datagram(self._mav, data)
        self._counts["garbage"] += errors
        frame = None
        for msg in messages:
            mtype = msg.get_type()
            if mtype == "HIL_ACTUATOR_CONTROLS":
                limit = self.fin_limit_rad
                fins = tuple(float(c) * limit for c in msg.controls[:4])
                frame = FinFrame(fins, round(msg.time_usec / self._sample_us) & 0xFF)
                self._counts["accepted"] += 1
                self.fcc_heard_ns = rx_ns
            elif mtype == "HEARTBEAT":
                self.fcc_status = NodeStatus(1, 0, int(NodeState.OPERATIONAL), 0)
                self.fcc_status_rx_ns = self.fcc_heard_ns = rx_ns
            else:
                self._counts["other_messages"] += 1
        return frame, rx_ns

    def _rx_counters(self) -> dict[str, int]:
        return dict(self._counts)

    def shutdown(self) -> None:
        """Close the socket."""
        self.sock.close()
