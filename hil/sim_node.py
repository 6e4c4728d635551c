"""``hil sim``: the simulator process. It plays the gyro node (2) and the fin-servo node (3)
of the ICD on a python-can bus, driven by the ``sim`` models::

    FIN_CMD in -> fin servos (dynamics, limits) -> airframe at the physics step -> gyro -> GYRO_PITCH_RATE out
                  FIN_POS out (100 Hz, seq = last FIN_CMD applied), NODE_STATUS of nodes 2 and 3 (1 Hz)

Two time modes:

lockstep
    Simulated time is the only clock (icd.md, "Lockstep over CAN"). For each
    sample k the node sends GYRO_PITCH_RATE seq k, waits up to
    ``--fin-cmd-timeout`` for FIN_CMD seq k (a timeout is a counted missed
    cycle and keeps the previous command; several in a row are reported as
    'flight software not answering'), hands the command to the plant, whose
    delay line applies it T_d later (default the paper's 15 ms), and advances
    one FCC period. Simulated time starts only when the flight software has
    answered the first sample (sample 0 is repeated until then), so runs are
    bit-identical. It runs as fast as both processes allow.
realtime
    Follows CLOCK_MONOTONIC: a gyro sample every T_s on absolute deadlines,
    commands applied at the physics step (1 ms) at which they arrive, so the
    latency is whatever it really is (the plant has no T_d delay line here).
    Simulated time starts when the flight software's first FIN_CMD is heard
    (it is cycling then; its NODE_STATUS may come before its executive runs).
    A transport whose flight software answers only samples (MAVLink HIL) gets
    them from the start instead: samples of the plant at rest stream on the
    simulator's clock, and simulated time starts at the first answer, at the
    sample answered (the flight software's flight time 0), so both agree.

The node writes its truth trace (1 kHz body pitch, rate and fin positions;
per sample: gyro value sent, answer, latency; counters) to an ``.npz`` file at
the end and on SIGTERM/SIGINT; :func:`load_trace` reads it back.

``--transport mavlink`` plays the same devices with PX4's HIL MAVLink messages
instead of CAN frames (:mod:`hil.sim_mavlink`); the loops are the same.

Examples::

    hil sim --scenario nominal --bus-interface udp_multicast --bus-channel 239.74.163.2
    hil sim --scenario nominal --transport mavlink
    hil sim --time-mode realtime --duration 30 --gyro-noise-std 0.001
"""

from __future__ import annotations

import argparse
import copy
import gc
import json
import logging
import math
import os
import signal
import sys
import time
from array import array
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from flightsw.base.errors import BusUnavailableError, ConfigError, FlightSwError
from flightsw.base.events import Severity, Throttle, log_throttled
from flightsw.control.airframe import AirframeConfig, load_airframe
from flightsw.devices.can_bus import choose_default_bus, open_bus
from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, icd_codec, node_status_id
from flightsw.devices.can_receiver import FrameReceiver
from flightsw.devices.link import NodeId, NodeState
from hil.sim_link import SimDeviceLink
from sim.plant import Plant

__all__ = ["SimOptions", "SimNode", "DeviceFrames", "TruthRecorder", "StartupTimeout",
           "load_trace", "add_arguments", "main"]

_log = logging.getLogger("hil.sim")

#: Lockstep start-up: sample 0 is re-sent this often until the flight software answers it.
#: The flight software drops the copies it already has as stale (GYRO_PITCH_RATE's seq is an
#: alive counter; counted), nothing else.
HANDSHAKE_REPEAT_S = 0.2
#: Real time: busy-spin this long before each gyro deadline (sleep wake-up jitter is larger).
REALTIME_SPIN_S = 0.0002
#: Progress lines on --progress-fd at most this often (wall clock).
PROGRESS_INTERVAL_S = 0.2
#: The gyro frame carries int32 * 1e-6 rad/s; a diverging simulation is clipped and flagged.
_GYRO_FRAME_LIMIT_RAD_S = 2147.0


class StartupTimeout(RuntimeError):
    """The flight software was not heard within the start-up timeout."""


@dataclass
class SimOptions:
    """Everything ``hil sim`` needs besides the airframe config (see ``--help``)."""

    time_mode: str = "lockstep"
    duration_s: float | None = None
    dispersion_case: str = "nominal"
    gyro_noise_std_rad_s: float = 0.0
    gyro_bias_rad_s: float = 0.0
    seed: int = 0
    #: [sensor].seed_entropy: the noise's SeedSequence entropy instead of ``seed`` (a campaign case's).
    seed_entropy: tuple[int, ...] = ()
    #: [plant] of the scenario (the simulator's plant dispersed, hil.scenario.PlantSection), or None.
    plant: Any = None
    gyro_dropout_s: tuple[tuple[float, float], ...] = ()
    #: [faults.gyro] of the scenario (bit errors, drops, delay, stuck, bias step in a window), or None.
    gyro_faults: Any = None
    #: [faults.servo] (one fin stuck or slow) and [faults.bus_off] (a node gone from the bus), or None.
    servo_faults: Any = None
    bus_off: Any = None
    fin_cmd_timeout_s: float = 0.25
    not_answering_after_misses: int = 5
    startup_timeout_s: float = 60.0
    computational_delay_s: float | None = None
    wait_for_fcc: bool = True
    sched_fifo_priority: int = 0

    def check(self) -> None:
        """Raise ConfigError naming the option on a bad value."""
        if self.time_mode not in ("lockstep", "realtime"):
            raise ConfigError(f"time_mode: {self.time_mode!r} is not one of ['lockstep', 'realtime']")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s: must be > 0 s, got {self.duration_s!r}")
        for name in ("fin_cmd_timeout_s", "startup_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: must be > 0 s, got {value!r}")
        if self.gyro_noise_std_rad_s < 0:
            raise ConfigError(f"gyro_noise_std_rad_s: must be >= 0, got {self.gyro_noise_std_rad_s!r}")
        if not 0 <= self.sched_fifo_priority <= 99:
            raise ConfigError(f"sched_fifo_priority: must be 0..99, got {self.sched_fifo_priority!r}")
        if self.not_answering_after_misses < 1:
            raise ConfigError("not_answering_after_misses: must be >= 1")
        for i, (a, b) in enumerate(self.gyro_dropout_s):
            if not 0.0 <= a < b:
                raise ConfigError(f"gyro_dropout_s[{i}]: need 0 <= start < end, got {[a, b]}")
            if self.time_mode == "lockstep" and a < 1e-9:
                raise ConfigError(f"gyro_dropout_s[{i}]: lockstep starts on the answer to sample 0, "
                                  "so a dropout cannot start at 0 s")


def _dispersed_plant(cfg: AirframeConfig, options: SimOptions, command_delay_s: float,
                     rng: np.random.Generator) -> Plant:
    """The plant of a scenario's [plant] table, built exactly as a campaign case's.

    The mapping of a draw onto the simulator's parameters is the campaign's own
    (:func:`hil.campaign.offline.case_params`), so that the SIL tier flies the
    plant the offline tier flies.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    options : SimOptions
        Gives ``plant`` (a :class:`hil.scenario.PlantSection`) and the gyro's noise and bias.
    command_delay_s : float
        The plant's T_d.
    rng : numpy.random.Generator
        The gyro's noise stream.

    Returns
    -------
    Plant
        Reset at the drawn initial pitch rate, trimmed at zero rate.
    """
    from hil.campaign.offline import case_params
    draw = dict(asdict(options.plant), gyro_noise_std_rad_s=options.gyro_noise_std_rad_s,
                gyro_bias_rad_s=options.gyro_bias_rad_s, computational_delay_s=command_delay_s)
    airframe, actuator, gyro, _ = case_params(cfg, draw)
    plant = Plant(airframe, actuator, gyro, command_delay_s=command_delay_s,
                  gyro_sample_interval_s=cfg.timing.sample_time_s, rng=rng, **cfg.simulation.plant_options())
    v = airframe.airspeed_m_s
    plant.reset((v, 0.0, 0.0, options.plant.initial_pitch_rate_rad_s), trim_state=(v, 0.0, 0.0, 0.0))
    limit = options.plant.servo_rate_limit_rad_s
    if math.isfinite(limit):
        for servo in plant.actuators.servos:
            servo.set_fault("slow", limit)
    return plant


# ---------------------------------------------------------------------------------- bus side
class DeviceFrames(SimDeviceLink):
    """The two simulated devices' frames on one bus: encode and send, receive and check.

    Sends GYRO_PITCH_RATE (node 2), FIN_POS (node 3) and NODE_STATUS of both;
    receives FIN_CMD and the FCC's NODE_STATUS through the ICD's checked
    receive path (:class:`flightsw.devices.can_receiver.FrameReceiver`), whose counters
    say what was dropped. Message objects are reused (no allocation per frame).
    """

    def __init__(self, bus: can.BusABC, clock_ns=time.monotonic_ns) -> None:
        super().__init__(clock_ns)
        self.bus = bus
        self._codec = icd_codec()
        self.receiver = FrameReceiver((FIN_CMD_ID, node_status_id(NodeId.FCC)), codec=self._codec)
        self._gyro_msg = can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False, dlc=8)
        self._pos_msg = can.Message(arbitration_id=FIN_POS_ID, is_extended_id=False, dlc=8)
        self._status_seq = {NodeId.GYRO: 0, NodeId.FIN_SERVOS: 0}
        self._send_log = Throttle()  # the first send failure is told; all are counted

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg, timeout=0.0)
            return True
        except (can.CanError, OSError) as exc:
            log_throttled(_log, self._send_log, "send", Severity.ERROR,
                          "CAN send failed (%s); counting further failures silently", exc)
            self.send_errors += 1
            return False

    def send_gyro(self, rate_rad_s: float, seq: int, *, over_range: bool, sensor_fault: bool,
                  t_s: float = 0.0, flip_mask: int = 0) -> bool:
        """GYRO_PITCH_RATE; ``t_s`` (the sample's time) only matters on the MAVLink transport;
        ``flip_mask`` flips those bits of the 8 data bytes (little-endian), as a noisy bus would."""
        if not -_GYRO_FRAME_LIMIT_RAD_S <= rate_rad_s <= _GYRO_FRAME_LIMIT_RAD_S:  # also NaN
            rate_rad_s = math.copysign(_GYRO_FRAME_LIMIT_RAD_S, rate_rad_s) if rate_rad_s == rate_rad_s else 0.0
            over_range = True
        data = self._codec.encode_gyro_pitch_rate(
            rate_rad_s, seq, valid=not (over_range or sensor_fault), sensor_fault=sensor_fault,
            over_range=over_range)
        if flip_mask:
            data = (int.from_bytes(data, "little") ^ flip_mask).to_bytes(8, "little")
        self._gyro_msg.data = data
        return self._send(self._gyro_msg)

    def resend_gyro(self) -> bool:
        """Send the last GYRO_PITCH_RATE frame again, unchanged."""
        return self._send(self._gyro_msg)

    def send_fin_pos(self, positions_rad, seq: int) -> bool:
        # The servos may overshoot their command slightly; the frame's own range is +-0.2047 rad.
        lim = self._codec.fin_encoding_limit_rad
        fins = tuple(min(lim, max(-lim, p)) for p in positions_rad)
        self._pos_msg.data = self._codec.encode_fin_pos(fins, seq)
        return self._send(self._pos_msg)

    def send_status(self, node: NodeId, uptime_s: int, state: NodeState) -> bool:
        seq = self._status_seq[node] = (self._status_seq[node] + 1) & 0xFF
        data = self._codec.encode_node_status(node, uptime_s, state, seq)
        return self._send(can.Message(arbitration_id=node_status_id(node), data=data, is_extended_id=False))

    def receive(self, timeout_s: float):
        """One checked frame within ``timeout_s``: (FinFrame or None, rx_ns), or (None, 0) on timeout.

        FCC NODE_STATUS frames are taken in here (returned as (None, rx_ns)).
        """
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return None, 0
        rx_ns = self._clock_ns()
        value = self.receiver.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
        if value is None:
            return None, rx_ns
        self.fcc_heard_ns = rx_ns
        if msg.arbitration_id == FIN_CMD_ID:
            return value, rx_ns
        self.fcc_status, self.fcc_status_rx_ns = value, rx_ns
        return None, rx_ns

    def _rx_counters(self) -> dict[str, int]:
        return self.receiver.counters()

    def realtime_seq_offset(self) -> int:
        """Past the last FIN_CMD seq heard: a command the flight software repeats from before
        the start (same seq) must not pass for the answer to sample 0."""
        heard = self.receiver.last_seq(FIN_CMD_ID)
        return 0 if heard is None else (heard + 1) & 0xFF

    def shutdown(self) -> None:
        self.bus.shutdown()


# ---------------------------------------------------------------------------------- truth record
class TruthRecorder:
    """The simulator's truth: physics-rate body state and per-sample bus events.

    Appends to ``array('d')`` buffers (cheap per step); about 48 bytes per
    physics step, 170 MB per hour at 1 kHz.
    """

    def __init__(self) -> None:
        self.physics = array("d")       # t, theta, omega, fin1..fin4 per physics step
        self.samples = array("d")       # per gyro sample: see SAMPLE_FIELDS
        self.events: list[tuple[float, str]] = []  # (sim time, text) of warnings

    SAMPLE_FIELDS = ("t_s", "k", "seq", "gyro_rad_s", "sent", "sent_ns", "answered", "answer_rx_ns",
                     "cmd_fin1_rad", "cmd_fin2_rad", "cmd_fin3_rad", "cmd_fin4_rad", "late_answers",
                     "faulty")  # faulty: the frame was stuck, biased or delayed ([faults.gyro])

    def physics_point(self, plant: Plant) -> None:
        s = plant.state
        f = plant.fin_positions_rad
        self.physics.extend((plant.time_s, s[2], s[3], f[0], f[1], f[2], f[3]))

    def sample_row(self, *values: float) -> None:
        self.samples.extend(values)

    def event(self, t_s: float, text: str) -> None:
        self.events.append((t_s, text))

    def save(self, path: str | Path, meta: dict[str, Any]) -> None:
        phys = np.frombuffer(self.physics, dtype=float).reshape(-1, 7)
        ns = len(self.SAMPLE_FIELDS)
        samp = np.frombuffer(self.samples, dtype=float).reshape(-1, ns)
        arrays = {"t_s": phys[:, 0].copy(), "theta_rad": phys[:, 1].copy(),
                  "omega_rad_s": phys[:, 2].copy(), "fins_rad": phys[:, 3:7].copy()}
        for i, name in enumerate(self.SAMPLE_FIELDS):
            arrays[f"sample_{name}"] = samp[:, i].copy()
        meta = dict(meta, events=self.events)
        tmp = Path(str(path) + ".tmp.npz")
        np.savez(tmp, meta_json=np.array(json.dumps(meta, default=str)), **arrays)
        os.replace(tmp, path)  # a reader never sees half a file


_ANSWERED = TruthRecorder.SAMPLE_FIELDS.index("answered")
_ANSWER_RX_NS = TruthRecorder.SAMPLE_FIELDS.index("answer_rx_ns")
_CMD_FIN1 = TruthRecorder.SAMPLE_FIELDS.index("cmd_fin1_rad")
_SENT = TruthRecorder.SAMPLE_FIELDS.index("sent")
_SENT_NS = TruthRecorder.SAMPLE_FIELDS.index("sent_ns")
_NFIELDS = len(TruthRecorder.SAMPLE_FIELDS)


def load_trace(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a truth trace written by ``hil sim``: (meta, arrays).

    Arrays: ``t_s``, ``theta_rad``, ``omega_rad_s``, ``fins_rad`` (n, 4) at the
    physics step, and ``sample_*`` per gyro sample (see ``TruthRecorder.SAMPLE_FIELDS``).
    """
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta_json"]))
        arrays = {k: data[k] for k in data.files if k != "meta_json"}
    return meta, arrays


# ---------------------------------------------------------------------------------- the node
@dataclass(slots=True)
class _Pending:
    """Real time: the last sample sent, until its period ends."""

    k: int          # sample index
    seq: int        # its GYRO_PITCH_RATE seq
    sent_ns: int    # when it went out (0: not sent)
    row: int        # its row in the truth recorder's samples
    answered: bool = False


@dataclass
class _Counters:
    samples_sent: int = 0
    samples_dropped: int = 0          # gyro dropout windows, [faults.gyro] drops
    frames_corrupted: int = 0         # [faults.gyro] frames sent with flipped bits
    frames_delayed: int = 0           # [faults.gyro].delay_periods: frames held in the delay line
    frames_stuck: int = 0             # [faults.gyro].stuck: frames carrying the value of start_s
    frames_biased: int = 0            # [faults.gyro].bias_step_rad_s: frames with the bias added
    servo_fault_samples: int = 0      # [faults.servo]: sample periods with the fin stuck or slow
    bus_off_samples: int = 0          # [faults.bus_off]: sample periods with the node off the bus
    fin_cmds_ignored: int = 0         # FIN_CMD received while the fin servos were bus-off
    answered: int = 0
    missed_cycles: int = 0            # samples without their FIN_CMD (in time)
    late_answers: int = 0             # FIN_CMD for an earlier sample
    not_answering_reports: int = 0
    realtime_slips: int = 0           # gyro deadlines missed by more than half a period
    realtime_skipped_samples: int = 0
    max_deadline_late_us: float = 0.0
    handshake_repeats: int = 0
    startup_samples: int = 0          # real time, MAVLink: samples streamed before the first answer
    latency_ns: list = field(default_factory=list, repr=False)


class SimNode:
    """The simulated gyro and fin servos on ``bus`` (see the module docstring).

    Parameters
    ----------
    cfg : AirframeConfig
        Airframe config (with any overrides already merged).
    options : SimOptions
    frames : SimDeviceLink
        The devices' side of the transport: CAN frames on a bus (`DeviceFrames`), or PX4-style
        HIL MAVLink (`hil.sim_mavlink.MavlinkDeviceFrames`).
    progress : callable(sim_time_s, duration_s or None), optional
        Called at most every PROGRESS_INTERVAL_S of wall time.
    """

    def __init__(self, cfg: AirframeConfig, options: SimOptions, frames: SimDeviceLink, progress=None) -> None:
        options.check()
        self.cfg = cfg
        self.options = options
        self.frames = frames
        self.recorder = TruthRecorder()
        self.counters = _Counters()
        self.progress = progress
        self.sample_time_s = cfg.timing.sample_time_s
        self.physics_step_s = cfg.simulation.physics_step_s
        self.steps_per_sample = round(self.sample_time_s / self.physics_step_s)
        if abs(self.steps_per_sample * self.physics_step_s - self.sample_time_s) > 1e-9:
            raise ConfigError(f"{cfg.source}: [timing].sample_time_s {self.sample_time_s} is not a whole "
                              f"number of [simulation].physics_step_s {self.physics_step_s}")
        lockstep = options.time_mode == "lockstep"
        delay_s = (cfg.timing.computational_delay_s if options.computational_delay_s is None
                   else options.computational_delay_s)
        # Lockstep: T_d is the plant's delay line. Real time: the delay is real, so none here.
        self.command_delay_s = delay_s if lockstep else 0.0
        raw = copy.deepcopy(dict(cfg.raw))
        gyro = dict(raw["gyro"])
        gyro["noise_std_rad_s"] = options.gyro_noise_std_rad_s
        gyro["bias_rad_s"] = options.gyro_bias_rad_s
        raw["gyro"] = gyro
        plant_options = cfg.simulation.plant_options()
        rng = (np.random.Generator(np.random.PCG64(np.random.SeedSequence(list(options.seed_entropy))))
               if options.seed_entropy else np.random.default_rng(options.seed))
        try:
            if options.plant is not None:
                self.plant = _dispersed_plant(cfg, options, self.command_delay_s, rng)
            else:
                self.plant = Plant.from_config(
                    raw, dispersion_case=options.dispersion_case, command_delay_s=self.command_delay_s,
                    gyro_sample_interval_s=self.sample_time_s, rng=rng, **plant_options)
        except ValueError as exc:
            raise ConfigError(f"simulator: {exc}") from None
        self.fin_limit_rad = cfg.actuator.fin_limit_rad
        faults = options.gyro_faults
        self._fault_rng = np.random.default_rng(faults.seed if faults is not None else 0)
        # [faults.gyro]: the delay line (seq, rate, over_range, fault, row, flips) and the stuck value
        self._held: deque[tuple[int, float, bool, bool, int, int]] = deque()
        self._stuck: tuple[float, bool, bool] | None = None
        self._row_faulty = 0.0
        self._stop = False
        self._last_applied_seq = 0
        # Lockstep: seq = k from 0, so that the flight log is the same in every run. Real time:
        # what the transport says (frames.realtime_seq_offset: CAN starts past the last FIN_CMD heard).
        self._seq_offset = 0
        # Real time, streamed start: the transport's time stamp of sample k is (k + this) T_s,
        # and the loop starts at sample _first_k (the samples before it were streamed at rest).
        self._stamp_offset_s = 0.0
        self._first_k = 0
        self._misses_in_row = 0
        self._silent = False
        self._last_progress = 0.0
        self.loop_wall_s = 0.0
        self.startup_wait_s = 0.0

    # -- control -------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """End the run after the current sample (safe from a signal handler)."""
        self._stop = True

    def _n_samples(self) -> int | None:
        d = self.options.duration_s
        return None if d is None else int(round(d / self.sample_time_s))

    def _seq(self, k: int) -> int:
        """GYRO_PITCH_RATE seq of sample k."""
        return (k + self._seq_offset) & 0xFF

    def _dropped(self, t_s: float) -> bool:
        for a, b in self.options.gyro_dropout_s:
            if a <= t_s < b:
                return True
        return self._bus_off("gyro", t_s)

    def _bus_off(self, node: str, t_s: float) -> bool:
        """[faults.bus_off]: ``node`` ("gyro", "fin_servos") is off the bus at ``t_s``."""
        off = self.options.bus_off
        return off is not None and off.node == node and off.start_s <= t_s < off.start_s + off.duration_s

    def _update_faults(self, t_s: float) -> None:
        """At each sample: the servo fault's window ([faults.servo]) and the fault counters."""
        sf = self.options.servo_faults
        if sf is not None:
            servo = self.plant.actuators.servos[sf.fin - 1]
            active = sf.start_s <= t_s < sf.start_s + sf.duration_s
            if active:
                self.counters.servo_fault_samples += 1
                if servo.fault is None:
                    servo.set_fault(sf.kind, sf.slew_rad_s)
                    self.recorder.event(t_s, f"fin {sf.fin} servo {sf.kind}")
            elif servo.fault is not None:
                servo.set_fault(None)
                self.recorder.event(t_s, f"fin {sf.fin} servo healthy again")
        off = self.options.bus_off
        if off is not None and self._bus_off(off.node, t_s):
            self.counters.bus_off_samples += 1

    def _step(self, n: int) -> None:
        plant, rec = self.plant, self.recorder
        for _ in range(n):
            plant.step(1)
            rec.physics_point(plant)

    def _apply(self, fin_cmd) -> None:
        if self._bus_off("fin_servos", self.plant.time_s):  # bus-off: the servos hear nothing
            self.counters.fin_cmds_ignored += 1
            return
        self.plant.set_fin_commands(*fin_cmd.fins_rad)
        self._last_applied_seq = fin_cmd.seq

    def _device_frames(self, k: int, t_s: float, fin_pos: bool = True) -> None:
        """FIN_POS every sample, NODE_STATUS of both devices once per simulated second."""
        frames = self.frames
        servos_on = not self._bus_off("fin_servos", t_s)  # a bus-off node sends nothing at all
        if fin_pos and servos_on:
            frames.send_fin_pos(self.plant.fin_positions_rad, self._last_applied_seq)
        per_second = max(1, round(1.0 / self.sample_time_s))
        if k % per_second == 0:
            if not self._dropped(t_s):  # a silent gyro node sends nothing at all
                frames.send_status(NodeId.GYRO, int(t_s), NodeState.OPERATIONAL)
            if servos_on:
                frames.send_status(NodeId.FIN_SERVOS, int(t_s), NodeState.OPERATIONAL)

    def _send_sample(self, k: int, t_s: float) -> tuple[float, bool, int, int | None]:
        """Sample the gyro at t_k and send what the faults leave of it.

        Returns (value, sent, sent_ns, answer_seq): the value sample k's frame
        carries, whether it went out now, when the last frame went out, and the
        seq of the FIN_CMD to wait for (None: nothing went out, no answer is due).
        ``self._row_faulty`` says whether sample k's frame is stuck, biased or delayed.

        [faults.gyro].delay_periods is a delay line: in the window each frame
        goes out that many periods late (so its first periods are silent), and
        the first sample after the window releases the frames still held at once,
        before its own. The answer due is the last frame's.
        """
        sample = self.plant.sample_gyro()  # a dropped frame was still measured: same noise stream
        c = self.counters
        self._row_faulty = 0.0
        if self._dropped(t_s):
            if self._bus_off("gyro", t_s):
                pass  # counted by _update_faults
            else:
                c.samples_dropped += 1
            return sample.rate_rad_s, False, 0, None
        rate, over_range, sensor_fault = sample.rate_rad_s, sample.over_range, sample.fault
        flips = 0
        faults = self.options.gyro_faults
        in_window = faults is not None and faults.start_s <= t_s < faults.start_s + faults.duration_s
        if in_window:
            rng = self._fault_rng
            if faults.drop_probability and rng.random() < faults.drop_probability:
                c.samples_dropped += 1
                return rate, False, 0, None
            if faults.bit_error_rate:
                bits = rng.random(64) < faults.bit_error_rate
                flips = int(np.packbits(bits, bitorder="little").view("<u8")[0]) if bits.any() else 0
                c.frames_corrupted += 1 if flips else 0
            if faults.stuck:  # the value of start_s; the counter runs on, the CRC is right
                if self._stuck is None:
                    self._stuck = (rate, over_range, sensor_fault)
                rate, over_range, sensor_fault = self._stuck
                c.frames_stuck += 1
                self._row_faulty = 1.0
            if faults.bias_step_rad_s:
                rate += faults.bias_step_rad_s
                c.frames_biased += 1
                self._row_faulty = 1.0
        else:
            self._stuck = None
        seq = self._seq(k)
        held = self._held
        if in_window and faults.delay_periods:
            held.append((seq, rate, over_range, sensor_fault, len(self.recorder.samples) // _NFIELDS, flips))
            c.frames_delayed += 1
            self._row_faulty = 1.0
            if len(held) <= faults.delay_periods:
                return rate, False, 0, None  # the delay line's first periods: silence
            sent_ns = time.monotonic_ns()
            answer_seq = self._send_held(held.popleft(), t_s, sent_ns)
            return rate, False, sent_ns, answer_seq
        sent_ns = time.monotonic_ns()  # before the send: the round trip includes our own send
        while held:  # the delay window is over: what it still holds goes out at once
            self._send_held(held.popleft(), t_s, sent_ns)
        self.frames.send_gyro(rate, seq, over_range=over_range, sensor_fault=sensor_fault,
                              t_s=t_s + self._stamp_offset_s,
                              flip_mask=flips)
        c.samples_sent += 1
        return rate, True, sent_ns, seq

    def _send_held(self, frame: tuple[int, float, bool, bool, int, int], t_s: float, sent_ns: int) -> int:
        """Send a frame of the delay line; its truth row is marked sent now. Returns its seq."""
        seq, rate, over_range, sensor_fault, row, flips = frame
        self.frames.send_gyro(rate, seq, over_range=over_range, sensor_fault=sensor_fault,
                              t_s=t_s + self._stamp_offset_s,
                              flip_mask=flips)
        self.counters.samples_sent += 1
        samples = self.recorder.samples
        samples[row * _NFIELDS + _SENT] = 1.0
        samples[row * _NFIELDS + _SENT_NS] = sent_ns
        return seq

    def _miss(self, t_s: float) -> None:
        c = self.counters
        c.missed_cycles += 1
        self._misses_in_row += 1
        if self._misses_in_row == self.options.not_answering_after_misses:
            c.not_answering_reports += 1
            text = (f"flight software not answering: {self._misses_in_row} samples in a row without "
                    f"FIN_CMD; holding the last command (seq {self._last_applied_seq}) and stepping on")
            _log.warning("t = %.2f s: %s", t_s, text)
            self.recorder.event(t_s, text)
            self._silent = True

    def _answered(self, t_s: float) -> None:
        self.counters.answered += 1
        self._misses_in_row = 0
        if self._silent:
            self._silent = False
            _log.warning("t = %.2f s: flight software answering again", t_s)
            self.recorder.event(t_s, "flight software answering again")

    def _report_progress(self, t_s: float, force: bool = False) -> None:
        if self.progress is None:
            return
        now = time.monotonic()
        if force or now - self._last_progress >= PROGRESS_INTERVAL_S:
            self._last_progress = now
            self.progress(t_s, self.options.duration_s)

    # -- lockstep ------------------------------------------------------------------------------
    def _wait_answer(self, seq: int, timeout_s: float, hold_seq: int | None = None):
        """FIN_CMD with ``seq`` (or a hold: ``hold_seq``) within ``timeout_s``.

        A flight software that withholds the sample (a cycle with a rejected
        frame: the stream rules) answers with the seq of the last sample it
        used, which is the last answer applied here (``hold_seq``, given when
        the previous sample was answered): that is its answer to this cycle, a
        hold, and no other will come. Without this rule every withheld cycle
        would cost the whole timeout.

        Returns (FinFrame, rx_ns, late) or (None, 0, late); ``late`` counts
        answers to earlier samples that came in meanwhile (not applied).
        """
        frames = self.frames
        deadline = time.monotonic() + timeout_s
        late = 0
        while True:
            remaining = deadline - time.monotonic()
            value, rx_ns = frames.receive(remaining if remaining > 0.0 else 0.0)
            if value is not None:
                if value.seq == seq or (hold_seq is not None and value.seq == hold_seq):
                    return value, rx_ns, late
                late += 1  # an answer to an earlier sample, after we gave up on it
                continue
            if rx_ns == 0:
                return None, 0, late

    def _handshake(self) -> tuple[Any, int, int, float]:
        """Lockstep start: send sample 0 until the flight software answers it."""
        t_start = time.monotonic()
        deadline = t_start + self.options.startup_timeout_s
        # Frames of a flight software that was up before us (watchdog cycles, FIN_CMD seq 0)
        # are no part of the exchange: forget them, or one could pass for the answer to sample 0.
        while self.frames.receive(0.0)[1]:
            pass
        # No FIN_POS yet: its seq (the last FIN_CMD applied) would repeat at sample 1.
        self._update_faults(0.0)
        self._device_frames(0, 0.0, fin_pos=False)
        rate, _, sent_ns, _ = self._send_sample(0, 0.0)
        while True:
            answer, rx_ns, late = self._wait_answer(0, HANDSHAKE_REPEAT_S)
            if answer is not None:
                self.startup_wait_s = time.monotonic() - t_start
                return answer, rx_ns, sent_ns, rate
            if self._stop:
                raise StartupTimeout("stopped before the flight software answered")
            if time.monotonic() > deadline:
                raise StartupTimeout(
                    f"the flight software did not answer the first gyro sample within "
                    f"{self.options.startup_timeout_s:g} s; is `flightsw run --clock gyro` on the same bus?")
            # Re-send the very same frame (no new sample: the noise stream must not depend on
            # how long the flight software took to start).
            self.frames.resend_gyro()
            self.counters.handshake_repeats += 1

    def run_lockstep(self) -> None:
        """Run the ICD's lockstep until ``duration_s`` of simulated time or a stop request."""
        opts, c, rec = self.options, self.counters, self.recorder
        ts, n_sub = self.sample_time_s, self.steps_per_sample
        n_samples = self._n_samples()
        rec.physics_point(self.plant)
        k = 0
        loop_start = None
        nan = math.nan
        while (n_samples is None or k < n_samples) and not self._stop:
            t_s = k * ts
            if k == 0:  # (scenarios refuse a lockstep dropout at t = 0: no handshake then)
                answer, rx_ns, sent_ns, rate = self._handshake()
                loop_start = time.perf_counter()
                sent, late, answer_seq = True, 0, self._seq(0)
            else:
                self._update_faults(t_s)
                self._device_frames(k, t_s)
                rate, sent, sent_ns, answer_seq = self._send_sample(k, t_s)
                answer, rx_ns, late = (None, 0, 0)
                if answer_seq is not None:
                    hold = self._last_applied_seq if self._misses_in_row == 0 else None
                    answer, rx_ns, late = self._wait_answer(answer_seq, opts.fin_cmd_timeout_s, hold)
            c.late_answers += late
            if answer is not None:
                self._apply(answer)
                self._answered(t_s)
                if k:  # sample 0 waited for the flight software to start: not a latency
                    c.latency_ns.append(rx_ns - sent_ns)
                f = answer.fins_rad
                rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 1.0,
                               rx_ns, f[0], f[1], f[2], f[3], late, self._row_faulty)
            else:
                if answer_seq is not None:
                    self._miss(t_s)
                rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 0.0, 0,
                               nan, nan, nan, nan, late, self._row_faulty)
            self._step(n_sub)
            k += 1
            self._report_progress(k * ts)
        self.loop_wall_s = time.perf_counter() - loop_start if loop_start is not None else 0.0
        self._report_progress(k * ts, force=True)

    # -- real time -----------------------------------------------------------------------------
    def _wait_for_fcc(self) -> None:
        """Real time: wait until the flight software is cycling (its first FIN_CMD).

        Its NODE_STATUS is not enough: it may come before the executive runs,
        and samples sent then would queue up and go unanswered.
        """
        t_start = time.monotonic()
        deadline = t_start + self.options.startup_timeout_s
        while not self._stop:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise StartupTimeout(f"no FIN_CMD from the flight software within "
                                     f"{self.options.startup_timeout_s:g} s; is `flightsw run` on the same bus?")
            value, _ = self.frames.receive(min(remaining, 0.1))
            if value is not None:
                _log.info("flight software heard (FIN_CMD seq %d) after %.2f s; starting the clock",
                          value.seq, time.monotonic() - t_start)
                break
        self.startup_wait_s = time.monotonic() - t_start

    def _stream_until_answered(self) -> None:
        """Real time on a transport that answers only samples: stream them until one is answered.

        The samples go out every T_s on the simulator's own clock (a late one
        skips periods, as a free-running gyro would), carrying the plant at
        rest without noise (the noise stream starts with the flight), and the
        devices' status once a second. The first answer names the sample the
        flight software took first, its flight time 0: simulated time is
        aligned on it, and the loop goes on with the next sample to send.
        """
        frames, plant = self.frames, self.plant
        ts = self.sample_time_s
        ts_ns = round(ts * 1e9)
        per_second = max(1, round(1.0 / ts))
        mono = time.monotonic_ns
        t_start = time.monotonic()
        deadline_ns = mono() + round(self.options.startup_timeout_s * 1e9)
        t0 = mono()
        j = 0
        while not self._stop:
            if mono() > deadline_ns:
                raise StartupTimeout(f"no answer from the flight software to the samples streamed for "
                                     f"{self.options.startup_timeout_s:g} s; is `flightsw run` listening?")
            if j % per_second == 0:
                frames.send_status(NodeId.GYRO, 0, NodeState.OPERATIONAL)
            frames.send_gyro(plant.sensor_rate_rad_s, j & 0xFF, over_range=False, sensor_fault=False, t_s=j * ts)
            self.counters.startup_samples += 1
            next_ns = t0 + (j + 1) * ts_ns
            while (remaining := next_ns - mono()) > 0:
                value, _ = frames.receive(remaining * 1e-9)
                if value is None:
                    continue
                answered = j - ((j - value.seq) & 0xFF)  # the sample answered, within the last 256
                _log.info("flight software answered streamed sample %d after %.2f s; starting the clock",
                          answered, time.monotonic() - t_start)
                self._seq_offset = answered & 0xFF
                self._stamp_offset_s = answered * ts
                self._first_k = j + 1 - answered
                self.startup_wait_s = time.monotonic() - t_start
                return
            j = max(j + 1, (mono() - t0) // ts_ns)

    def run_realtime(self) -> None:
        """Follow the wall clock until ``duration_s`` or a stop request (see module docstring)."""
        opts, c, rec, frames, plant = self.options, self.counters, self.recorder, self.frames, self.plant
        if opts.wait_for_fcc and not frames.commands_before_samples:
            self._stream_until_answered()
        else:
            if opts.wait_for_fcc:
                self._wait_for_fcc()
            self._seq_offset = frames.realtime_seq_offset()
        ts, n_sub = self.sample_time_s, self.steps_per_sample
        ts_ns = round(ts * 1e9)
        h_ns = round(self.physics_step_s * 1e9)
        spin_ns = round(REALTIME_SPIN_S * 1e9)
        n_samples = self._n_samples()
        rec.physics_point(plant)
        mono = time.monotonic_ns
        k = self._first_k  # the samples before it were streamed with the plant at rest
        t0 = mono() + 1_000_000 - k * ts_ns
        loop_start = time.perf_counter()
        pending: _Pending | None = None  # the last sample sent, until its period ends
        nan = math.nan
        nfields = len(TruthRecorder.SAMPLE_FIELDS)
        while not self._stop:
            deadline = t0 + k * ts_ns
            while True:  # receive until just before the deadline
                remaining = deadline - spin_ns - mono()
                if remaining <= 0:
                    break
                value, rx_ns = frames.receive(remaining * 1e-9)
                if value is None:
                    continue
                # Apply at the physics step at which it arrived: advance to that step first.
                target = min(k * n_sub, -(-(rx_ns - t0) // h_ns))
                if target > plant.step_count:
                    self._step(target - plant.step_count)
                self._apply(value)
                if pending is not None and value.seq == pending.seq and not pending.answered:
                    pending.answered = True
                    c.latency_ns.append(rx_ns - pending.sent_ns)
                    row = pending.row * nfields
                    rec.samples[row + _ANSWERED] = 1.0
                    rec.samples[row + _ANSWER_RX_NS] = rx_ns
                    for i, fin in enumerate(value.fins_rad):
                        rec.samples[row + _CMD_FIN1 + i] = fin
                    self._answered(pending.k * ts)
                else:
                    c.late_answers += 1
            now = mono()
            while now < deadline:
                now = mono()
            if pending is not None and not pending.answered and pending.sent_ns:
                self._miss(pending.k * ts)
            pending = None
            if n_samples is not None and k >= n_samples:
                break
            late_ns = now - deadline
            c.max_deadline_late_us = max(c.max_deadline_late_us, late_ns / 1e3)
            if late_ns > ts_ns // 2:
                c.realtime_slips += 1
                text = f"gyro deadline missed by {late_ns / 1e6:.1f} ms (cycle slip)"
                _log.warning("t = %.2f s: %s", k * ts, text)
                rec.event(k * ts, text)
            if late_ns >= ts_ns:  # skip whole periods, like a gyro that kept its own rate
                skipped = late_ns // ts_ns
                c.realtime_skipped_samples += skipped
                k += skipped
                if n_samples is not None and k >= n_samples:
                    break
            t_s = k * ts
            if k * n_sub > plant.step_count:
                self._step(k * n_sub - plant.step_count)
            self._update_faults(t_s)
            rate, sent, sent_ns, answer_seq = self._send_sample(k, t_s)
            self._device_frames(k, t_s)
            if answer_seq is not None:
                pending = _Pending(k, answer_seq, sent_ns, len(rec.samples) // nfields)
            rec.sample_row(t_s, k, self._seq(k), rate, 1.0 if sent else 0.0, sent_ns if sent else 0, 0.0, 0,
                           nan, nan, nan, nan, 0, self._row_faulty)
            k += 1
            self._report_progress(t_s)
        # bring the physics up to the end of the last sample period
        if k * n_sub > plant.step_count:
            self._step(k * n_sub - plant.step_count)
        self.loop_wall_s = time.perf_counter() - loop_start
        self._report_progress(plant.time_s, force=True)

    def run(self) -> None:
        """Run in the configured time mode, with the garbage collector out of the loop.

        As in the flight software's executive: a generation-2 collection walks
        every object numpy, scipy and cantools brought in and can stall the
        process for over 10 ms, a missed gyro deadline in real time. The loop
        makes no reference cycles, so reference counting frees everything.
        """
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            if self.options.time_mode == "lockstep":
                self.run_lockstep()
            else:
                self.run_realtime()
        finally:
            gc.unfreeze()
            gc.enable()

    # -- results -------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counters, timing and latency (gyro sent -> FIN_CMD received, this side)."""
        c = self.counters
        lat = np.asarray(c.latency_ns, dtype=float) / 1e6
        sim_time_s = self.plant.time_s
        out = {k: v for k, v in asdict(c).items() if k != "latency_ns"}
        out.update({
            "time_mode": self.options.time_mode,
            "sim_time_s": sim_time_s,
            "loop_wall_s": self.loop_wall_s,
            "real_time_factor": sim_time_s / self.loop_wall_s if self.loop_wall_s > 0 else None,
            "startup_wait_s": self.startup_wait_s,
            "round_trip_ms": ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                               "max": float(lat.max()), "n": int(lat.size)} if lat.size else None),
            "can": self.frames.counters(),
            "last_applied_seq": self._last_applied_seq,
        })
        return out

    def meta(self) -> dict[str, Any]:
        return {"options": asdict(self.options), "summary": self.summary(),
                "airframe_config": self.cfg.source, "sample_time_s": self.sample_time_s,
                "physics_step_s": self.physics_step_s, "command_delay_s": self.command_delay_s,
                "fin_limit_rad": self.fin_limit_rad, "with_delay_line": self.command_delay_s > 0}

    def save_trace(self, path: str | Path) -> None:
        self.recorder.save(path, self.meta())


# ---------------------------------------------------------------------------------- command line
def _can_devices(args: argparse.Namespace, cfg: AirframeConfig) -> tuple[SimDeviceLink, str]:
    """The devices as CAN frames on the bus of ``--bus-*`` (chosen as ``hil run`` does when not given)."""
    interface, channel = args.bus_interface, args.bus_channel
    if interface is None:
        interface, default_channel, reason = choose_default_bus()
        channel = channel or default_channel
        _log.info("bus: %s %s (%s)", interface, channel, reason)
    elif channel is None:
        raise ConfigError("--bus-channel is needed with --bus-interface")
    kwargs = {"port": args.bus_port} if args.bus_port is not None and interface == "udp_multicast" else {}
    try:
        frames = DeviceFrames(open_bus(interface, channel, **kwargs))
    except (BusUnavailableError, ValueError) as exc:
        raise BusUnavailableError(f"cannot open the bus: {exc}") from exc
    return frames, f"bus {interface}:{channel}"


def _mavlink_devices(args: argparse.Namespace, cfg: AirframeConfig) -> tuple[SimDeviceLink, str]:
    """The devices as PX4's HIL MAVLink messages to ``--mavlink-url``."""
    from hil.sim_mavlink import MavlinkDeviceFrames  # pymavlink only for this transport
    try:
        frames = MavlinkDeviceFrames(args.mavlink_url, sample_time_s=cfg.timing.sample_time_s,
                                     fin_limit_rad=cfg.actuator.fin_limit_rad)
    except (ValueError, OSError) as exc:
        raise BusUnavailableError(f"cannot open the MAVLink endpoint: {exc}") from exc
    return frames, f"mavlink {args.mavlink_url}"


#: The simulated devices' side of each flight transport (flightsw.devices.transports.TRANSPORTS):
#: ``--transport`` name -> what opens it, giving the devices and the link's name for the log.
SIM_TRANSPORTS = {"can": _can_devices, "mavlink": _mavlink_devices}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="F", help="airframe config (default: configs/airframe.toml)")
    p.add_argument("--scenario", metavar="S",
                   help="take time mode, duration, case, sensor, faults, [sim] and [airframe_overrides] "
                        "from a scenario (path or name in configs/scenarios/); the options below override it")
    p.add_argument("--time-mode", choices=("lockstep", "realtime"),
                   help="lockstep: simulated time, waits for each FIN_CMD; realtime: the wall clock (default lockstep)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--case", metavar="NAME", help="dispersion case: nominal, plus40, minus40, cla+40_cld-40, ...")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override an airframe config value, TOML syntax; repeatable")
    p.add_argument("--gyro-noise-std", type=float, metavar="RAD_S", help="gyro white noise std per sample, rad/s")
    p.add_argument("--gyro-bias", type=float, metavar="RAD_S", help="gyro bias, rad/s")
    p.add_argument("--seed", type=int, help="noise seed (default 0)")
    p.add_argument("--dropout", action="append", default=[], metavar="START:END",
                   help="gyro sends nothing from START to END s of simulated time; repeatable")
    p.add_argument("--fin-cmd-timeout", type=float, metavar="S",
                   help="lockstep: wait this long for each FIN_CMD before counting a miss (default 0.25)")
    p.add_argument("--computational-delay", type=float, metavar="S",
                   help="lockstep: T_d applied by the plant (default the airframe's [timing], 0.015)")
    p.add_argument("--startup-timeout", type=float, metavar="S",
                   help="give up when the flight software is not heard within S s (default 60)")
    p.add_argument("--sched-fifo", type=int, metavar="PRIO",
                   help="run SCHED_FIFO at PRIO 1..99 where permitted (0 = no; real time against a loaded machine)")
    p.add_argument("--gyro-ber", type=float, metavar="P",
                   help="override [faults.gyro].bit_error_rate of the scenario (a bit-error-rate sweep)")
    p.add_argument("--no-wait-for-fcc", action="store_true",
                   help="realtime: start the clock at once instead of when the flight software is heard")
    p.add_argument("--transport", choices=tuple(SIM_TRANSPORTS), default="can",
                   help="can: the ICD's frames on a python-can bus (default); mavlink: PX4-style HIL_SENSOR "
                        "out / HIL_ACTUATOR_CONTROLS in on --mavlink-url")
    p.add_argument("--mavlink-url", metavar="URL", default="udpout:127.0.0.1:4560",
                   help="MAVLink transport: where the flight software listens (default udpout:127.0.0.1:4560)")
    p.add_argument("--bus-interface", metavar="NAME", help="python-can interface (default: automatic, see hil run)")
    p.add_argument("--bus-channel", metavar="CH", help="bus channel (vcan0, a multicast group, ...)")
    p.add_argument("--bus-port", type=int, metavar="N", help="udp_multicast port (default 43113, as flightsw)")
    p.add_argument("--trace", metavar="PATH", default="sim_trace.npz",
                   help="truth trace written at the end and on SIGTERM ('' = none; default sim_trace.npz)")
    p.add_argument("--summary-json", metavar="PATH", help="also write the end-of-run summary as JSON")
    p.add_argument("--progress-fd", type=int, metavar="FD",
                   help="write 'sim_time_s duration_s' lines to this file descriptor (used by hil run)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def options_from_args(args: argparse.Namespace) -> tuple[AirframeConfig, SimOptions]:
    """Airframe config and SimOptions from a scenario plus command-line overrides."""
    from flightsw.app.run import parse_sets

    airframe_overrides: dict[str, Any] = {}
    opts = SimOptions()
    if args.scenario:
        from hil.scenario import load_scenario
        sc = load_scenario(args.scenario)
        airframe_overrides = dict(sc.airframe_overrides)
        opts = SimOptions(
            time_mode=sc.time_mode, duration_s=sc.duration_s, dispersion_case=sc.dispersion_case,
            gyro_noise_std_rad_s=sc.sensor.gyro_noise_std_rad_s, gyro_bias_rad_s=sc.sensor.gyro_bias_rad_s,
            seed=sc.sensor.seed, seed_entropy=tuple(sc.sensor.seed_entropy), plant=sc.plant,
            gyro_dropout_s=sc.gyro_dropout_s, gyro_faults=sc.gyro_faults,
            servo_faults=sc.servo_faults, bus_off=sc.bus_off,
            fin_cmd_timeout_s=sc.sim.fin_cmd_timeout_s,
            not_answering_after_misses=sc.sim.not_answering_after_misses,
            startup_timeout_s=sc.sim.startup_timeout_s, computational_delay_s=sc.sim.computational_delay_s,
            sched_fifo_priority=sc.sim.sched_fifo_priority)
    if args.set:
        from flightsw.base.schema import merged
        airframe_overrides = merged(airframe_overrides, parse_sets(args.set))
    changes = {"time_mode": args.time_mode, "duration_s": args.duration, "dispersion_case": args.case,
               "gyro_noise_std_rad_s": args.gyro_noise_std, "gyro_bias_rad_s": args.gyro_bias,
               "seed": args.seed, "fin_cmd_timeout_s": args.fin_cmd_timeout,
               "computational_delay_s": args.computational_delay, "startup_timeout_s": args.startup_timeout,
               "sched_fifo_priority": args.sched_fifo}
    for key, value in changes.items():
        if value is not None:
            setattr(opts, key, value)
    if args.dropout:
        windows = []
        for item in args.dropout:
            try:
                a, b = (float(x) for x in item.split(":"))
            except ValueError:
                raise ConfigError(f"--dropout {item!r}: expected START:END in seconds") from None
            windows.append((a, b))
        opts.gyro_dropout_s = tuple(windows)
    if args.no_wait_for_fcc:
        opts.wait_for_fcc = False
    if args.gyro_ber is not None:
        if opts.gyro_faults is None:
            raise ConfigError("--gyro-ber: the scenario has no [faults.gyro] window")
        if not 0.0 <= args.gyro_ber <= 0.5:
            raise ConfigError(f"--gyro-ber must be in [0, 0.5], got {args.gyro_ber}")
        import dataclasses
        opts.gyro_faults = dataclasses.replace(opts.gyro_faults, bit_error_rate=args.gyro_ber)
    opts.check()
    from sim.dispersion import case_fractions
    try:
        case_fractions(opts.dispersion_case)
    except ValueError as exc:
        raise ConfigError(f"--case: {exc}") from None
    cfg = load_airframe(args.config, airframe_overrides or None)
    return cfg, opts


class _ProgressOutput:
    """Progress to a file descriptor ('T DURATION' lines, then 'end') or as a line on a tty."""

    def __init__(self, fd: int | None) -> None:
        self._stream = os.fdopen(fd, "w", buffering=1) if fd is not None else None
        self._tty = self._stream is None and sys.stderr.isatty()

    def enabled(self) -> bool:
        return self._stream is not None or self._tty

    def _write(self, text: str) -> None:
        try:
            self._stream.write(text)
        except (BrokenPipeError, OSError, ValueError):
            pass

    def __call__(self, t_s: float, duration_s: float | None) -> None:
        if self._stream is not None:
            self._write(f"{t_s:.3f} {duration_s if duration_s is not None else 'inf'}\n")
        elif self._tty:
            total = f"/{duration_s:.1f}" if duration_s else ""
            print(f"\rhil sim: t = {t_s:.1f}{total} s", end="", file=sys.stderr, flush=True)

    def end(self) -> None:
        """The simulated flight is over (the trace is written next)."""
        if self._stream is not None:
            self._write("end\n")
        elif self._tty:
            print(file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s hil-sim %(levelname)s %(message)s", stream=sys.stderr)
    try:
        cfg, opts = options_from_args(args)
    except ConfigError as exc:
        print(f"hil sim: config error: {exc}", file=sys.stderr)
        return 2
    try:
        frames, link_name = SIM_TRANSPORTS[args.transport](args, cfg)
    except FlightSwError as exc:  # bad options exit 2, a bus or socket that would not open 3
        print(f"hil sim: {exc}", file=sys.stderr)
        return exc.exit_status
    progress = _ProgressOutput(args.progress_fd)
    try:
        node = SimNode(cfg, opts, frames, progress=progress if progress.enabled() else None)
    except ConfigError as exc:
        frames.shutdown()
        print(f"hil sim: config error: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum, frame):  # only sets a flag
        node.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if opts.sched_fifo_priority:
        from flightsw.timing.realtime import apply_realtime
        apply_realtime(opts.sched_fifo_priority, None, False)  # logs what it got; a refusal is no error
    _log.info("%s, case %s, T_s %g s, physics step %g s, T_d in the plant %g s, %s",
              opts.time_mode, opts.dispersion_case, node.sample_time_s, node.physics_step_s,
              node.command_delay_s, link_name)
    status = 0
    try:
        node.run()
    except StartupTimeout as exc:
        _log.error("%s", exc)
        status = 4
    finally:
        progress.end()
        frames.shutdown()
        summary = node.summary()
        if args.trace:
            node.save_trace(args.trace)
        if args.summary_json:
            with open(args.summary_json, "w") as fh:
                json.dump(summary, fh, indent=1, default=str)
    rtf = summary["real_time_factor"]
    _log.info("simulated %.2f s in %.2f s (x%s real time); samples %d sent, %d dropped, %d answered, "
              "%d missed, %d late; rx %s",
              summary["sim_time_s"], summary["loop_wall_s"], f"{rtf:.1f}" if rtf else "-",
              summary["samples_sent"], summary["samples_dropped"], summary["answered"],
              summary["missed_cycles"], summary["late_answers"], json.dumps(summary["can"]))
    return status
