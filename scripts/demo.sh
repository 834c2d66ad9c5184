#!/usr/bin/env bash
# The main job: export the bundled default policy (int8 weights, int16 activations) and drive
# it closed-loop on the emulated Cortex-M4: the task runs on the host, the policy runs in the
# firmware in QEMU, and they talk over the serial link. Prints the results table.
# Run scripts/setup.sh once first.
#
#   scripts/demo.sh [EPISODES]
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-3}
bundle=policies/default
task=$(cat "$bundle/TASK")
out=out/demo
mkdir -p "$out"
cargo build --release -q -p sfp-export -p sfp-eval
target/release/sfp-export convert "$bundle" -o "$out/policy-int8.sfp" --quantize int8 --calib "$bundle/calib.safetensors"
target/release/sfp-export inspect "$out/policy-int8.sfp"
elf="$(firmware-sim/build-firmware)"
rm -f "$out/results.json"
target/release/sfp-eval run --task "$task" --blob "$out/policy-int8.sfp" -n "$episodes" --seed 1000 \
    --label "sfp int8x16" --target mcu --firmware "$elf" --json "$out/results.json"
target/release/sfp-eval table "$out/results.json"
