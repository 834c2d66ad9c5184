#!/usr/bin/env bash
# The main job: export the bundled default policy (int8 weights, int16 activations) and drive
# it closed-loop on an emulated microcontroller (default: the Cortex-M4 of mps2-an386): the
# task runs on the host, the policy runs in the firmware in QEMU, and they talk over the
# serial link. Prints the results table. Run scripts/setup.sh once first.
#
#   scripts/demo.sh [--board NAME] [EPISODES]
#
# NAME is any board under firmware-sim/boards (mps2-an386, mps2-an500, mps2-an505,
# mps3-an547, netduinoplus2).
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
board=mps2-an386
if [ "${1:-}" = "--board" ]; then
    board=${2:?--board needs a name}
    shift 2
fi
episodes=${1:-3}
bundle=policies/default
task=$(cat "$bundle/TASK")
out=out/demo
mkdir -p "$out"
cargo build --release -q -p sfp-export -p sfp-eval
target/release/sfp-export convert "$bundle" -o "$out/policy-int8.sfp" --quantize int8 --calib "$bundle/calib.safetensors"
target/release/sfp-export inspect "$out/policy-int8.sfp"
elf="$(firmware-sim/build-firmware --board "$board")"
rm -f "$out/results.json"
target/release/sfp-eval run --task "$task" --blob "$out/policy-int8.sfp" -n "$episodes" --seed 1000 \
    --label "sfp int8x16 on $board" --target mcu --firmware "$elf" --json "$out/results.json"
target/release/sfp-eval table "$out/results.json"
