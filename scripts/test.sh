#!/usr/bin/env bash
# The one test command: lint, unit and in-process tests (later: the vcan lane).
# Usage: scripts/test.sh            (from any folder)
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo build (locked)"
cargo build --locked --all-targets

echo "== clippy (warnings are errors)"
if cargo clippy --version >/dev/null 2>&1; then
    cargo clippy --locked --all-targets -- -D warnings
else
    echo "clippy is not installed here; skipping the lint step"
fi

echo "== unit and in-process tests"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
status=0
cargo test --locked --lib --bins --tests 2>&1 | tee "$log" || status=$?
passed=$(grep -Eo '^test result: .* ([0-9]+) passed' "$log" | grep -Eo '[0-9]+ passed' | awk '{s+=$1} END {print s+0}')
failed=$(grep -Eo '[0-9]+ failed;' "$log" | awk '{s+=$1} END {print s+0}')
echo
echo "rust: ${passed} passed, ${failed} failed"
exit "$status"
