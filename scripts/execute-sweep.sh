#!/usr/bin/env bash
# Diagnostic for the chunked baseline: the same trained network re-exported with fewer actions
# executed per plan (config.json "execute"; the network does not depend on it), run on the
# host (f32) on the results table's episodes. If success rises as execute falls, the baseline
# loses to open-loop execution between plans, not to its network.
#
#   scripts/execute-sweep.sh TASK [EPISODES [EXECUTE...]]    # default 50 episodes, execute 8 4 2 1
#
# Writes docs/results/execute-sweep.json (one record per task and execute) and prints the table.
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
task=$1
episodes=${2:-50}
shift $(($# < 2 ? $# : 2))
executes=("$@")
[ ${#executes[@]} -gt 0 ] || executes=(8 4 2 1)
json=docs/results/execute-sweep.json
out=out/execute-sweep
mkdir -p "$out"
cargo build --release -q -p sfp-export -p sfp-eval
for e in "${executes[@]}"; do
    bundle="$out/$task-chunked-execute$e"
    mkdir -p "$bundle"
    cp "policies/$task-chunked/model.safetensors" "$bundle/"
    sed -E "s/\"execute\": *[0-9]+/\"execute\": $e/" "policies/$task-chunked/config.json" >"$bundle/config.json"
    grep -q "\"execute\": $e" "$bundle/config.json" || { echo "execute-sweep: cannot set execute in config.json" >&2; exit 2; }
    target/release/sfp-export convert "$bundle" -o "$bundle.sfp" >/dev/null
    target/release/sfp-eval run --task "$task" --blob "$bundle.sfp" -n "$episodes" --seed 1000 \
        --label "chunked f32, execute $e" --json "$json" | tail -n 1
done
