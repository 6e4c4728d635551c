"""The simulator's record of a run: its truth trace and its counters.

:class:`TruthRecorder` keeps the body state at the physics step and one row per
gyro sample (value sent, answer, latency) in ``array('d')`` buffers and writes
them to an ``.npz`` file; :func:`load_trace` reads one back. :class:`SimCounters`
are the run's counts (samples sent, dropped, answered, missed, faults applied),
the end-of-run summary's core.
"""

from __future__ import annotations

import json
import os
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.plant import Plant

__all__ = ["TruthRecorder", "SimCounters", "load_trace", "ANSWERED", "ANSWER_RX_NS", "CMD_FIN1", "SENT",
           "SENT_NS", "NFIELDS"]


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
        """Record the plant's time, body pitch, pitch rate and fin positions (one physics step).

        Parameters
        ----------
        plant : Plant
            The simulated airframe and actuators.
        """
        s = plant.state
        f = plant.fin_positions_rad
        self.physics.extend((plant.time_s, s[2], s[3], f[0], f[1], f[2], f[3]))

    def sample_row(self, *values: float) -> None:
        """Append one gyro sample's row.

        Parameters
        ----------
        *values : float
            One value per name of `SAMPLE_FIELDS`, in its order.
        """
        self.samples.extend(values)

    def event(self, t_s: float, text: str) -> None:
        """Record a warning (a fault starting, the flight software silent, a cycle slip).

        Parameters
        ----------
        t_s : float
            Simulated time, s.
        text : str
            What happened.
        """
        self.events.append((t_s, text))

    def save(self, path: str | Path, meta: dict[str, Any]) -> None:
        """Write the trace as ``.npz`` (atomically: a reader never sees half a file).

        Parameters
        ----------
        path : str or Path
            The file; ``load_trace`` reads it back.
        meta : dict
            The run's options and summary, stored as JSON beside the arrays (with the events).
        """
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


#: Columns of a sample row the loops fill in after the row is written (an answer, a delayed send).
ANSWERED = TruthRecorder.SAMPLE_FIELDS.index("answered")
ANSWER_RX_NS = TruthRecorder.SAMPLE_FIELDS.index("answer_rx_ns")
CMD_FIN1 = TruthRecorder.SAMPLE_FIELDS.index("cmd_fin1_rad")
SENT = TruthRecorder.SAMPLE_FIELDS.index("sent")
SENT_NS = TruthRecorder.SAMPLE_FIELDS.index("sent_ns")
NFIELDS = len(TruthRecorder.SAMPLE_FIELDS)


def load_trace(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a truth trace written by ``hil sim``.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file (``hil sim --trace``).

    Returns
    -------
    (meta, arrays) : tuple
        ``meta``: the run's options, summary and events. ``arrays``: ``t_s``,
        ``theta_rad``, ``omega_rad_s``, ``fins_rad`` (n, 4) at the physics
        step, and ``sample_*`` per gyro sample (see ``TruthRecorder.SAMPLE_FIELDS``).
    """
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta_json"]))
        arrays = {k: data[k] for k in data.files if k != "meta_json"}
    return meta, arrays


@dataclass
class SimCounters:
    """What the simulator counted during a run (the summary's core; see ``hil sim``'s summary)."""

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
