#!/usr/bin/env bash
# Builds the sfp Python package (sfp-py: PyO3 + maturin) into .venv, editable, release mode:
# afterwards `.venv/bin/python -c "import sfp"` works (docs/python.md). Run after changing the
# Rust code; scripts/setup.sh and scripts/test.sh run it.
#
#   scripts/build-python-package.sh
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root/sfp-py"
VIRTUAL_ENV="$root/.venv" "$root/.venv/bin/maturin" develop --release --quiet
