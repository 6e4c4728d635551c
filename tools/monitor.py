#!/usr/bin/env python3
"""Ground-side monitor for the pitch-axis flight software, over MAVLink.

Connects like a ground station (by default it listens where the FCC's
``udpout:127.0.0.1:14550`` sends), shows live pitch, reference, fins, mode and
loop timing in the terminal, sets parameters, sends commands, and records a
``.tlog`` (8-byte big-endian microsecond timestamp + the raw packet, both
directions) that pymavlink's ``mavlogdump.py`` reads.

Examples::

    tools/monitor.py                                  # live view until Ctrl-C
    tools/monitor.py --url /dev/ttyUSB0 --baud 57600  # over a telemetry radio
    tools/monitor.py --once --params                  # one status block and the parameter list
    tools/monitor.py --set PITCH_REF_RAD=0.05 --arm --duration 10 --tlog flight.tlog
    tools/monitor.py --key fcc_signing.key --disarm --once

Exit status: 0 done; 1 a parameter set was refused or a command not
accepted; 2 usage error; 3 no flight computer heard within --timeout.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 framing

from pymavlink import mavutil  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from flightsw.ground.params import MAV_PARAM_TYPE_INT32, param_of_value_field, param_to_wire  # noqa: E402
from flightsw.ground.signing import install_signing, load_signing_key  # noqa: E402

mavlink = mavutil.mavlink
MODES = {0: "BOOT", 1: "STANDBY", 2: "ACTIVE", 3: "FAILSAFE"}
RESULTS = {mavlink.MAV_RESULT_ACCEPTED: "ACCEPTED", mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
           "TEMPORARILY_REJECTED", mavlink.MAV_RESULT_DENIED: "DENIED",
           mavlink.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED", mavlink.MAV_RESULT_FAILED: "FAILED"}
SEVERITY = {0: "EMERG", 1: "ALERT", 2: "CRIT", 3: "ERROR", 4: "WARN", 5: "NOTICE", 6: "INFO",
            7: "DEBUG"}
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
REPLY_TIMEOUT_S = 2.0
RETRIES = 3


class TlogWriter:
    """Appends packets in the .tlog layout mavutil/mavlogdump read."""

    def __init__(self, path: str) -> None:
        self.fh = open(path, "wb")

    def write(self, msg) -> None:
        usec = int(time.time() * 1e6) & ~3
        self.fh.write(struct.pack(">Q", usec) + bytes(msg.get_msgbuf()))

    def close(self) -> None:
        self.fh.close()


class VehicleView:
    """The newest value of everything the FCC reports."""

    def __init__(self) -> None:
        self.heartbeat = None
        self.heartbeat_at = 0.0
        self.attitude = None
        self.sys_status = None
        self.actuators = None
        self.named: dict[str, float] = {}
        self.params: dict[str, tuple[int, float, int]] = {}  # name: (index, value, type)
        self.param_count = None
        self.texts: list[str] = []
        self._chunks: dict[int, list[bytes]] = {}
        self.messages = 0

    def update(self, msg) -> None:
        self.messages += 1
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.heartbeat, self.heartbeat_at = msg, time.monotonic()
        elif kind == "ATTITUDE":
            self.attitude = msg
        elif kind == "SYS_STATUS":
            self.sys_status = msg
        elif kind == "ACTUATOR_OUTPUT_STATUS":
            self.actuators = msg
        elif kind in ("NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"):
            self.named[_text(msg.name)] = msg.value
        elif kind == "PARAM_VALUE":
            value = msg.param_value
            if msg.param_type == MAV_PARAM_TYPE_INT32:  # byte-wise, as AUTOPILOT_VERSION declares
                value = float(param_of_value_field(value))
            self.params[_text(msg.param_id)] = (msg.param_index, value, msg.param_type)
            self.param_count = msg.param_count
        elif kind == "STATUSTEXT":
            self._statustext(msg)

    def _statustext(self, msg) -> None:
        text = msg.text.encode() if isinstance(msg.text, str) else bytes(msg.text)
        if msg.id == 0:
            self._add_text(msg.severity, text)
            return
        parts = self._chunks.setdefault(msg.id, [])
        parts.append(text)
        if len(text) < 50:  # the last chunk is the one shorter than 50 bytes
            self._add_text(msg.severity, b"".join(self._chunks.pop(msg.id)))

    def _add_text(self, severity: int, text: bytes) -> None:
        line = f"[{SEVERITY.get(severity, severity)}] {text.rstrip(bytes(1)).decode('utf-8', 'replace')}"
        self.texts = (self.texts + [line])[-5:]

    def block(self) -> str:
        """The status block, a few lines."""
        hb = self.heartbeat
        if hb is None:
            return "waiting for the flight computer's HEARTBEAT ..."
        armed = "armed" if hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"
        age = time.monotonic() - self.heartbeat_at
        lines = [f"FCC sys {hb.get_srcSystem()} comp {hb.get_srcComponent()}  mode "
                 f"{MODES.get(hb.custom_mode, hb.custom_mode)} ({armed})  heartbeat {age:.1f} s ago"]
        att, n = self.attitude, self.named
        if att is not None:
            lines.append(f"pitch {att.pitch:+.4f} rad  rate {att.pitchspeed:+.4f} rad/s  "
                         f"ref {n.get('pitch_ref', math.nan):+.4f} rad  "
                         f"err {n.get('pitch_err', math.nan):+.4f} rad")
        if self.actuators is not None:
            a = self.actuators.actuator
            meas = (" ".join(f"{v:+.4f}" for v in a[4:8]) if self.actuators.active & 0xF0
                    else "(no FIN_POS)")
            lines.append(f"fins cmd {' '.join(f'{v:+.4f}' for v in a[:4])}  meas {meas} rad")
        load = self.sys_status.load / 10.0 if self.sys_status is not None else math.nan
        gyro = "-"
        if self.sys_status is not None:
            gyro = "ok" if self.sys_status.onboard_control_sensors_health & 1 else "UNHEALTHY"
        lines.append(f"loop  exec {n.get('ctl_exec', math.nan):.0f} us (max "
                     f"{n.get('ctl_exmax', math.nan):.0f})  period error "
                     f"{n.get('ctl_perr', math.nan):+.0f} us (max {n.get('ctl_pemax', math.nan):.0f})  "
                     f"load {load:.1f} %  slips {n.get('slips', '-')}  overruns "
                     f"{n.get('overruns', '-')}  gyro {gyro}")
        lines.append(f"link  ground-link exec {n.get('gl_exec', math.nan):.0f} us  rx bad "
                     f"{n.get('gl_rx_bad', '-')}  unsigned {n.get('gl_unsign', '-')}  bad sig "
                     f"{n.get('gl_badsig', '-')}  tx dropped {n.get('gl_txdrop', '-')}")
        lines.extend(self.texts)
        return "\n".join(lines)


class Monitor:
    def __init__(self, args) -> None:
        self.conn = mavutil.mavlink_connection(args.url, baud=args.baud, source_system=GCS_SYSTEM,
                                               source_component=GCS_COMPONENT, dialect="common",
                                               autoreconnect=False)
        self.conn.mav.robust_parsing = True
        self.signing = None
        if args.key:
            self.signing = install_signing(self.conn.mav, load_signing_key(args.key),
                                           accept_unsigned_ids=())
        self.tlog = TlogWriter(args.tlog) if args.tlog else None
        if self.tlog is not None:
            self.conn.mav.set_send_callback(lambda msg: self.tlog.write(msg))
        self.view = VehicleView()
        self.target = (1, 1)

    def pump(self, timeout_s: float):
        """Receive for up to ``timeout_s``; returns the messages seen."""
        end = time.monotonic() + timeout_s
        seen = []
        while True:
            left = end - time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=max(left, 0.0))
            if msg is not None and msg.get_type() != "BAD_DATA":
                if self.tlog is not None:
                    self.tlog.write(msg)
                self.view.update(msg)
                seen.append(msg)
            if left <= 0:
                return seen

    def wait_for(self, predicate, timeout_s: float):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for msg in self.pump(min(0.05, max(end - time.monotonic(), 0.0))):
                if predicate(msg):
                    return msg
        return None

    def wait_heartbeat(self, timeout_s: float) -> bool:
        if self.view.heartbeat is None:
            self.wait_for(lambda m: m.get_type() == "HEARTBEAT", timeout_s)
        hb = self.view.heartbeat
        if hb is not None:
            self.target = (hb.get_srcSystem(), hb.get_srcComponent())
        return hb is not None

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET and report; True if the FCC took the value."""
        if name not in self.view.params and self._param_read(name) is None:
            print(f"{name}: no such parameter (no PARAM_VALUE)")
            return False
        ptype = self.view.params[name][2]
        for _ in range(RETRIES):
            wire = param_to_wire(value) if ptype == MAV_PARAM_TYPE_INT32 else value
            self.conn.mav.param_set_send(*self.target, name.encode(), wire, ptype)
            reply = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                                  and _text(m.param_id) == name, REPLY_TIMEOUT_S)
            if reply is not None:
                got = self.view.params.get(name, (0, reply.param_value))[1]
                ok = math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-9)
                print(f"{name} = {got:g}" if ok else
                      f"{name} refused: stays {got:g} (asked {value:g})")
                return ok
        print(f"{name}: no answer to PARAM_SET")
        return False

    def _param_read(self, name: str):
        for _ in range(RETRIES):
            self.conn.mav.param_request_read_send(*self.target, name.encode(), -1)
            reply = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                                  and _text(m.param_id) == name, REPLY_TIMEOUT_S)
            if reply is not None:
                return reply
        return None

    def command(self, command: int, *params: float) -> bool:
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(RETRIES):
            self.conn.mav.command_long_send(*self.target, command, attempt, *p)
            ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                REPLY_TIMEOUT_S)
            if ack is not None:
                name = mavlink.enums["MAV_CMD"][command].name
                extra = f" (reason {ack.result_param2})" if ack.result_param2 else ""
                print(f"{name}: {RESULTS.get(ack.result, ack.result)}{extra}")
                return ack.result == mavlink.MAV_RESULT_ACCEPTED
        print(f"command {command}: no COMMAND_ACK")
        return False

    def param_list(self, timeout_s: float) -> bool:
        self.view.params.clear()
        self.conn.mav.param_request_list_send(*self.target)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.05)
            if self.view.param_count is not None and len(self.view.params) >= self.view.param_count:
                break
        for name, (index, value, _) in sorted(self.view.params.items(), key=lambda kv: kv[1][0]):
            print(f"  {index:3d} {name:<16} {value:g}")
        return self.view.param_count is not None and len(self.view.params) == self.view.param_count

    def close(self) -> None:
        if self.tlog is not None:
            self.tlog.close()
        self.conn.close()


def _text(field) -> str:
    if isinstance(field, bytes):
        field = field.decode("ascii", "replace")
    return field.rstrip("\x00")


def _assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected PARAM=NUMBER, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--url", default="udpin:127.0.0.1:14550",
                   help="MAVLink endpoint (default: listen where the FCC sends): "
                        "udpin:HOST:PORT, udpout:HOST:PORT, /dev/ttyUSB0 ...")
    p.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    p.add_argument("--key", metavar="FILE", help="MAVLink 2 signing key file (mode 0600)")
    p.add_argument("--tlog", metavar="PATH", help="record all traffic to this .tlog")
    p.add_argument("--set", action="append", default=[], type=_assignment, metavar="PARAM=VALUE",
                   help="set a parameter (repeatable)")
    p.add_argument("--arm", action="store_true", help="arm: active control once the gyro is good")
    p.add_argument("--disarm", action="store_true", help="disarm: standby, fins neutral")
    p.add_argument("--mode", choices=("standby", "active"), help="MAV_CMD_DO_SET_MODE")
    p.add_argument("--params", action="store_true", help="print the full parameter list")
    p.add_argument("--once", action="store_true", help="print one status block and exit")
    p.add_argument("--duration", type=float, metavar="S", help="refresh for S seconds, then exit")
    p.add_argument("--interval", type=float, default=0.25, metavar="S",
                   help="refresh interval (default 0.25 s)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="give up when no HEARTBEAT comes within S (default 10)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.arm and args.disarm:
        print("monitor: --arm and --disarm exclude each other", file=sys.stderr)
        return 2
    monitor = Monitor(args)
    ok = True
    try:
        if not monitor.wait_heartbeat(args.timeout):
            print(f"monitor: no HEARTBEAT on {args.url} within {args.timeout:g} s", file=sys.stderr)
            return 3
        if args.params:
            ok &= monitor.param_list(args.timeout)
        for name, value in args.set:
            ok &= monitor.set_param(name, value)
        if args.arm or args.disarm:
            ok &= monitor.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if args.arm else 0.0)
        if args.mode:
            ok &= monitor.command(mavlink.MAV_CMD_DO_SET_MODE,
                                  float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                  1.0 if args.mode == "standby" else 2.0)
        if args.once:
            monitor.pump(0.2)  # texts that explain the answers (STATUSTEXT) may trail them
            monitor.wait_for(lambda m: m.get_type() == "ATTITUDE", 2.0)
            print(monitor.view.block())
        else:
            end = None if args.duration is None else time.monotonic() + args.duration
            clear = "\x1b[H\x1b[J" if sys.stdout.isatty() else ""
            while end is None or time.monotonic() < end:
                monitor.pump(args.interval)
                print(clear + monitor.view.block() + ("" if clear else "\n"), flush=True)
        if monitor.signing is not None:
            s = monitor.signing
            print(f"signing: {s.unsigned_rejected} unsigned and {s.bad_signature_rejected} badly "
                  f"signed messages dropped")
    except KeyboardInterrupt:
        pass
    finally:
        monitor.close()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
