#!/usr/bin/env bash
# The window-size ablation (the seed's Table III): Push-T SFP policies trained at W = 4, 8, 16
# and 32 with one training budget (policies/window-ablation/pusht-w{4,8,16,32}, 1000 steps × batch 128 each),
# each run closed loop on the same episodes (seeds 1000, ...) on the host, f32 and int8x16.
# Writes docs/results/window-ablation.json and .md. Run scripts/setup.sh once first.
#
#   scripts/window-ablation.sh [EPISODES]     # default 50
#
# The policies were trained with (W one of 4 8 16 32; out/train/pusht-demos.safetensors from
# `sfp-tasks demos --task pusht -n 200 --seed 0`):
#   python -m sfp_train.train --demos out/train/pusht-demos.safetensors --out policies/window-ablation/pusht-wW \
#       --window W --steps 1000 --batch 128 --threads 1
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-50}
json=${SFP_ABLATION_JSON:-docs/results/window-ablation.json}
out=out/window-ablation
mkdir -p "$out" "$(dirname "$json")"
cargo build --release -q -p sfp-export -p sfp-eval
for w in 4 8 16 32; do
    bundle=policies/window-ablation/pusht-w$w
    f32="$out/pusht-w$w-f32.sfp"
    int8="$out/pusht-w$w-int8.sfp"
    target/release/sfp-export convert "$bundle" -o "$f32" >/dev/null
    target/release/sfp-export convert "$bundle" -o "$int8" --quantize int8 --calib "$bundle/calib.safetensors" >/dev/null
    run=(run --task pusht -n "$episodes" --seed 1000 --json "$json")
    target/release/sfp-eval "${run[@]}" --blob "$f32" --label "sfp W=$w f32"
    target/release/sfp-eval "${run[@]}" --blob "$int8" --label "sfp W=$w int8x16"
done
target/release/sfp-eval table "$json" -o "${json%.json}.md"
