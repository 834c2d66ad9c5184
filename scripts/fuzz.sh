#!/usr/bin/env bash
# Runs every fuzz target (fuzz/fuzz_targets) for SECONDS each (default 60) from a copy of its
# seed corpus (fuzz/corpus/<target>), and fails on any crash: a panic, a hang, or an accepted
# input that gave a non-finite action (the targets assert it). Needs the nightly toolchain and
# cargo-fuzz (scripts/setup.sh installs cargo-fuzz). Without sanitizers: the host default backend
# is safe Rust (docs/reliability.md), and the plain build runs several times as many inputs per second.
#
#   scripts/fuzz.sh [SECONDS] [TARGET ...]
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
seconds=${1:-60}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(blob link bundle)
if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz: the nightly toolchain is missing (rustup toolchain install nightly)" >&2
    exit 2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "fuzz: cargo-fuzz is missing (cargo install cargo-fuzz --locked)" >&2
    exit 2
fi
cargo +nightly fuzz build -s none
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for t in "${targets[@]}"; do
    cp -r "corpus/$t" "$work/$t"
    echo "fuzz: $t for ${seconds} s" >&2
    cargo +nightly fuzz run -s none "$t" "$work/$t" -- -max_total_time="$seconds" -timeout=10 \
        -print_final_stats=1 2>"$work/$t.log" || {
        grep -E "panicked|ERROR|SUMMARY|Test unit written" "$work/$t.log" >&2 || tail -30 "$work/$t.log" >&2
        echo "fuzz: $t FAILED (the crashing input is under fuzz/artifacts/$t/)" >&2
        exit 1
    }
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$work/$t.log" | grep -o '[0-9]*$')
    rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$work/$t.log" | grep -o '[0-9]*$')
    echo "fuzz: $t ok, $runs executions ($rate per second)" >&2
done
