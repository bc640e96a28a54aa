#!/usr/bin/env bash
# The operator page in headless Chromium against `morphd demo` (scripts/page-test.py).
# Installs what it needs when missing, and says so: the Debian package chromium (as
# root), and a Python venv with websocket-client (the DevTools protocol client).
# Environment: MORPHD_PAGE_CACHE (default target/page-test) for the venv and the
# screenshots.
set -euo pipefail
cd "$(dirname "$0")/.."
cache=${MORPHD_PAGE_CACHE:-$PWD/target/page-test}
venv=$cache/venv
mkdir -p "$cache"
say() { echo "page-test: $*"; }

if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null && ! command -v google-chrome >/dev/null; then
    if [ "$(id -u)" != 0 ]; then
        say "no Chromium, and not root: install the Debian package chromium and run again"
        exit 2
    fi
    say "installing the Debian package chromium (needed for this test)"
    if ! DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >"$cache/apt.log" 2>&1; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >"$cache/apt.log" 2>&1 \
            || { cat "$cache/apt.log"; exit 2; }
    fi
fi
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import websocket" 2>/dev/null; then
    say "creating the Python venv $venv with websocket-client"
    if ! python3 -m venv "$venv" 2>/dev/null; then
        [ "$(id -u)" = 0 ] || { say "python3 -m venv failed and not root: install python3-venv"; exit 2; }
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >"$cache/apt.log" 2>&1 \
            || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >"$cache/apt.log" 2>&1; } \
            || { cat "$cache/apt.log"; exit 2; }
        python3 -m venv "$venv"
    fi
    "$venv/bin/pip" install -q --disable-pip-version-check websocket-client
fi
# The release binary (as the vcan lane uses): the demo's simulated drives run in real
# time beside Chromium on a small machine.
# (with the lane's features, so the lane's build is reused)
cargo build --locked --release --features vcan --bin morphd
"$venv/bin/python" scripts/page-test.py "${CARGO_TARGET_DIR:-$PWD/target}/release/morphd" "$cache/screenshots"
