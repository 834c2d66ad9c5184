#!/usr/bin/env bash
# Reproduces the README's results table from the bundled policies: on each task, the scripted
# expert, the SFP policy, the chunked flow-matching baseline (the paper's FMP: horizon 16,
# execute 8, 10 Euler steps), Diffusion Policy (DP: execute 8, 10 DDIM steps) and Streaming
# Diffusion Policy (SDP: execute 8, two chunks, 50 DDPM evaluations per call) — each f32 and
# int8x16 on the host and int8x16 on the emulated Cortex-M4 — all on the same episodes (seeds
# 1000, ...).
# Every run merges its record into docs/results/results.json; the table is rendered to
# docs/results/results.md. Run scripts/setup.sh once first.
#
#   scripts/results.sh [EPISODES [TASK...]]     # default: 50 episodes of every task
#
# Tasks: reach, pusht, pushbox, pusht-image (Push-T through its 96x96 camera: the policy sees
# frames; sfp-tasks, run by sfp-eval) and the arm tasks lift, stack,
# square, pickplacecan (robosuite in Python, run by `python -m sfp_train.arm eval`: the
# simulator on the host, the policy on the host runtime or in QEMU over the serial link). Both
# write the same records into the same JSON.
#
# Environment: SFP_RESULTS_JOBS (QEMU instances at once; default: the number of cores),
# SFP_RESULTS_JSON (default docs/results/results.json), SFP_RESULTS_POLICIES (which of
# "expert sfp chunked dp sdp" to run; default all five), SFP_RESULTS_MCU=0 (host rows only, e.g. to
# retake host latencies on an idle machine; the MCU rows in the JSON are kept),
# SFP_RESULTS_ABLATION=0 (skip scripts/window-ablation.sh, which runs last).
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-50}
shift || true
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(reach pusht pushbox pusht-image lift stack square pickplacecan)
jobs=${SFP_RESULTS_JOBS:-$(nproc)}
json=${SFP_RESULTS_JSON:-docs/results/results.json}
out=out/results
mkdir -p "$out" "$(dirname "$json")"
cargo build --release -q -p sfp-export -p sfp-eval
[ "${SFP_RESULTS_MCU:-1}" = 0 ] || elf="$(firmware-sim/build-firmware)"
export_=target/release/sfp-export
eval_bin=target/release/sfp-eval

timed() {
    local start=$SECONDS
    "$@"
    echo "results.sh: $((SECONDS - start)) s for: ${*:2}" >&2
}

# The bundled default policy is the reach SFP; the others are policies/<task>-<sampler>.
bundle_of() {
    if [ "$1" = reach ] && [ "$2" = sfp ]; then echo policies/default; else echo "policies/$1-$2"; fi
}

is_arm() { case "$1" in lift | stack | square | pickplacecan) return 0 ;; *) return 1 ;; esac; }

for task in "${tasks[@]}"; do
    run=(run --task "$task" -n "$episodes" --seed 1000 --json "$json")
    if is_arm "$task"; then
        eval_() { OMP_NUM_THREADS=1 .venv/bin/python -m sfp_train.arm "$@"; }
        run=(eval --task "$task" -n "$episodes" --seed 1000 --json "$json" --no-progress)
    else
        eval_() { "$eval_bin" "$@"; }
    fi
    for kind in ${SFP_RESULTS_POLICIES:-expert sfp chunked dp sdp}; do
        if [ "$kind" = expert ]; then
            timed eval_ "${run[@]}" --policy expert
            continue
        fi
        bundle="$(bundle_of "$task" "$kind")"
        if [ ! -f "$bundle/config.json" ]; then
            echo "results.sh: no $bundle, skipping $task $kind" >&2
            continue
        fi
        f32="$out/$task-$kind-f32.sfp"
        int8="$out/$task-$kind-int8.sfp"
        "$export_" convert "$bundle" -o "$f32" >/dev/null
        "$export_" convert "$bundle" -o "$int8" --quantize int8 --calib "$bundle/calib.safetensors" >/dev/null
        timed eval_ "${run[@]}" --blob "$f32" --label "$kind f32"
        timed eval_ "${run[@]}" --blob "$int8" --label "$kind int8x16"
        if [ "${SFP_RESULTS_MCU:-1}" != 0 ]; then
            timed eval_ "${run[@]}" --blob "$int8" --label "$kind int8x16" --target mcu --firmware "$elf" --jobs "$jobs"
        fi
    done
done
"$eval_bin" table "$json" -o "${json%.json}.md"
# The arm tasks' board figures (the control period on the M4 and M55, every bundle's golden run
# on netduinoplus2), then the arm tables of docs/arm.md and the README (budgets, rows, control
# period, the board, beside Table I) from the records.
arm_tasks=()
for task in "${tasks[@]}"; do is_arm "$task" && arm_tasks+=("$task"); done
if [ ${#arm_tasks[@]} -gt 0 ]; then
    if [ "${SFP_RESULTS_MCU:-1}" != 0 ]; then
        timed scripts/arm-control-period.sh 2 "${arm_tasks[@]}"
        timed scripts/arm-netduinoplus2.sh "${arm_tasks[@]}"
    fi
    .venv/bin/python -m sfp_train.arm tables
fi
# The window-size ablation (Push-T SFP at W = 4, 8, 16, 32) belongs to the same table set.
if [ "${SFP_RESULTS_ABLATION:-1}" != 0 ]; then
    scripts/window-ablation.sh "$episodes"
fi
