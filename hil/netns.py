"""Run programs inside a fresh private network namespace (icd.md network rule).

python-can's udp_multicast bus cannot be bound to loopback, so the simulator,
the flight software and the tests that use it run in a namespace made with
``unshare``: only ``lo`` exists there, it is brought up and given a route for
the IPv4 multicast range, and nothing sent can leave the machine.

Like ``ip netns exec``, the command also gets its own mount namespace with
sysfs remounted, so that /sys/class/net shows the namespace's interfaces and
not the host's. tools/netns-run is the same thing for the shell.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Sequence

from flightsw.devices.can_bus import private_network_namespace

__all__ = ["NETNS_ENV_VAR", "SETUP_SCRIPT", "isolated_command", "reexec_in_private_netns"]

#: Set in the environment of a program re-executed into a namespace, so that a
#: namespace that still is not private fails instead of re-executing forever.
NETNS_ENV_VAR = "DMPFC_PRIVATE_NETNS"

#: Shell run first inside the namespace; the command follows as "$@".
SETUP_SCRIPT = (
    "ip link set lo up && ip route add 224.0.0.0/4 dev lo && "
    "{ mount -t sysfs sysfs /sys 2>/dev/null || "
    "echo 'netns: /sys not remounted; /sys/class/net still lists the host interfaces' >&2; } && "
    'exec "$@"'
)


def _unshare_prefix() -> list[str]:
    prefix = ["unshare", "--net", "--mount"]
    if os.geteuid() != 0:
        # Unprivileged: a user namespace grants the capabilities inside it.
        prefix.append("--map-root-user")
    return prefix


def isolated_command(argv: Sequence[str]) -> list[str]:
    """The command line that runs ``argv`` in a new private network namespace.

    Parameters
    ----------
    argv : sequence of str
        Program and arguments, e.g. ``[sys.executable, "-m", "pytest"]``.

    Returns
    -------
    list of str
        ``unshare --net --mount [--map-root-user] sh -c SETUP_SCRIPT sh argv...``
    """
    argv = list(argv)
    if not argv or not all(isinstance(arg, str) for arg in argv):
        raise ValueError(f"argv must be a non-empty sequence of str, got {argv!r}")
    return [*_unshare_prefix(), "sh", "-c", SETUP_SCRIPT, "sh", *argv]


def _probe_unshare() -> None:
    """Fail with a clear message when namespaces cannot be created here."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        raise RuntimeError("a private network namespace needs `unshare` (util-linux) and `ip` (iproute2) on PATH")
    probe = subprocess.run(
        isolated_command(["true"]), capture_output=True, text=True, timeout=10, check=False
    )
    if probe.returncode != 0:
        raise RuntimeError(
            "cannot create a private network namespace here (unshare -n not permitted?): "
            + (probe.stderr.strip() or f"exit status {probe.returncode}")
            + ". Run as root, allow unprivileged user namespaces, or bring up vcan0 (tools/vcan-up.sh)."
        )


def reexec_in_private_netns() -> None:
    """Re-execute this Python program in a private network namespace, if not already in one.

    Returns only when the process already is in a private namespace (only
    ``lo``); otherwise replaces the process via ``os.execvp``.

    Raises
    ------
    RuntimeError
        The namespace cannot be created, or a re-executed program still is
        not isolated (loop guard, `NETNS_ENV_VAR`).
    """
    if private_network_namespace():
        return
    if os.environ.get(NETNS_ENV_VAR):
        raise RuntimeError(
            f"{NETNS_ENV_VAR} is set, so this program was already re-executed into a private "
            "network namespace, yet interfaces other than lo are visible; refusing to loop"
        )
    _probe_unshare()
    os.environ[NETNS_ENV_VAR] = "1"
    # sys.orig_argv keeps interpreter options such as -m, so `python -m pkg` comes back as itself.
    command = isolated_command([sys.executable, *sys.orig_argv[1:]])
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvp(command[0], command)
