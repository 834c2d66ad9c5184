#!/usr/bin/env bash
# The long fuzzing campaign recorded in docs/reliability.md: RUNS executions (default 10 M)
# of every target, one after the other on one core, from the seed corpus; prints each
# target's executions, rate, coverage and wall time, and fails on any crash.
#
#   scripts/fuzz-campaign.sh [RUNS] [TARGET ...]
#
# Extra libFuzzer flags go in FUZZ_ARGS, e.g. FUZZ_ARGS=-max_len=1024 caps the input size
# (the link target's inputs otherwise grow to 4 KiB of valid frames and its rate falls ~4x).
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
runs=${1:-10000000}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(blob link bundle)
cargo +nightly fuzz build -s none
# Corpora and logs are kept (target/fuzz-campaign/) so a run's figures can be re-read.
work=$PWD/../target/fuzz-campaign
mkdir -p "$work"
for t in "${targets[@]}"; do
    rm -rf "${work:?}/$t" "$work/$t.log"
    cp -r "corpus/$t" "$work/$t"
    start=$(date +%s)
    cargo +nightly fuzz run -s none "$t" "$work/$t" -- -runs="$runs" -timeout=10 -print_final_stats=1 ${FUZZ_ARGS:-} \
        2>"$work/$t.log" || { tail -40 "$work/$t.log"; echo "campaign: $t FAILED"; exit 1; }
    end=$(date +%s)
    # libFuzzer separates its fields with tabs.
    done_line=$(grep -E "^#[0-9]+[[:space:]]+DONE" "$work/$t.log" | tail -1 || true)
    units=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$work/$t.log" || true)
    echo "campaign: $t: $units in $((end - start)) s; $done_line"
done
