#!/bin/sh
# Set up a virtual SocketCAN interface (Linux with the vcan module; needs root).
#   sudo hil/vcan.sh          # creates vcan0
#   sudo hil/vcan.sh vcan1
# Then: python hil/virtual_cart.py --interface socketcan --channel vcan0 &
#       python experiments/run.py hal=can hal.virtual_cart=false \
#           hal.can.interface=socketcan hal.can.channel=vcan0
set -eu
IFACE="${1:-vcan0}"
if ! modprobe vcan 2>/dev/null; then
    echo "vcan.sh: cannot load the vcan kernel module (no SocketCAN on this kernel?)" >&2
    exit 1
fi
if ! ip link show "$IFACE" >/dev/null 2>&1; then
    ip link add dev "$IFACE" type vcan
fi
ip link set up "$IFACE"
ip -details link show "$IFACE"
