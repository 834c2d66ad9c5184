#!/usr/bin/env bash
# Every check the project has, in the order CI runs them. Run scripts/setup.sh once first.
#
#   scripts/test.sh
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
step() { printf '\n=== %s\n' "$*"; }

step "format"
cargo fmt --all --check
step "clippy"
cargo clippy --workspace --all-targets -- -D warnings
cargo clippy -p sfp-core --no-default-features --all-targets -- -D warnings
step "rustdoc (its warnings are errors: broken intra-doc links, bad code blocks)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps -q
step "Rust tests (unit, golden, bad input, doc)"
cargo test --workspace --release
step "the golden and backend tests through the portable kernels (the fallback of a CPU without AVX2)"
RUSTFLAGS="--cfg sfp_portable_kernels" cargo test --release -q -p sfp-core -p sfp-tests --target-dir target/portable
step "aarch64: the NEON kernels and the whole-network backend test, cross-built and run under qemu-aarch64"
scripts/test-aarch64.sh -q
step "PyTorch reference tests (pytest), with the export round trip (through the sfp package) and the dataset formats through the Rust CLIs"
scripts/build-python-package.sh
cargo build --release -p sfp-export -p sfp-tasks -p sfp-eval
SFP_EXPORT="$PWD/target/release/sfp-export" SFP_TASKS="$PWD/target/release/sfp-tasks" \
    SFP_EVAL="$PWD/target/release/sfp-eval" .venv/bin/python -m pytest -q training/tests
step "the README's device loop (sfp-core/examples/device.rs) on the bundled default policy, f32 and int8x16"
mkdir -p target/example
target/release/sfp-export convert policies/default -o target/example/default.sfp >/dev/null
target/release/sfp-export convert policies/default -o target/example/default-int8.sfp --quantize int8 \
    --calib policies/default/calib.safetensors >/dev/null
cargo run --release -q -p sfp-core --example device -- target/example/default.sfp
cargo run --release -q -p sfp-core --example device -- target/example/default-int8.sfp
step "sfp-core builds for thumbv7em-none-eabihf (Cortex-M4F)"
scripts/thumb-cargo build --release -p sfp-core --target-dir target/thumb
step "firmware golden runs in QEMU"
firmware-sim/ci.sh
step "the sfp Python package: host policy, typed errors, the emulated MCU bit-exact to the host, docs/python.md"
SFP_FIRMWARE="$(firmware-sim/build-firmware)" .venv/bin/python -m pytest -q sfp-py/tests
step "closed-loop episode on the emulated MCU (sfp-eval smoke), and one of the bundled image Push-T policy (int8x16: its frames through the emulated camera)"
sfp-eval/ci-smoke.sh
target/release/sfp-export convert policies/pusht-image-chunked -o target/example/pusht-image-int8.sfp --quantize int8 \
    --calib policies/pusht-image-chunked/calib.safetensors >/dev/null
SFP_SMOKE_TASK=pusht-image SFP_SMOKE_SEED=1000 SFP_SMOKE_OUT=target/sfp-eval-smoke-image \
    sfp-eval/ci-smoke.sh target/example/pusht-image-int8.sfp
step "fuzz targets (blob load + steps, the device's serial server, config.json + bundles), 60 s each"
scripts/fuzz.sh "${SFP_FUZZ_SECONDS:-60}"
step "all checks passed"
