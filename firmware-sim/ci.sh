#!/usr/bin/env bash
# CI: golden runs of the firmware in QEMU. Converts fixtures with sfp-export, runs
# run-golden on each, then the link robustness check; fails on any mismatch with the host
# library or any error.
# Reports and outputs go to $SFP_FIRMWARE_CI_OUT (default target/firmware-sim-ci).
#
#   firmware-sim/ci.sh
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
out="${SFP_FIRMWARE_CI_OUT:-$root/target/firmware-sim-ci}"
mkdir -p "$out"

# "run name|fixture directory under tests/fixtures|extra sfp-export convert arguments|extra
# run-golden arguments|golden file in the fixture (default io.safetensors)"; a fixture given
# as an absolute path is a bundle this script derived. f32 blobs must match the host library to 1e-5 relative, quantised
# ones bit for bit. The int8 runs go through both builds: the default one (every format) and
# the int8-only one (`--int8-only`: its own arena and flash figures), and so through the
# Cortex-M DSP kernels in QEMU in every int8 layer.
fixtures="$root/tests/fixtures"
# The chunked (FMP) sampler's golden file belongs to small_w8_k5's weights driven by the chunked
# sampler (execute 5, 4 Euler steps): that bundle is the fixture with those config.json fields.
chunked="$out/bundles/small_w8_k5-chunked"
mkdir -p "$chunked"
cp "$fixtures/small_w8_k5/model.safetensors" "$fixtures/small_w8_k5/chunked_io.safetensors" "$chunked/"
python3 - "$fixtures/small_w8_k5/config.json" "$chunked/config.json" <<'PY'
import json, sys
config = json.load(open(sys.argv[1]))
config.update({"sampler": "chunked", "execute": 5, "euler_steps": 4})
json.dump(config, open(sys.argv[2], "w"), indent=2)
PY
# A user's own shape, which no board was built for: a 14-d observation / 7-d action arm policy
# of the default width (random weights, seeded; its golden file holds the host's f32 rollout).
# Its arena (6 306 words in int8x16) is larger than the fixed arena netduinoplus2 once had.
user="$out/bundles/user-o14-a7"
(cd "$root" && cargo run --release --quiet -p sfp-export --example random_bundle -- "$user" 14 7 16 20 >&2)
int8="--quantize int8 --calib $fixtures/default/calib.safetensors"
runs=(
    "default-f32|default||"
    "small_w8_k5-f32|small_w8_k5||"
    "default-int8x16|default|$int8|"
    "default-int8x16-int8only|default|$int8|--int8-only"
    "default-int8x8-int8only|default|$int8 --activations 8|--int8-only"
    # Every other board: the default int8x16 policy, and f32 on the short fixture where the
    # board runs f32 (netduinoplus2 is int8 only).
    "mps2-an500-int8x16|default|$int8|--board mps2-an500"
    "mps2-an500-small_w8_k5-f32|small_w8_k5||--board mps2-an500"
    "mps2-an505-int8x16|default|$int8|--board mps2-an505"
    "mps2-an505-small_w8_k5-f32|small_w8_k5||--board mps2-an505"
    "mps3-an547-int8x16|default|$int8|--board mps3-an547"
    "mps3-an547-small_w8_k5-f32|small_w8_k5||--board mps3-an547"
    "netduinoplus2-int8x16|default|$int8|--board netduinoplus2"
    # The user's shape on the real part's board, calibrated on its own sampler path.
    "netduinoplus2-user-o14-a7-int8x16|$user|--quantize int8|--board netduinoplus2"
    # The very binary firmware-sim/flash puts on a real STM32F405 (SysTick counting cycles).
    "netduinoplus2-silicon-int8x16|default|$int8|--board netduinoplus2 --silicon"
    # An arm policy (issue #31): the bundled Lift SFP (19-d observation, 7-d action) on the
    # real part's board, its golden file a rollout over the first Lift demonstration.
    "netduinoplus2-lift-sfp-int8x16|$root/policies/lift-sfp|--quantize int8 --calib $root/policies/lift-sfp/calib.safetensors|--board netduinoplus2|golden_io.safetensors"
    # The chunked (FMP) sampler, f32 and int8x16 (calibrated on its own sampler path).
    "small_w8_k5-chunked-f32|$chunked|||chunked_io.safetensors"
    "small_w8_k5-chunked-int8x16|$chunked|--quantize int8||chunked_io.safetensors"
    # Diffusion Policy (the DDIM sampler, sfp_train.dp), f32 and int8x16.
    "dp-ddim-f32|dp/ddim_w8|||ddim_io.safetensors"
    "dp-ddim-int8x16|dp/ddim_w8|--quantize int8 --calib $fixtures/dp/ddim_w8/calib.safetensors||ddim_io.safetensors"
    # Streaming Diffusion Policy (SDP): 25 evaluations and DDPM posterior steps per call, with
    # the golden file's noise injected.
    "sdp-streaming-f32|sdp/streaming_w8|||streaming_io.safetensors"
    "sdp-streaming-int8x16|sdp/streaming_w8|--quantize int8 --calib $fixtures/sdp/streaming_w8/calib.safetensors||streaming_io.safetensors"
    # Camera policies (issue #30, docs/encoder.md): each step's frame taken by the emulated camera
    # (FrameCapture of the file QEMU reads by semihosting; link frames: link-check below), then its
    # observation; the encoder runs on the frame the device holds. f32 and int8 (the DSP
    # conv2d tiles) on the M4, int8 activations on the mono fixture, Helium on the M55.
    "camera-rgb96-f32|encoder/rgb96_crop84||"
    "camera-rgb96-int8x16|encoder/rgb96_crop84|--quantize int8 --calib $fixtures/encoder/rgb96_crop84/calib.safetensors|"
    "camera-mono48x64-int8x8|encoder/mono48x64_crop45x61|--quantize int8 --activations 8 --calib $fixtures/encoder/mono48x64_crop45x61/calib.safetensors|"
    "mps3-an547-camera-rgb96-int8x16|encoder/rgb96_crop84|--quantize int8 --calib $fixtures/encoder/rgb96_crop84/calib.safetensors|--board mps3-an547"
)

(cd "$root" && cargo build --release --quiet -p sfp-export)
export_bin="${CARGO_TARGET_DIR:-$root/target}/release/sfp-export"
case "$export_bin" in /*) ;; *) export_bin="$root/$export_bin" ;; esac

failed=0
passed=0
for run in "${runs[@]}"; do
    IFS='|' read -r name fixture args golden_args io_file <<<"$run"
    case "$fixture" in /*) dir="$fixture" ;; *) dir="$fixtures/$fixture" ;; esac
    echo "=== firmware golden run: $name" >&2
    # shellcheck disable=SC2086 # $args and $golden_args are lists of words
    "$export_bin" convert "$dir" $args -o "$out/$name.sfp" >&2
    # shellcheck disable=SC2086
    if "$here/run-golden" "$out/$name.sfp" --io "$dir/${io_file:-io.safetensors}" \
        -o "$out/$name.action.safetensors" --report "$out/$name.report.json" $golden_args >/dev/null; then
        passed=$((passed + 1))
        grep -E '^  "(instructions_per_warmup|instructions_per_step|instructions_per_mac|max_abs_diff_vs_host|stack_bytes|flash_bytes|ram_bytes|ram_bytes_with_stack)"' \
            "$out/$name.report.json" | sed 's/^ */  /' >&2
    else
        echo "FAILED: $name (see $out/$name.report.json if it was written)" >&2
        failed=$((failed + 1))
    fi
done
# The kernels on every board's own core: its kernel-check binary (built with its firmware)
# runs 20 000 pseudo-random cases against the scalar reference in QEMU and exits 0.
harness="${CARGO_TARGET_DIR:-$root/target}/release/sfp-harness"
case "$harness" in /*) ;; *) harness="$root/$harness" ;; esac
for board_dir in "$here"/boards/*/; do
    board=$(basename "$board_dir")
    echo "=== kernel check on $board (QEMU)" >&2
    if "$harness" kernel-check --firmware "$("$here/build-firmware" --board "$board")" \
        --qemu "${SFP_QEMU:-qemu-system-arm}" >&2; then
        passed=$((passed + 1))
    else
        echo "FAILED: kernel check on $board" >&2
        failed=$((failed + 1))
    fi
done
# The silicon build's clock tree (168 MHz from HSE + PLL, flash wait states), vector table and
# layout, decoded from its ELF (no part is attached here).
echo "=== silicon ELF check (netduinoplus2 --silicon)" >&2
if "$harness" check-silicon --firmware "$("$here/build-firmware" --board netduinoplus2 --silicon)" >&2; then
    passed=$((passed + 1))
else
    echo "FAILED: silicon ELF check" >&2
    failed=$((failed + 1))
fi
# The link contract on the real firmware: bad frames get Error replies, the device keeps
# serving, camera frames arrive in chunks (every bad header and chunk refused with its code, a
# 96 x 96 RGB888 frame held), and a corrupted blob is reported to every request. On the
# reference board and on the real part's (netduinoplus2: the frame buffer is what its 96 KiB
# arena leaves beside the default int8 policy).
echo "=== firmware link check (QEMU)" >&2
if "$harness" link-check "$out/small_w8_k5-f32.sfp" --device qemu \
    --firmware "$("$here/build-firmware")" >&2; then
    passed=$((passed + 1))
else
    echo "FAILED: link check" >&2
    failed=$((failed + 1))
fi
echo "=== firmware link check on netduinoplus2 (QEMU)" >&2
if "$harness" link-check "$out/default-int8x16.sfp" --device qemu \
    --firmware "$("$here/build-firmware" --board netduinoplus2)" >&2; then
    passed=$((passed + 1))
else
    echo "FAILED: link check on netduinoplus2" >&2
    failed=$((failed + 1))
fi
# The serial-port path a real board uses (--device serial, the port opened and set up by the
# harness): QEMU puts the board's UART on a pseudo-terminal, the harness drives it there.
echo "=== firmware golden run over a serial port (QEMU UART on a pty)" >&2
qemu="${SFP_QEMU:-qemu-system-arm}"
elf="$("$here/build-firmware")"
"$qemu" -machine mps2-an386 -cpu cortex-m4 -display none -monitor none -icount shift=0 -serial pty \
    -semihosting-config enable=on,target=native -kernel "$elf" \
    -device "loader,file=$out/small_w8_k5-f32.sfp,addr=0x40000,force-raw=on" >"$out/pty.log" 2>&1 &
qemu_pid=$!
pts=""
for _ in $(seq 50); do
    pts=$(grep -o '/dev/pts/[0-9]*' "$out/pty.log" 2>/dev/null | head -1 || true)
    [ -n "$pts" ] && break
    sleep 0.1
done
if [ -n "$pts" ] && "$harness" golden "$out/small_w8_k5-f32.sfp" --io "$fixtures/small_w8_k5/io.safetensors" \
    -o "$out/serial.action.safetensors" --report "$out/serial.report.json" --device serial --port "$pts" \
    --timeout 60 >/dev/null; then
    passed=$((passed + 1))
else
    echo "FAILED: serial-port golden run (pty ${pts:-not found})" >&2
    failed=$((failed + 1))
fi
kill "$qemu_pid" 2>/dev/null || true
wait "$qemu_pid" 2>/dev/null || true
echo "firmware-sim: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
