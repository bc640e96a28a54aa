#!/usr/bin/env bash
# The real-kernel vcan lane: the SocketCAN tests (tests/vcan.rs, feature `vcan`) on
# Linux vcan interfaces, with can-utils and python-canopen as independent peers.
#
# - On a host whose kernel has vcan (modprobe vcan works, or vcan0 and vcan1 exist),
#   it runs there directly.
# - Otherwise it boots the distribution kernel under QEMU with virtme-ng, sharing this
#   machine's root file system (so the binaries built here run unchanged), and runs the
#   tests in that VM.
# It installs what it needs when it is missing, and says so.
#
# Environment: MORPHD_LANE_CACHE (default target/vcan-lane) for the Python venv and
# results; MORPHD_LANE_KVM=1 to try KVM (it hangs on some hosts; TCG is the default).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
cache=${MORPHD_LANE_CACHE:-$root/target/vcan-lane}
out=$cache/out
venv=$cache/venv
mkdir -p "$cache"
rm -rf "$out"
mkdir -p "$out"
say() { echo "vcan-lane: $*"; }
t0=$(date +%s)

apt_install() {
    say "installing Debian packages: $* (needed for this lane)"
    if [ "$(id -u)" != 0 ]; then
        say "not root: cannot apt-get install $*; install them and run again"
        exit 2
    fi
    if [ -z "$(ls -A /var/lib/apt/lists 2>/dev/null | grep -v lock || true)" ]; then
        apt-get update -qq
    fi
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >"$cache/apt.log" 2>&1 || {
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >"$cache/apt.log" 2>&1
    } || { cat "$cache/apt.log"; exit 2; }
}

# can-utils: candump and canplayer are peers in the tests.
command -v candump >/dev/null && command -v canplayer >/dev/null || apt_install can-utils

# Python with python-can and python-canopen, in a venv of our own.
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import canopen, can" 2>/dev/null; then
    say "creating the Python venv $venv with python-can and canopen (the independent CANopen peer)"
    python3 -m venv "$venv" 2>/dev/null || { apt_install python3-venv; python3 -m venv "$venv"; }
    "$venv/bin/pip" install -q --disable-pip-version-check python-can canopen
fi

say "building the release binaries and the SocketCAN test binary (cargo feature vcan)"
cargo build --locked --release --features vcan --bin morphd
test_bin=$(cargo test --locked --release --features vcan --test vcan --no-run --message-format=json 2>/dev/null \
    | python3 -c 'import json,sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "vcan":
        print(m["executable"])' | tail -n 1)
[ -x "$test_bin" ] || { say "could not find the vcan test binary"; exit 2; }
export MORPHD_PYTHON=$venv/bin/python

native() {
    if ip link show vcan0 >/dev/null 2>&1 && ip link show vcan1 >/dev/null 2>&1; then
        return 0
    fi
    [ "$(id -u)" = 0 ] || return 1
    modprobe vcan 2>/dev/null || return 1
    ip link add dev vcan0 type vcan 2>/dev/null || true
    ip link add dev vcan1 type vcan 2>/dev/null || true
    ip link set up vcan0 && ip link set up vcan1
}

if native; then
    say "this kernel has vcan: running the SocketCAN tests here, no VM"
    bash scripts/vcan-guest.sh "$test_bin" "$out"
    status=$?
else
    say "this kernel has no SocketCAN (no vcan): booting a Debian kernel with vcan under QEMU (virtme-ng)"
    command -v qemu-system-x86_64 >/dev/null || apt_install qemu-system-x86
    command -v modprobe >/dev/null || apt_install kmod
    [ -x /bin/busybox ] && file /bin/busybox 2>/dev/null | grep -q static || dpkg -s busybox-static >/dev/null 2>&1 || apt_install busybox-static
    kernel=""
    for k in $(ls -1 /boot/vmlinuz-* 2>/dev/null | sort -V -r); do
        v=${k#/boot/vmlinuz-}
        if ls /lib/modules/"$v"/kernel/drivers/net/can/vcan.ko* >/dev/null 2>&1; then kernel=$k; break; fi
    done
    if [ -z "$kernel" ]; then
        apt_install linux-image-amd64
        for k in $(ls -1 /boot/vmlinuz-* | sort -V -r); do
            v=${k#/boot/vmlinuz-}
            if ls /lib/modules/"$v"/kernel/drivers/net/can/vcan.ko* >/dev/null 2>&1; then kernel=$k; break; fi
        done
    fi
    [ -n "$kernel" ] || { say "no kernel with the vcan module under /boot"; exit 2; }
    if [ ! -x "$venv/bin/vng" ]; then
        say "installing virtme-ng into $venv (runs a kernel with the host's root file system)"
        "$venv/bin/pip" install -q --disable-pip-version-check virtme-ng
    fi
    kvm=--disable-kvm
    [ "${MORPHD_LANE_KVM:-0}" = 1 ] && kvm=""
    say "booting $kernel ($([ -n "$kvm" ] && echo "software emulation, TCG" || echo KVM)); results in $out"
    set +e
    # vng's output is piped through cat: QEMU reopens its descriptors, which corrupts a
    # redirected file. The guest writes its results under --rwdir.
    PATH=$venv/bin:$PATH timeout 1500 vng $kvm --force-9p --cpus 2 --memory 2G --run "$kernel" --user root \
        --rwdir "$out" --exec "MORPHD_PYTHON=$MORPHD_PYTHON MORPHD_LANE_FILTER='${MORPHD_LANE_FILTER:-}' bash $root/scripts/vcan-guest.sh $test_bin $out" | cat
    vng_status=${PIPESTATUS[0]}
    set -e
    status=$(cat "$out/status" 2>/dev/null || echo "$vng_status")
    [ "$vng_status" = 0 ] || [ "$status" != 0 ] || status=$vng_status
fi
# The lane's benchmark (not a pass/fail figure): morphd's SDO rate against python-canopen's.
[ -f "$out/sdo-bench.txt" ] && say "benchmark: $(cat "$out/sdo-bench.txt")"
[ -f "$out/stop-trials.txt" ] && say "E-stop trials: $(cat "$out/stop-trials.txt")"
say "finished in $(( $(date +%s) - t0 )) s with status $status"
exit "$status"
