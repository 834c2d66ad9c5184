#!/usr/bin/env bash
# Every bundled arm policy on the real part's board (issue #31): for each policies/<task>-<sampler>
# of the arm tasks, a golden file over the first demonstration of its task (the demos are made
# with `python -m sfp_train.arm demos` where out/train/<task>-demos.safetensors is missing), its
# int8x16 blob (calibrated on the bundle's calib.safetensors) run through that golden file on
# netduinoplus2 (STM32F405, the int8-only firmware, 96 KiB arena, 896 KiB model partition) in
# QEMU, bit for bit against the host library. Writes docs/results/arm-netduinoplus2.md (blob
# size, arena, RAM, instructions per step, bit-exactness; the rows of tasks not named are kept)
# and fails if any run differs or does not fit. CI runs one of these (lift-sfp, in firmware-sim/ci.sh); this script runs them all.
# SDP takes (1 + 100/h)·W·D noise values per call (5 712 at the arm's W 16, D 7) and the link
# queues 512, so no golden file with injected noise fits it: an SDP bundle is checked closed
# loop instead, 5 episodes on netduinoplus2 (the device drawing its noise from Reset{seed}, as
# the host library does) against the same episodes on the host, episode for episode.
# Run scripts/setup.sh once first.
#
#   scripts/arm-netduinoplus2.sh [TASK...]      # default: lift stack square pickplacecan
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(lift stack square pickplacecan)
out=out/arm-netduinoplus2
md=docs/results/arm-netduinoplus2.md
mkdir -p "$out" out/train
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
cargo build --release -q -p sfp-export
failed=0
rows=()
for task in "${tasks[@]}"; do
    demos="out/train/$task-demos.safetensors"
    for kind in sfp chunked dp sdp; do
        bundle="policies/$task-$kind"
        [ -f "$bundle/config.json" ] || continue
        if [ ! -f "$demos" ]; then
            .venv/bin/python -m sfp_train.arm demos --task "$task" -n 100 -o "$demos" --no-progress >/dev/null
        fi
        name="$task-$kind"
        [ "$kind" = sdp ] || .venv/bin/python -m sfp_train.golden --bundle "$bundle" --demos "$demos" \
            -o "$out/$name.golden.safetensors" >/dev/null
        target/release/sfp-export convert "$bundle" -o "$out/$name-int8.sfp" --quantize int8 \
            --calib "$bundle/calib.safetensors" >/dev/null
        if [ "$kind" = sdp ]; then
            check="$out/$name.closed-loop.json"
            rm -f "$check" "$out/$name.report.json"
            elf="$(firmware-sim/build-firmware --board netduinoplus2)"
            run=(.venv/bin/python -m sfp_train.arm eval --task "$task" -n 5 --seed 1000 --blob "$out/$name-int8.sfp"
                --label "$kind int8x16" --json "$check" --no-progress)
            "${run[@]}" >/dev/null
            if "${run[@]}" --target mcu --firmware "$elf" | grep -q "MCU equals host episode for episode"; then
                verdict="bit-exact (closed loop, 5 episodes = host)"
            else
                verdict="**FAILED** (see $check)"
                failed=$((failed + 1))
            fi
        elif firmware-sim/run-golden "$out/$name-int8.sfp" --io "$out/$name.golden.safetensors" \
            -o "$out/$name.action.safetensors" --report "$out/$name.report.json" --board netduinoplus2 >/dev/null; then
            verdict="bit-exact"
        else
            verdict="**FAILED** (see $out/$name.report.json)"
            failed=$((failed + 1))
        fi
        rows+=("$(python3 - "$out/$name.report.json" "$out/$name-int8.sfp" "$name" "$verdict" "$out/$name.closed-loop.json" <<'PY'
import json, os, sys
path, blob, name, verdict, loop = sys.argv[1:]
r = json.load(open(path)) if os.path.exists(path) else {}
if not r and os.path.exists(loop):  # an SDP bundle's closed-loop record: its worst step
    mcu = [x for x in json.load(open(loop)) if x["target"].startswith("mcu")]
    if mcu and mcu[0].get("mcu_peak_instructions_per_step"):
        r = {"instructions_per_step_max": int(mcu[0]["mcu_peak_instructions_per_step"])}
g = lambda k: f"{r[k]:_}".replace("_", " ") if isinstance(r.get(k), int) else "—"
print(f"| `policies/{name}` | {os.path.getsize(blob):_} B".replace("_", " ")
      + f" | {g('arena_words')} | {g('ram_bytes_with_stack')}{' B' if 'ram_bytes_with_stack' in r else ''} | {g('instructions_per_step')} | "
      f"{g('instructions_per_step_max')} | {verdict} |")
PY
)")
    done
done
# The table keeps the rows of the tasks this run did not retake, in task and method order.
# (The new rows go through a file: the heredoc is the script's stdin.)
printf '%s\n' "${rows[@]}" >"$out/rows.md"
python3 - "$md" "$out/rows.md" "${tasks[@]}" <<'PY'
import re, sys
from pathlib import Path
md, tasks, new = Path(sys.argv[1]), sys.argv[3:], Path(sys.argv[2]).read_text().splitlines()
task_of = lambda row: re.match(r"\| `policies/(\w+)-(\w+)`", row).groups()
old = [r for r in (md.read_text().splitlines() if md.exists() else []) if r.startswith("| `policies/")]
rows = [r for r in old if task_of(r)[0] not in tasks] + [r for r in new if r]
order = lambda row: (["lift", "stack", "square", "pickplacecan"].index(task_of(row)[0]),
                     ["sfp", "chunked", "dp", "sdp"].index(task_of(row)[1]))
md.write_text("\n".join([
    "<!-- written by scripts/arm-netduinoplus2.sh -->",
    "| bundle | int8x16 blob (model partition: 917 504 B) | arena words (room: 24 576) | RAM with stack (of 128 KiB) "
    "| instructions / step (median) | worst step | vs host |",
    "| --- | ---: | ---: | ---: | ---: | ---: | --- |", *sorted(rows, key=order)]) + "\n")
PY
cat "$md"
[ "$failed" -eq 0 ]
