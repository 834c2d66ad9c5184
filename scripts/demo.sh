#!/usr/bin/env bash
# The main job: export the bundled default policy (int8 weights, int16 activations) and run
# it on the emulated Cortex-M4 through the serial link, printing the MCU report.
# Run scripts/setup.sh once first.
set -euo pipefail
cd "$(dirname "$0")/.."
bundle=${1:-tests/fixtures/default}
out=out/demo
mkdir -p "$out"
cargo build --release -q -p sfp-export
target/release/sfp-export convert "$bundle" -o "$out/policy-int8.sfp" --quantize int8 --calib "$bundle/calib.safetensors"
target/release/sfp-export inspect "$out/policy-int8.sfp"
firmware-sim/run-golden "$out/policy-int8.sfp" --io "$bundle/io.safetensors" -o "$out/actions.safetensors" --report "$out/report.json"
cat "$out/report.json"
