"""``hil inject``: a faulty node on the bus, as a third process beside the simulator and the flight software.

It plays one of the bus-side faults of ISO 26262's communication fault models
on GYRO_PITCH_RATE (0x100), the frame the pitch integral is built from:

- ``babble``: random 8-byte frames with the gyro's identifier (corruption,
  insertion): what a node with a broken transmitter puts on the bus;
- ``masquerade``: well-formed frames, CRC correct, with a wrong rate
  (``--value-rad-s``) and the injector's own alive counter (masquerade,
  insertion);
- ``counter_insert``: well-formed frames, CRC correct, at ``--rate-hz``, whose
  counters continue the real gyro's, one a frame (each genuine frame heard
  restarts them at its counter + 1), and whose rates take plausible steps of
  ``--step-rad-s`` from the previous, up and down within ``--value-rad-s`` of
  the first genuine rate heard (insertion: a node faster than the gyro that
  passes every per-frame rule, ICD revision 3a's rule 6);
- ``replay``: each genuine gyro frame sent again ``--delay-s`` later (repetition,
  delay, wrong sequence);
- ``error_frames``: not a node but the FCC's own CAN controller, as SocketCAN
  reports it: at the fault's start one error frame (``linux/can/error.h``)
  saying ``--controller-state`` (``warning``: CAN_ERR_CRTL with the RX/TX
  warning bits; ``passive``: the RX/TX passive bits; ``bus_off``:
  CAN_ERR_BUSOFF), at its end one saying the controller is error-active again
  (CAN_ERR_RESTARTED, with CAN_ERR_CRTL_ACTIVE). On the SIL bus every node
  hears them, as python-can's udp_multicast carries ``is_error_frame``; the
  frames keep flowing (a real bus-off would also silence the FCC's receive
  side, and the gyro stream's rules would then take it to failsafe), so the
  run shows the FCC's controller-state path alone.

Pacing: ``wall`` sends ``--rate-hz`` frames per wall-clock second, spread
evenly; ``samples`` ties the injector to simulated time for lockstep runs, where
a simulated second can take any wall time: after each genuine gyro frame it
sends ``--rate-hz`` x T_s frames (the fraction carried to the next). Either way
the fault starts at simulated time ``--start-s`` (the genuine gyro's sample
count x T_s, so lockstep and real time agree) and lasts ``--duration-s``.

At the end it prints, and with ``--json`` writes, what it sent: frames per
kind, the first and last simulated time, and (masquerade, replay) the counters
it used, so the run's scoring can tell its frames from the gyro's.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import sys
import time
from dataclasses import asdict, dataclass, field

from flightsw.base.schema import ConfigError

KINDS = ("babble", "masquerade", "counter_insert", "replay", "error_frames")
#: ``error_frames``: the controller states it can report, and the restart that ends them.
CONTROLLER_STATES = ("warning", "passive", "bus_off")
#: Largest advance of the gyro's counter taken as genuine (frames the injector missed).
GENUINE_AHEAD_MAX = 128
#: Wall time without any frame of the gyro after which the run is over.
GYRO_GONE_S = 2.0
PACINGS = ("wall", "samples")


@dataclass
class InjectionReport:
    """What the injector did, for the run's summary."""

    kind: str
    rate_hz: float
    frames_sent: int = 0
    send_errors: int = 0
    gyro_frames_seen: int = 0
    first_sent_sim_s: float | None = None
    first_sent_ns: int | None = None   # CLOCK_MONOTONIC of the first frame (the flight log's clock)
    last_sent_sim_s: float | None = None
    wall_s: float = 0.0
    counters_used: list[int] = field(default_factory=list)


class Injector:
    """The fault generator on an open bus; see the module docstring.

    Parameters
    ----------
    bus : can.BusABC
        The run's bus (the injector's own handle).
    kind : str
        One of `KINDS`.
    rate_hz : float
        Frames per second of flight (babble, masquerade); replay repeats every frame.
    start_s, duration_s : float
        When the fault is active, in simulated seconds.
    pacing : str
        ``wall`` or ``samples`` (see the module docstring).
    sample_time_s : float
        T_s: one genuine gyro frame per sample.
    value_rad_s : float
        Masquerade: the rate its frames carry; counter_insert: how far its rates go from the gyro's first.
    delay_s : float
        Replay: how long after the genuine frame its copy goes out (samples pacing: that
        many sample periods of simulated time, rounded; 0 copies at once).
    seed : int
        Seed of the random data (babble) and of the masquerader's first counter.
    controller_state : str
        ``error_frames``: one of `CONTROLLER_STATES`.
    step_rad_s : float
        counter_insert: the change of the rate from one of its frames to the next, rad/s.
    """

    def __init__(self, bus, kind: str, rate_hz: float, start_s: float, duration_s: float, pacing: str,
                 sample_time_s: float, value_rad_s: float = 0.5, delay_s: float = 0.02, seed: int = 0,
                 controller_state: str = "bus_off", step_rad_s: float = 0.01) -> None:
        import can

        from flightsw.devices import can_codec, can_crc
        self._can = can
        self._codec = can_codec.icd_codec()
        self._gyro_id = can_codec.GYRO_PITCH_RATE_ID
        self._frame_crc = can_crc.frame_crc
        self.bus = bus
        self.kind, self.rate_hz, self.pacing = kind, rate_hz, pacing
        self.start_s, self.end_s = start_s, start_s + duration_s
        self.sample_time_s = sample_time_s
        self.value_rad_s, self.delay_s = value_rad_s, delay_s
        self._rng = random.Random(seed)
        self._own_seq = self._rng.randrange(256)
        self._replays: list[tuple[float, bytes]] = []  # (due: wall s or sample count, data)
        self._carry = 0.0
        self._stop = False
        self.gyro_samples = 0          # genuine gyro frames seen: simulated time = samples x T_s
        self._last_genuine: int | None = None
        self.report = InjectionReport(kind, rate_hz)
        self.controller_state = controller_state
        self._state_sent = False
        self.step_rad_s = step_rad_s
        self._center_rad_s: float | None = None  # counter_insert: the gyro's rate when it started
        self._rate_rad_s = 0.0                    # counter_insert: the rate of its last frame (the gyro's before)
        self._direction = 1.0

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._stop = True

    @property
    def sim_time_s(self) -> float:
        """Simulated time as the genuine gyro's sample count tells it."""
        return self.gyro_samples * self.sample_time_s

    def _active(self) -> bool:
        return self.start_s <= self.sim_time_s < self.end_s

    def _frame(self) -> bytes:
        if self.kind == "babble":
            return self._rng.randbytes(8)
        seq = self._own_seq
        self._own_seq = (seq + 1) & 0xFF
        if len(self.report.counters_used) < 4096:
            self.report.counters_used.append(seq)
        if self.kind == "counter_insert":
            return self._codec.encode_gyro_pitch_rate(self._next_insert_rate(), seq)
        return self._codec.encode_gyro_pitch_rate(self.value_rad_s, seq)

    def _next_insert_rate(self) -> float:
        """counter_insert: the previous rate one step on, turning at value_rad_s from the gyro's at the start."""
        if self._center_rad_s is None:  # the attack's first frame: one step from the gyro's last rate
            self._center_rad_s = self._rate_rad_s
        center = self._center_rad_s
        rate = self._rate_rad_s + self._direction * self.step_rad_s
        if abs(rate - center) > abs(self.value_rad_s):
            self._direction = -self._direction
            rate = self._rate_rad_s + self._direction * self.step_rad_s
        self._rate_rad_s = rate
        return rate

    def _follow_gyro(self, data: bytes) -> None:
        """counter_insert: continue the genuine frame's counter (its seq + 1 next)."""
        sample = self._codec.decode_gyro_pitch_rate(data)
        self._own_seq = (sample.seq + 1) & 0xFF
        if self._center_rad_s is None:  # not started yet: the gyro's newest rate
            self._rate_rad_s = sample.pitch_rate_rad_s

    def _error_frame(self, restart: bool) -> tuple[int, bytes]:
        """The error frame's class bits and data for the state (or the restart), linux/can/error.h."""
        from flightsw.devices import bus_health as bh
        detail = 0
        if restart:
            can_id, detail = bh.CAN_ERR_RESTARTED | bh.CAN_ERR_CRTL, bh.CAN_ERR_CRTL_ACTIVE
        elif self.controller_state == "bus_off":
            can_id = bh.CAN_ERR_BUSOFF
        elif self.controller_state == "passive":
            can_id, detail = bh.CAN_ERR_CRTL, bh.CAN_ERR_CRTL_RX_PASSIVE | bh.CAN_ERR_CRTL_TX_PASSIVE
        else:
            can_id, detail = bh.CAN_ERR_CRTL, bh.CAN_ERR_CRTL_RX_WARNING | bh.CAN_ERR_CRTL_TX_WARNING
        return can_id, bytes((0, detail, 0, 0, 0, 0, 0, 0))

    def _send(self, data: bytes, error_id: int | None = None) -> None:
        if error_id is None:
            msg = self._can.Message(arbitration_id=self._gyro_id, data=data, is_extended_id=False)
        else:
            msg = self._can.Message(arbitration_id=error_id, data=data, is_extended_id=False, is_error_frame=True)
        try:
            self.bus.send(msg)
        except self._can.CanError:
            self.report.send_errors += 1
            return
        r = self.report
        r.frames_sent += 1
        if r.first_sent_sim_s is None:
            r.first_sent_sim_s = self.sim_time_s
            r.first_sent_ns = time.monotonic_ns()
        r.last_sent_sim_s = self.sim_time_s

    def _genuine_advance(self, msg) -> int:
        """How many samples a frame from the gyro advances simulated time (0: not the gyro's).

        The gyro's frame: CRC right, reserved byte 0, its counter ahead of the
        last genuine one by 1..128. Counting the counter's advance, not the
        frames, keeps simulated time when the injector missed frames (its
        socket overflowed under its own flood); a random frame passes the
        first two tests once in 65,536, and a replayed one is never ahead.
        """
        if msg.arbitration_id != self._gyro_id or msg.dlc != 8:
            return 0
        data = bytes(msg.data)
        if data[6] != 0 or self._frame_crc(msg.arbitration_id, data) != data[7]:
            return 0
        seq = data[4]
        if self.kind == "masquerade" and seq in self.report.counters_used[-8:]:
            return 0  # our own frame
        last = self._last_genuine
        advance = 1 if last is None else (seq - last) & 0xFF
        if not 1 <= advance <= GENUINE_AHEAD_MAX:
            return 0
        self._last_genuine = seq
        return advance

    def run(self, timeout_s: float) -> InjectionReport:
        """Inject until stopped, the fault's end, or ``timeout_s`` of wall time.

        Parameters
        ----------
        timeout_s : float
            Wall-time limit, whatever the simulated time does.

        Returns
        -------
        InjectionReport
            What was sent.
        """
        t0 = time.monotonic()
        period = 1.0 / self.rate_hz if self.rate_hz > 0 else None
        next_wall = None
        last_gyro = t0
        while not self._stop and time.monotonic() - t0 < timeout_s and self.sim_time_s < self.end_s:
            now = time.monotonic()
            if self.gyro_samples and now - last_gyro > GYRO_GONE_S:
                break  # the gyro stopped: the run is over
            wait = 0.05
            if self.kind == "error_frames" and not self._state_sent and self._active():
                can_id, data = self._error_frame(restart=False)
                self._send(data, can_id)
                self._state_sent = True
            if (self.pacing == "wall" and period is not None and self._active()
                    and self.kind not in ("replay", "error_frames")):
                if next_wall is None:
                    next_wall = now
                if now - next_wall > 10 * period:
                    next_wall = now  # fell behind (descheduled): no burst to catch up
                while next_wall <= now:
                    self._send(self._frame())
                    next_wall += period
                wait = max(0.0, next_wall - time.monotonic())
            if self._replays and self.pacing == "wall":
                wait = min(wait, max(0.0, self._replays[0][0] - now))
            msg = self.bus.recv(timeout=wait)
            advance = self._genuine_advance(msg) if msg is not None else 0
            if msg is not None and msg.arbitration_id == self._gyro_id:
                # Alive, even when its counter stands still: a lockstep simulator repeats
                # sample 0 until the flight software is up (its first boot may design for
                # seconds). This node's own frames never come back (no echo on the bus).
                last_gyro = time.monotonic()
            if advance:
                self.gyro_samples += advance
                self.report.gyro_frames_seen += 1
                if self.kind == "counter_insert":
                    self._follow_gyro(bytes(msg.data))
                if self._active():
                    if self.kind == "error_frames":
                        pass
                    elif self.kind == "replay":
                        # wall pacing: delay_s of wall time; samples pacing (lockstep): as many
                        # genuine samples later, so that the copy is a counter from the past
                        due = (time.monotonic() + self.delay_s if self.pacing == "wall"
                               else self.gyro_samples + round(self.delay_s / self.sample_time_s))
                        self._replays.append((due, bytes(msg.data)))
                    elif self.pacing == "samples":
                        # at most one sample's burst owed: behind (loaded), skip, don't pile up
                        self._carry = min(self._carry + self.rate_hz * self.sample_time_s * advance,
                                          max(1.0, self.rate_hz * self.sample_time_s))
                        while self._carry >= 1.0:
                            self._carry -= 1.0
                            self._send(self._frame())
            now = time.monotonic() if self.pacing == "wall" else self.gyro_samples
            while self._replays and self._replays[0][0] <= now:
                self._send(self._replays.pop(0)[1])
        if self._state_sent:  # the controller recovers: error-active again
            can_id, data = self._error_frame(restart=True)
            self._send(data, can_id)
        self.report.wall_s = time.monotonic() - t0
        return self.report


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Fill the ``hil inject`` (sub)parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser.
    """
    p.add_argument("--kind", choices=KINDS, required=True, help="the fault (see above)")
    p.add_argument("--rate-hz", type=float, default=200.0, metavar="HZ",
                   help="frames per second of flight (babble, masquerade, counter_insert; default 200)")
    p.add_argument("--start-s", type=float, default=2.0, metavar="S", help="simulated start (default 2)")
    p.add_argument("--duration-s", type=float, default=5.0, metavar="S", help="how long (default 5)")
    p.add_argument("--pacing", choices=PACINGS, default="wall",
                   help="wall: rate per wall second; samples: per simulated second (lockstep)")
    p.add_argument("--value-rad-s", type=float, default=0.5, metavar="R",
                   help="masquerade: the rate sent; counter_insert: how far the rates go from the gyro's")
    p.add_argument("--step-rad-s", type=float, default=0.01, metavar="R",
                   help="counter_insert: the rate's change from frame to frame (default 0.01)")
    p.add_argument("--controller-state", choices=CONTROLLER_STATES, default="bus_off",
                   help="error_frames: the state reported at the start (default bus_off); a restart ends it")
    p.add_argument("--delay-s", type=float, default=0.02, metavar="S", help="replay: the delay (default 0.02)")
    p.add_argument("--sample-time-s", type=float, default=0.01, metavar="S", help="T_s (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--timeout-s", type=float, default=600.0, metavar="S", help="wall-time limit (default 600)")
    p.add_argument("--bus-interface", required=True, metavar="NAME", help="python-can interface of the run")
    p.add_argument("--bus-channel", required=True, metavar="CH", help="its channel")
    p.add_argument("--bus-port", type=int, default=0, metavar="N", help="udp_multicast port (0: default)")
    p.add_argument("--json", metavar="PATH", help="write the injection report here")


def main(args: argparse.Namespace) -> int:
    """Run ``hil inject``.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by :func:`add_arguments`'s parser.

    Returns
    -------
    int
        0, 2 on bad arguments, 3 when the bus cannot be opened.
    """
    try:
        if not (args.rate_hz >= 0 and args.duration_s > 0 and args.start_s >= 0 and args.delay_s >= 0
                and args.sample_time_s > 0):
            raise ConfigError("rates, times and delays must be >= 0 (duration and T_s > 0)")
        if args.kind not in ("replay", "error_frames") and not args.rate_hz > 0:
            raise ConfigError(f"--rate-hz must be > 0 for {args.kind}")
        if args.kind == "counter_insert" and not args.step_rad_s > 0:
            raise ConfigError("--step-rad-s must be > 0 for counter_insert")
    except ConfigError as exc:
        print(f"hil inject: {exc}", file=sys.stderr)
        return 2
    from flightsw.base.errors import FlightSwError
    from flightsw.devices.can_bus import open_bus
    options = {"port": args.bus_port} if args.bus_interface == "udp_multicast" and args.bus_port else {}
    try:
        bus = open_bus(args.bus_interface, args.bus_channel, **options)
    except (FlightSwError, OSError, ValueError) as exc:
        print(f"hil inject: cannot open the bus: {exc}", file=sys.stderr)
        return 3
    inj = Injector(bus, args.kind, args.rate_hz, args.start_s, args.duration_s, args.pacing,
                   args.sample_time_s, args.value_rad_s, args.delay_s, args.seed, args.controller_state,
                   args.step_rad_s)
    signal.signal(signal.SIGTERM, lambda *_: inj.stop())
    signal.signal(signal.SIGINT, lambda *_: inj.stop())
    print("ready", flush=True)  # listening: hil run starts the simulator only now
    try:
        report = inj.run(args.timeout_s)
    finally:
        bus.shutdown()
    text = asdict(report)
    text["counters_used"] = sorted(set(report.counters_used))
    print(f"hil inject: {report.kind}: {report.frames_sent} frames sent "
          f"(sim {report.first_sent_sim_s} .. {report.last_sent_sim_s} s), {report.send_errors} send errors, "
          f"{report.gyro_frames_seen} gyro frames seen", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(text, fh, indent=1)
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="hil inject", description=__doc__,
                                      formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(_parser)
    sys.exit(main(_parser.parse_args()))
