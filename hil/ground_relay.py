"""The ground link of a SIL flight, carried out of ``hil run``'s private network namespace.

A udp_multicast bus needs a private network namespace (hil.netns), and a
ground station on the host cannot reach a UDP port inside one. Network
namespaces do not separate filesystem Unix sockets, so two relays carry the
datagrams through a pair of AF_UNIX SOCK_DGRAM sockets in a temporary
directory::

    ground station (host) <-UDP-> host-side relay <-unix-> namespace-side relay <-UDP-> flightsw
                                  (started by hil run        (started by hil run
                                   before the re-exec)        inside; flightsw gets
                                                              udpout:127.0.0.1:PORT)

Each relay is one select loop: a datagram read on one side is sent, whole,
on the other, and counted (forwarded, or dropped when the other side is not
there yet or its buffer is full). ``udpout`` sends to a fixed address and
takes answers from anyone; ``udpin`` listens and answers the last sender.
A relay ends when its stop pipe closes (the ``hil run`` that started it has
ended, whatever way) or on SIGTERM/SIGINT, and then writes its counts as JSON.

Run by ``hil run --mavlink``; ``python -m hil.ground_relay --help`` for the options.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from flightsw.base.errors import EXIT_CANNOT_START, EXIT_OK, ConfigError, FlightSwError

__all__ = ["RELAY_DIR_ENV", "RELAY_PID_ENV", "RelayStartError", "relay", "start_host_side", "start_netns_side",
           "stop_host_side", "udp_endpoint", "main"]

#: Set by the host-side start for the re-executed ``hil run``: the directory of the unix sockets
#: and the host-side relay's pid (asked for its counts at the end).
RELAY_DIR_ENV = "HIL_GROUND_RELAY_DIR"
RELAY_PID_ENV = "HIL_GROUND_RELAY_PID"
HOST_SOCKET, NETNS_SOCKET, HOST_COUNTS = "host.sock", "netns.sock", "host_counts.json"
MAX_DATAGRAM = 65535
START_TIMEOUT_S = 20.0


class _Stop(Exception):
    """Raised by the signal handler: leave the loop, write the counts (a way out, not an error)."""


class RelayStartError(FlightSwError, OSError):
    """A relay process did not start (its "ready" line did not come): the run cannot start."""


def udp_endpoint(url: str) -> tuple[str, str, int]:
    """``udpout:HOST:PORT`` / ``udpin:HOST:PORT`` / ``udp:HOST:PORT`` -> (kind, host, port).

    Parameters
    ----------
    url : str
        The UDP URL (``udpin`` may give port 0: any free port).

    Returns
    -------
    (kind, host, port) : tuple
        ``kind`` is "udpout" or "udpin".

    Raises
    ------
    ConfigError
        Not a UDP URL of that form (a ValueError).
    """
    kind, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udpout", "udpin", "udp") or not host or not port.isdigit() or int(port) > 65535:
        raise ConfigError(f"{url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    kind = "udpin" if kind == "udp" else kind
    if kind == "udpout" and int(port) == 0:
        raise ConfigError(f"{url!r}: udpout needs a port")
    return kind, host, int(port)


def _open_udp(url: str) -> tuple[socket.socket, tuple[str, int] | None]:
    kind, host, port = udp_endpoint(url)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if kind == "udpin":
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        dest = None
    else:
        sock.bind(("127.0.0.1" if host.startswith("127.") else "", 0))
        dest = (host, port)
    sock.setblocking(False)
    return sock, dest


def relay(udp_url: str, unix_bind: str, unix_peer: str, *, stop_fd: int | None = None,
          on_ready=None) -> dict[str, int]:
    """Forward datagrams between a UDP endpoint and a unix socket pair until stopped.

    Parameters
    ----------
    udp_url : str
        ``udpout:HOST:PORT`` or ``udpin:HOST:PORT`` (see `udp_endpoint`).
    unix_bind : str
        Path of this relay's unix datagram socket (created; removed at the end).
    unix_peer : str
        Path of the other relay's socket, where UDP datagrams go.
    stop_fd : int, optional
        A pipe's read end: end when it is readable (EOF: its writer has gone).
    on_ready : callable(int), optional
        Called with the local UDP port once both sockets are open.

    Returns
    -------
    dict of str to int
        ``to_unix`` / ``to_udp``: datagrams forwarded each way; ``dropped_to_unix`` /
        ``dropped_to_udp``: not forwarded (the other side absent, no UDP peer yet, a full buffer).
    """
    counts = dict.fromkeys(("to_unix", "to_udp", "dropped_to_unix", "dropped_to_udp"), 0)
    listen = udp_endpoint(udp_url)[0] == "udpin"
    udp, dest = _open_udp(udp_url)
    unix = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        Path(unix_bind).unlink(missing_ok=True)
        unix.bind(unix_bind)
        unix.setblocking(False)
        if on_ready is not None:
            on_ready(udp.getsockname()[1])
        watched: list = [udp, unix] + ([stop_fd] if stop_fd is not None else [])
        while True:
            ready, _, _ = select.select(watched, [], [])
            if stop_fd is not None and stop_fd in ready:
                break
            if udp in ready:
                try:
                    data, sender = udp.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, ConnectionRefusedError):
                    data = b""  # an ICMP error of an earlier send, or nothing after all
                else:
                    if listen:
                        dest = sender  # udpin answers the last sender
                if data:
                    try:
                        unix.sendto(data, unix_peer)
                        counts["to_unix"] += 1
                    except OSError:  # the other relay not there (yet), or its buffer full
                        counts["dropped_to_unix"] += 1
            if unix in ready:
                try:
                    data = unix.recv(MAX_DATAGRAM)
                except BlockingIOError:
                    continue
                if dest is None:
                    counts["dropped_to_udp"] += 1
                    continue
                try:
                    udp.sendto(data, dest)
                    counts["to_udp"] += 1
                except OSError:
                    counts["dropped_to_udp"] += 1
    except _Stop:
        pass
    finally:
        udp.close()
        unix.close()
        Path(unix_bind).unlink(missing_ok=True)
    return counts


# ---------------------------------------------------------------------------------- starting them
def _command(udp_url: str, unix_bind: Path, unix_peer: Path, stop_fd: int, counts: Path) -> list[str]:
    return [sys.executable, "-m", "hil.ground_relay", "--udp", udp_url, "--unix-bind", str(unix_bind),
            "--unix-peer", str(unix_peer), "--stop-fd", str(stop_fd), "--counts-json", str(counts)]


def _start(cmd_args: tuple, stop_read: int, extra: tuple[str, ...] = ()) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([*_command(*cmd_args), *extra], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            pass_fds=(stop_read,))
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
    line = proc.stdout.readline().split() if ready else []
    proc.stdout.close()
    if len(line) != 2 or line[0] != b"ready":
        proc.kill()
        proc.wait()
        raise RelayStartError(f"the ground-link relay did not start within {START_TIMEOUT_S:g} s")
    return proc, int(line[1])


def start_host_side(url: str) -> None:
    """Before ``hil run`` re-executes into a namespace: the relay on the host's side of ``url``.

    Its stop pipe's write end stays open, inheritable, in this process and
    so in the re-executed one: the relay ends when that ``hil run`` ends.
    Sets `RELAY_DIR_ENV` and `RELAY_PID_ENV` for the re-executed program.

    Parameters
    ----------
    url : str
        The ground station's UDP URL on the host (e.g. ``udpout:127.0.0.1:14550``).

    Raises
    ------
    RelayStartError or OSError
        The relay could not start (its UDP port taken, ...).
    """
    directory = Path(tempfile.mkdtemp(prefix="hil-gcs-"))
    stop_read, stop_write = os.pipe()
    try:
        proc, _ = _start((url, directory / HOST_SOCKET, directory / NETNS_SOCKET, stop_read,
                          directory / HOST_COUNTS), stop_read, ("--remove-on-eof", str(directory)))
    except OSError:
        shutil.rmtree(directory, ignore_errors=True)
        raise
    finally:
        os.close(stop_read)
    os.set_inheritable(stop_write, True)  # kept across exec: closed when hil run ends
    os.environ[RELAY_DIR_ENV] = str(directory)
    os.environ[RELAY_PID_ENV] = str(proc.pid)


def start_netns_side(directory: str, counts_path: Path) -> tuple[subprocess.Popen, int, str]:
    """Inside the namespace: the relay between a loopback UDP port and the host side's socket.

    Parameters
    ----------
    directory : str
        The host side's directory (`RELAY_DIR_ENV`).
    counts_path : Path
        Where it writes its counts when stopped.

    Returns
    -------
    (process, stop_write_fd, flight_url) : tuple
        Stop it by closing ``stop_write_fd`` (or SIGTERM); ``flight_url`` is what
        ``flightsw run --mavlink`` gets (``udpout:127.0.0.1:PORT``).

    Raises
    ------
    RelayStartError or OSError
        It could not start.
    """
    d = Path(directory)
    stop_read, stop_write = os.pipe()
    try:
        proc, port = _start(("udpin:127.0.0.1:0", d / NETNS_SOCKET, d / HOST_SOCKET, stop_read, counts_path),
                            stop_read)
    except OSError:
        os.close(stop_write)
        raise
    finally:
        os.close(stop_read)
    return proc, stop_write, f"udpout:127.0.0.1:{port}"


def stop_host_side(timeout_s: float = 5.0) -> dict | None:
    """At the end of the re-executed ``hil run``: stop the host-side relay and read its counts.

    Parameters
    ----------
    timeout_s : float, optional
        How long to wait for its counts.

    Returns
    -------
    dict or None
        Its counts (see `relay`), or None when there is none or it did not answer.
    """
    directory, pid = os.environ.get(RELAY_DIR_ENV), os.environ.get(RELAY_PID_ENV)
    if not directory or not pid:
        return None
    counts_path = Path(directory) / HOST_COUNTS
    try:
        os.kill(int(pid), signal.SIGTERM)
    except (ProcessLookupError, ValueError):
        pass
    end = time.monotonic() + timeout_s
    counts = None
    while time.monotonic() < end:
        try:
            counts = json.loads(counts_path.read_text())
            break
        except (OSError, ValueError):
            time.sleep(0.02)
    shutil.rmtree(directory, ignore_errors=True)
    return counts


# ---------------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """``python -m hil.ground_relay``: one relay (started by ``hil run --mavlink``).

    Parameters
    ----------
    argv : list of str, optional
        Default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 when stopped, 3 when a socket could not be opened.
    """
    p = argparse.ArgumentParser(prog="python -m hil.ground_relay",
                                description="Forward datagrams between a UDP endpoint and a unix socket "
                                            "(hil run --mavlink; see hil/ground_relay.py).")
    p.add_argument("--udp", required=True, metavar="URL", help="udpout:HOST:PORT or udpin:HOST:PORT")
    p.add_argument("--unix-bind", required=True, metavar="PATH", help="this relay's unix datagram socket")
    p.add_argument("--unix-peer", required=True, metavar="PATH", help="the other relay's socket")
    p.add_argument("--stop-fd", type=int, metavar="FD", help="end when this pipe is readable (EOF)")
    p.add_argument("--counts-json", metavar="PATH", help="write the counts here at the end")
    p.add_argument("--remove-on-eof", metavar="DIR",
                   help="remove DIR when the stop pipe closes (nobody is left to read the counts)")
    args = p.parse_args(argv)
    signalled = []

    def on_signal(signum, frame):
        signalled.append(signum)
        raise _Stop

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    def ready(port: int) -> None:
        print(f"ready {port}", flush=True)

    try:
        counts = relay(args.udp, args.unix_bind, args.unix_peer, stop_fd=args.stop_fd, on_ready=ready)
    except (OSError, ValueError) as exc:
        print(f"hil ground relay: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    if args.remove_on_eof and not signalled:
        shutil.rmtree(args.remove_on_eof, ignore_errors=True)
    elif args.counts_json:
        tmp = Path(args.counts_json + ".tmp")
        tmp.write_text(json.dumps(counts))
        os.replace(tmp, args.counts_json)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
