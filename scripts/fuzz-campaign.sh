#!/usr/bin/env bash
# The long fuzzing campaign recorded in docs/reliability.md: RUNS executions (default 10 M)
# of every target, one after the other on one core, from the seed corpus; prints each
# target's executions, rate, coverage and wall time, and fails on any crash.
#
#   scripts/fuzz-campaign.sh [RUNS] [TARGET ...]
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
runs=${1:-10000000}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(blob link bundle)
cargo +nightly fuzz build -s none
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for t in "${targets[@]}"; do
    cp -r "corpus/$t" "$work/$t"
    start=$(date +%s)
    cargo +nightly fuzz run -s none "$t" "$work/$t" -- -runs="$runs" -timeout=10 -print_final_stats=1 \
        2>"$work/$t.log" || { tail -40 "$work/$t.log"; echo "campaign: $t FAILED"; exit 1; }
    end=$(date +%s)
    done_line=$(grep -E "^#[0-9]+ +DONE" "$work/$t.log" | tail -1)
    echo "campaign: $t: $(grep -o 'stat::number_of_executed_units: *[0-9]*' "$work/$t.log") in $((end - start)) s; $done_line"
done
