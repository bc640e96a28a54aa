#!/usr/bin/env bash
# The one test command: format check, build, lint, docs, unit and in-process tests
# (the layering check among them: tests/layering.rs), then the real-kernel
# vcan lane (scripts/vcan-test.sh) and the operator page in headless Chromium
# (scripts/page-test.sh). Usage: scripts/test.sh [--load N]   (from any folder)
# --load N runs N busy loops beside the suite for its whole length (a busy PC or CI
# machine, as the README's testing section measures it); they end with the script.
# MORPHD_SKIP_VCAN=1 skips the lane, MORPHD_SKIP_PAGE=1 the page test (each says so);
# CI always runs both. MORPHD_WORLD_SEEDS (default 300) sets the release world run's seeds.
set -euo pipefail
cd "$(dirname "$0")/.."
t_start=$(date +%s)

load=0
while [ $# -gt 0 ]; do
    case $1 in
        --load)
            [ $# -ge 2 ] && [[ $2 =~ ^[0-9]+$ ]] && [ "$2" -le 64 ] || { echo "test.sh: --load takes a number of busy loops, 0..64 (got '${2:-}')"; exit 2; }
            load=$2
            shift 2
            ;;
        *)
            echo "test.sh: unknown argument '$1' (accepted: --load N)"
            exit 2
            ;;
    esac
done
busy=()
stop_load() {
    for p in "${busy[@]}"; do kill "$p" 2>/dev/null || true; done
}
if [ "$load" -gt 0 ]; then
    for _ in $(seq "$load"); do
        bash -c 'while :; do :; done' &
        busy+=($!)
    done
    echo "== load: $load busy loop(s) beside the suite (pids ${busy[*]})"
fi
trap stop_load EXIT

# rustfmt and clippy come with rustup's default profile; a minimal toolchain lacks them,
# and then they are installed here, never skipped.
component() {
    local tool=$1 name=$2
    if ! cargo "$tool" --version >/dev/null 2>&1; then
        echo "$name is not installed: rustup component add $name"
        command -v rustup >/dev/null || { echo "no rustup to install $name with: install it, or the $name component"; exit 2; }
        rustup component add "$name"
    fi
}

echo "== rustfmt (the tree as cargo fmt writes it)"
component fmt rustfmt
cargo fmt --check

echo "== cargo build (locked)"
cargo build --locked --all-targets

echo "== clippy (warnings are errors)"
component clippy clippy
cargo clippy --locked --all-targets --features vcan -- -D warnings

echo "== rustdoc (warnings are errors: broken intra-doc links too)"
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps --features vcan

log=$(mktemp)
trap 'rm -f "$log"; stop_load' EXIT
status=0
echo "== unit and in-process tests (the world: 24 seeds here, with debug assertions)"
MORPHD_WORLD_SEEDS=${MORPHD_WORLD_SEEDS_DEBUG:-24} cargo test --locked --lib --bins --tests 2>&1 | tee "$log" || status=$?

if [ "$status" = 0 ]; then
    # The world's seeds in an optimised build (the lane builds the same release profile
    # with the same feature, so this costs one more test crate): 300 seeds in about 40 s
    # on 2 cores, where a debug build runs 120 in 70-110 s.
    echo "== the world, ${MORPHD_WORLD_SEEDS:-300} seeds (release build)"
    MORPHD_WORLD_SEEDS=${MORPHD_WORLD_SEEDS:-300} cargo test --locked --release --features vcan --test world 2>&1 | tee -a "$log" || status=$?
fi

if [ "$status" = 0 ]; then
    echo "== EDS files we did not write, in morphd and python-canopen (scripts/vendor-files-test.sh)"
    scripts/vendor-files-test.sh 2>&1 | tee -a "$log" || status=$?
fi

if [ "$status" = 0 ]; then
    if [ "${MORPHD_SKIP_VCAN:-0}" = 1 ] && [ "${CI:-}" != true ]; then
        echo "== vcan lane SKIPPED (MORPHD_SKIP_VCAN=1): the SocketCAN tests did not run"
    else
        echo "== vcan lane (SocketCAN tests on a real kernel)"
        scripts/vcan-test.sh 2>&1 | tee -a "$log" || status=$?
    fi
fi
page="not run"
if [ "$status" = 0 ]; then
    if [ "${MORPHD_SKIP_PAGE:-0}" = 1 ] && [ "${CI:-}" != true ]; then
        echo "== page test SKIPPED (MORPHD_SKIP_PAGE=1): the operator page was not tested"
        page="skipped"
    else
        echo "== the operator page in headless Chromium"
        pagelog=$(mktemp)
        scripts/page-test.sh 2>&1 | tee "$pagelog" || status=$?
        page=$(grep -Eo '[0-9]+ checks passed|FAILED: .*' "$pagelog" | tail -n 1 || true)
        rm -f "$pagelog"
    fi
fi

passed=$(grep -Eo '^test result: .* ([0-9]+) passed' "$log" | grep -Eo '[0-9]+ passed' | awk '{s+=$1} END {print s+0}')
failed=$(grep -Eo '[0-9]+ failed;' "$log" | awk '{s+=$1} END {print s+0}')
echo
echo "page: ${page:-FAILED}"
echo "rust: ${passed} passed, ${failed} failed"
echo "took: $(( $(date +%s) - t_start )) s$([ "$load" -gt 0 ] && echo " with $load busy loop(s)")"
exit "$status"
