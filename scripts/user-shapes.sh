#!/usr/bin/env bash
# A user's own policy shapes on the STM32F405 (netduinoplus2) in QEMU, from LeRobot datasets,
# with no source edit (issue #29's must-show): a 14-d observation / 7-d action arm-shaped
# policy of the default width (its dataset written by pyarrow alone,
# scripts/user-shapes/make_arm_lerobot.py) and a W = 32 Push-T policy (sfp-tasks demos
# --format lerobot). Each is trained briefly (the shapes matter here, not the skill), exported
# to int8, given a golden file by the golden writer, checked with sfp-export eval, and run
# through firmware-sim/run-golden on netduinoplus2, which must match the host bit for bit.
#
#   scripts/user-shapes.sh [OUT_DIR]      (default out/user-shapes; about 5 minutes)
set -euo pipefail
if [ "${1:-}" = -h ] || [ "${1:-}" = --help ]; then
    sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'
    exit 0
fi
cd "$(dirname "$0")/.."
out=${1:-out/user-shapes}
mkdir -p "$out"
py=.venv/bin/python
cargo build --release -q -p sfp-export -p sfp-tasks
"$py" scripts/user-shapes/make_arm_lerobot.py "$out/arm14-lerobot" >/dev/null
target/release/sfp-tasks demos --task pusht -n 20 --format lerobot -o "$out/pusht-lerobot"
echo '{"window": 32}' >"$out/w32.json"
OMP_NUM_THREADS=1 "$py" -m sfp_train.train --demos "$out/arm14-lerobot" --out "$out/arm14" \
    --steps 150 --batch 32 --no-progress
OMP_NUM_THREADS=1 "$py" -m sfp_train.train --demos "$out/pusht-lerobot" --out "$out/pusht-w32" \
    --config "$out/w32.json" --steps 150 --batch 32 --no-progress
for b in arm14 pusht-w32; do
    target/release/sfp-export convert "$out/$b" -o "$out/$b-int8.sfp" --quantize int8 \
        --calib "$out/$b/calib.safetensors" >/dev/null
    "$py" -m sfp_train.golden --bundle "$out/$b" -o "$out/$b-io.safetensors"
    target/release/sfp-export eval "$out/$b-int8.sfp" --io "$out/$b-io.safetensors"
    target/release/sfp-export inspect "$out/$b-int8.sfp" | grep -E "obs_dim|window|netduinoplus2"
    firmware-sim/run-golden "$out/$b-int8.sfp" --io "$out/$b-io.safetensors" -o "$out/$b-mcu.safetensors" \
        --report "$out/$b-report.json" --board netduinoplus2 --int8-only >/dev/null
    grep -E '"(arena_words|instructions_per_step|max_abs_diff_vs_host)"' "$out/$b-report.json"
done
echo "user-shapes: both policies bit-exact on netduinoplus2 (reports in $out)"
