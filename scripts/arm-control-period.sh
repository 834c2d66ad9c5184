#!/usr/bin/env bash
# The arm's control period (issue #31): at 20 Hz a controller has 50 ms a step. For each
# bundled arm policy (policies/<task>-<sampler>), runs EPISODES closed-loop episodes of its
# int8x16 blob on the emulated Cortex-M4 (mps2-an386) and Cortex-M55 (mps3-an547) and records
# the worst step after each episode's first (the chunked samplers' re-planning steps; the first
# step holds the shifted sampler's warm-up, which runs before the arm moves). Writes
# docs/results/arm-control-period.json (sfp-eval records) and renders
# docs/results/arm-control-period.md: the worst step in ms at the M4's 168 MHz (STM32F405) and
# at 160 MHz / 400 MHz for the M55 (Alif Ensemble's high-efficiency / high-performance cores),
# and whether it meets 50 ms, taking one cycle per instruction (QEMU counts instructions; a
# core with wait states or multi-cycle instructions takes longer). Run scripts/setup.sh once first.
#
#   scripts/arm-control-period.sh [EPISODES [TASK...]]   # default: 5 episodes of every arm task
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-5}
shift || true
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(lift stack square pickplacecan)
json=docs/results/arm-control-period.json
out=out/results
mkdir -p "$out"
cargo build --release -q -p sfp-export
m4="$(firmware-sim/build-firmware --board mps2-an386)"
m55="$(firmware-sim/build-firmware --board mps3-an547)"
for task in "${tasks[@]}"; do
    for kind in sfp chunked dp sdp; do
        bundle="policies/$task-$kind"
        [ -f "$bundle/config.json" ] || continue
        blob="$out/$task-$kind-int8.sfp"
        target/release/sfp-export convert "$bundle" -o "$blob" --quantize int8 --calib "$bundle/calib.safetensors" >/dev/null
        for elf in "$m4" "$m55"; do
            OMP_NUM_THREADS=1 .venv/bin/python -m sfp_train.arm eval --task "$task" --blob "$blob" \
                --label "$kind int8x16" --target mcu --firmware "$elf" --jobs "$(nproc)" -n "$episodes" \
                --seed 1000 --json "$json" --no-progress
        done
    done
done
.venv/bin/python - "$json" <<'PY'
import json, sys
records = json.load(open(sys.argv[1]))
clocks = {"mps2-an386": [("M4 @ 168 MHz", 168e6)], "mps3-an547": [("M55 @ 160 MHz", 160e6), ("M55 @ 400 MHz", 400e6)]}
lines = ["| task | policy | evals/action | board | worst step (instructions) | clock | worst step (ms) | meets 50 ms |",
         "| --- | --- | ---: | --- | ---: | --- | ---: | --- |"]
for r in records:
    peak = r["mcu_peak_instructions_per_step"]
    for name, hz in clocks.get(r["board"], []):
        ms = peak / hz * 1e3  # one cycle per instruction: QEMU -icount counts instructions, not cycles
        lines.append(f"| {r['task']} | {r['policy']} | {r['evals_per_action']:.3f} | {r['board']} | {peak:,.0f} | {name} | "
                     f"{ms:.1f} | {'yes' if ms <= 50 else 'no'} |".replace(",", " "))
open(sys.argv[1].replace(".json", ".md"), "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
