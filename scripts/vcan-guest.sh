#!/usr/bin/env bash
# Runs inside the lane's environment (the VM, or a host with native vcan): brings up
# vcan0 and vcan1 and runs the SocketCAN tests. Usage: vcan-guest.sh TEST_BINARY OUT_DIR
set -uo pipefail
test_bin=$1
out=$2
mkdir -p "$out"
{
    echo "vcan-guest: kernel $(uname -r)"
    if ! ip link show vcan0 >/dev/null 2>&1; then
        modprobe vcan || { echo "vcan-guest: modprobe vcan failed"; echo 90 > "$out/status"; exit 90; }
        for i in vcan0 vcan1; do
            ip link add dev "$i" type vcan && ip link set up "$i"
        done
    fi
    ip -brief link show type vcan
    export TMPDIR=${TMPDIR:-/tmp}
    export MORPHD_LANE_OUT=$out
    # MORPHD_LANE_FILTER: run only the tests whose names contain it (while working on one).
    "$test_bin" --test-threads=1 ${MORPHD_LANE_FILTER:-}
    status=$?
    echo "vcan-guest: test binary exited with $status"
    echo "$status" > "$out/status"
    exit "$status"
} 2>&1 | tee "$out/guest.log"
exit "${PIPESTATUS[0]}"
