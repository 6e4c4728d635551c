#!/usr/bin/env bash
# Bring up the virtual SocketCAN interface vcan0 (needs root and kernel CAN).
#
#   sudo tools/vcan-up.sh [NAME]      # default NAME = vcan0
#
# With vcan0 present, flightsw.devices.can_bus.choose_default_bus() and the tests use
# socketcan on it instead of udp_multicast in a private namespace.
set -euo pipefail

name=${1:-vcan0}

if [[ -e /sys/class/net/$name ]]; then
    ip link set up "$name"
    echo "$name is up"
    exit 0
fi

if ! modprobe vcan 2>/dev/null && [[ ! -d /sys/module/vcan ]]; then
    cat >&2 <<MSG
${0##*/}: the kernel has no vcan module (no SocketCAN support here, or modprobe not permitted).
Use python-can's udp_multicast bus in a private network namespace instead:
    tools/netns-run <command>
MSG
    exit 1
fi

if ! ip link add dev "$name" type vcan; then
    echo "${0##*/}: could not create $name (are you root?)" >&2
    exit 1
fi
ip link set up "$name"
echo "$name is up"
