#!/usr/bin/env bash
# EDS files we did not write, read by morphd and by python-canopen, their object and
# entry counts compared (scripts/vendor-files.py). The files come from python-canopen's
# source distribution on PyPI (MIT licence, checked below), fetched into target/ and never
# committed: examples/eds/e35.eds (a device's EDS, anonymised by python-canopen's authors),
# test/sample.eds and test/datatypes.eds (python-canopen's own: every CiA 301 data type,
# compact arrays, its extension keys). Usage: scripts/vendor-files-test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
version=2.4.1
dir=target/vendor-files
venv=target/vcan-lane/venv
say() { echo "vendor-files: $*"; }

if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import canopen" 2>/dev/null; then
    say "creating the Python venv $venv with python-can and canopen"
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q --disable-pip-version-check python-can canopen
fi
src=$dir/canopen-$version
if [ ! -d "$src" ]; then
    mkdir -p "$dir"
    say "fetching python-canopen $version's source distribution from PyPI into $dir"
    "$venv/bin/pip" download -q --disable-pip-version-check --no-deps --no-binary :all: "canopen==$version" -d "$dir"
    tar -xzf "$dir/canopen-$version.tar.gz" -C "$dir"
fi
grep -q "^License: MIT" "$src/PKG-INFO" || { say "python-canopen $version is no longer MIT-licensed: not used"; exit 2; }
cargo build --locked -q --bin morphd
"$venv/bin/python" scripts/vendor-files.py target/debug/morphd \
    "$src/examples/eds/e35.eds" "$src/test/sample.eds" "$src/test/datatypes.eds"
