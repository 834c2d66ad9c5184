#!/usr/bin/env bash
# CI smoke run of closed-loop evaluation on the emulated MCU.
#
#   sfp-eval/ci-smoke.sh [BLOB]
#
# Builds the firmware (thumbv7em-none-eabihf, as firmware-sim/run-golden does) and sfp-eval
# (release), then runs one short episode of a task through the firmware in QEMU mps2-an386
# (QEMU started once, Reset{seed} per episode, one Observation per control step) and the same
# episode on the host, and checks that both report the same success and score and that the
# device measured instructions. Without BLOB, a random-initialised f32 blob shaped for the task
# is made with `sfp-eval random-blob`.
#
# Environment: SFP_SMOKE_TASK (reach, pusht, pushbox or pusht-image; default reach), SFP_SMOKE_EPISODES
# (default 1), SFP_SMOKE_SEED (default 0), SFP_QEMU (default qemu-system-arm),
# SFP_SMOKE_OUT (outputs; default target/sfp-eval-smoke), CARGO_TARGET_DIR (host).
# Needs what run-golden needs: qemu-system-arm, gcc-arm-none-eabi, and rustup's
# thumbv7em-none-eabihf target or Debian's rustc-web + rust-web-src + cargo-web.
# Exits 0 on success, 1 if the device and the host disagree, 2 on any other error.
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
fw="$root/firmware-sim"
qemu="${SFP_QEMU:-qemu-system-arm}"
task="${SFP_SMOKE_TASK:-reach}"
episodes="${SFP_SMOKE_EPISODES:-1}"
seed="${SFP_SMOKE_SEED:-0}"
out="${SFP_SMOKE_OUT:-$root/target/sfp-eval-smoke}"

if [ "${1:-}" = "-h" ] || [ "${1:-}" = "--help" ]; then
    sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
fail() {
    echo "ci-smoke: $*" >&2
    exit 2
}
need() {
    command -v "$1" >/dev/null 2>&1 || fail "$1 not found; install it with: apt-get install -y $2"
}
need "$qemu" qemu-system-arm
need arm-none-eabi-ld gcc-arm-none-eabi
mkdir -p "$out"

echo "ci-smoke: building the firmware" >&2
elf="$("$fw/build-firmware")" || fail "firmware build failed"

echo "ci-smoke: building sfp-eval" >&2
(cd "$root" && cargo build --release --quiet -p sfp-eval) || fail "sfp-eval build failed"
bin="${CARGO_TARGET_DIR:-$root/target}/release/sfp-eval"
case "$bin" in /*) ;; *) bin="$root/$bin" ;; esac

if [ $# -ge 1 ]; then
    blob="$1"
else
    blob="$out/$task-random.sfp"
    "$bin" random-blob --task "$task" -o "$blob" >&2 || fail "random-blob failed"
fi

json="$out/smoke.json"
rm -f "$json"
common=(run --task "$task" --blob "$blob" -n "$episodes" --seed "$seed" --label smoke --json "$json")
echo "ci-smoke: $episodes $task episode(s) on the host and in QEMU" >&2
"$bin" "${common[@]}" --target host >&2 || fail "host run failed"
"$bin" "${common[@]}" --target mcu --device qemu --firmware "$elf" --qemu "$qemu" >&2 || fail "MCU run failed"
table="$("$bin" table "$json")" || fail "table failed"
echo "$table"

# Columns of a row (outer bars stripped): task | policy | target | episodes | success |
# score | evals | host µs | MCU instructions | MCU peak instructions per step.
rows="$(echo "$table" | sed -n 's/^| \(.*\) |$/\1/p')"
host_row="$(echo "$rows" | awk -F' [|] ' '$3 == "host"')"
mcu_row="$(echo "$rows" | awk -F' [|] ' '$3 ~ /^mcu( |$)/')"
field() { echo "$1" | awk -F' [|] ' -v n="$2" '{print $n}'; }
[ -n "$host_row" ] && [ -n "$mcu_row" ] || fail "the table lacks the host or the MCU row"
passed=0
failed=0
check() {
    if [ "$2" = "$3" ]; then
        passed=$((passed + 1))
    else
        echo "ci-smoke: FAILED: $1: host '$2', MCU '$3'" >&2
        failed=$((failed + 1))
    fi
}
check "success rate" "$(field "$host_row" 5)" "$(field "$mcu_row" 5)"
check "mean score" "$(field "$host_row" 6)" "$(field "$mcu_row" 6)"
check "evaluations per action" "$(field "$host_row" 7)" "$(field "$mcu_row" 7)"
instructions="$(field "$mcu_row" 9)"
if [ -n "$instructions" ] && [ "$instructions" != "—" ]; then
    passed=$((passed + 1))
else
    echo "ci-smoke: FAILED: the device reported no instruction counts" >&2
    failed=$((failed + 1))
fi
echo "ci-smoke: $passed passed, $failed failed"
[ "$failed" -eq 0 ] || exit 1
