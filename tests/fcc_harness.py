"""Test harness: the real `flightsw run` process on a real bus, with the test playing the gyro."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can

from flightsw.devices.can_bus import open_bus
from flightsw.devices.can_codec import FIN_CMD_ID, GYRO_PITCH_RATE_ID, node_status_id
from flightsw.devices.can_icd import CODEC
from flightsw.devices.can_receiver import FrameReceiver
from flightsw.devices.link import NodeId
from hil.run_commands import SIL_FLIGHT_SETS  # the same overrides as hil run's

REPO = Path(__file__).resolve().parent.parent


def live_rate(k: int) -> float:
    """A gyro at rest that is alive: a zero-mean pattern of 1e-4 rad/s steps, never the same value twice
    in a row (a value frozen while the fins move is a stuck gyro: [gyro_stream].detect_stuck)."""
    return 1e-4 * ((k % 4) - 1.5)


class FlightSoftwareUnderTest:
    """`flightsw run` as a subprocess plus the test's own connection to the bus."""

    def __init__(self, bus_config, tmp_path: Path, *, clock: str = "gyro", sets=(), duration_s=None,
                 log_name: str = "flight.log") -> None:
        self.log_path = tmp_path / log_name
        self.summary_path = tmp_path / "summary.json"
        args = [sys.executable, "-m", "flightsw", "run",
                "--can-interface", bus_config.interface, "--can-channel", bus_config.channel,
                "--clock", clock, "--log", str(self.log_path), "--summary-json", str(self.summary_path)]
        if "port" in bus_config.options:
            args += ["--set", f"bus.udp_port={bus_config.options['port']}"]
        for s in (*SIL_FLIGHT_SETS, *sets):
            args += ["--set", s]
        if duration_s is not None:
            args += ["--duration", str(duration_s)]
        self.bus = open_bus(bus_config.interface, bus_config.channel, **bus_config.options)
        self.checker = FrameReceiver((FIN_CMD_ID, node_status_id(NodeId.FCC)))
        self.proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.fin_cmds: list[tuple[float, tuple, int]] = []  # (t, fins, seq)
        self._wait_up()

    def _wait_up(self, timeout_s: float = 30.0) -> None:
        fcc_status = node_status_id(NodeId.FCC)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = self.bus.recv(0.1)
            if msg is not None and msg.arbitration_id == fcc_status:
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"flightsw exited early: {self.proc.communicate()}")
        raise TimeoutError("flightsw did not announce itself on the bus")

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def send_gyro(self, rate_rad_s: float, seq: int, **flags) -> None:
        self.send_raw(GYRO_PITCH_RATE_ID, CODEC.encode_gyro_pitch_rate(rate_rad_s, seq & 0xFF, **flags))

    def recv_fin_cmd(self, timeout_s: float, seq: int | None = None):
        """Next valid FIN_CMD (with ``seq`` if given) within the timeout, else None."""
        end = time.monotonic() + timeout_s
        while True:
            remaining = end - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.bus.recv(remaining)
            if msg is None:
                return None
            if msg.arbitration_id != FIN_CMD_ID:
                continue
            frame = self.checker.accept(msg.arbitration_id, msg.data)
            if frame is None:
                continue  # a repeated neutral command with the same seq counts as stale here
            self.fin_cmds.append((time.monotonic(), frame.fins_rad, frame.seq))
            if seq is None or frame.seq == (seq & 0xFF):
                return frame

    def play_lockstep(self, n: int, rate_of=lambda k: 0.0, timeout_s: float = 2.0) -> list:
        """Send samples 0..n-1, each only after the FIN_CMD answering the previous one."""
        answers = []
        for k in range(n):
            self.send_gyro(rate_of(k), k)
            frame = self.recv_fin_cmd(timeout_s, seq=k)
            assert frame is not None, f"no FIN_CMD answered sample {k}"
            answers.append(frame)
        return answers

    def pending(self) -> list:
        """FIN_CMD frames (raw, unchecked) already queued, without waiting."""
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.arbitration_id == FIN_CMD_ID:
                out.append((time.monotonic(), CODEC.decode_fin_frame(msg.data)))
        return out

    def drain(self, duration_s: float) -> list:
        """Collect FIN_CMD frames (raw, unchecked) for a while."""
        out = []
        end = time.monotonic() + duration_s
        while (remaining := end - time.monotonic()) > 0:
            msg = self.bus.recv(remaining)
            if msg is not None and msg.arbitration_id == FIN_CMD_ID:
                out.append((time.monotonic(), CODEC.decode_fin_frame(msg.data)))
        return out

    def drain_until_exit(self, timeout_s: float = 20.0) -> list:
        """Collect FIN_CMD frames until the process has exited, and a little after."""
        out = []
        end = time.monotonic() + timeout_s
        while self.proc.poll() is None and time.monotonic() < end:
            out += self.drain(0.05)
        return out + self.drain(0.1)

    def stop(self, sig=signal.SIGTERM, timeout_s: float = 20.0) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        return self.proc.returncode, out, err

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
        self.bus.shutdown()

