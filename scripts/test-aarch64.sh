#!/usr/bin/env bash
# The aarch64 (Cortex-A) build and its NEON kernels, tested on this x86-64 machine: a cross
# build for aarch64-unknown-linux-gnu whose test binaries run under qemu-aarch64 (user mode).
# Runs sfp-core's f32 and integer conformance suites on the NEON backend, the Blocked8 scalar
# kernels' property tests (against the references) and the whole-network backend test on every
# fixture (every backend, and the packed model on the NEON kernels, bit-identical to the
# reference backend).
#
#   scripts/test-aarch64.sh [extra cargo test arguments]
#
# Needs qemu-user, gcc-aarch64-linux-gnu and libc6-dev-arm64-cross (scripts/setup.sh installs
# them), and either a rustup toolchain with the aarch64-unknown-linux-gnu target or Debian's
# rustc-web + rust-web-src, which build the standard library from source (-Zbuild-std).
# Output in target/aarch64. Emulated, so it checks results, not speed.
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."
target=aarch64-unknown-linux-gnu
sysroot=/usr/aarch64-linux-gnu
for tool in qemu-aarch64 aarch64-linux-gnu-gcc; do
    command -v "$tool" >/dev/null || {
        echo "test-aarch64: $tool is missing: apt-get install qemu-user gcc-aarch64-linux-gnu libc6-dev-arm64-cross" >&2
        exit 2
    }
done
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $sysroot"
if command -v rustup >/dev/null 2>&1 && rustup target list --installed 2>/dev/null | grep -qx "$target"; then
    cargo_=(cargo test)
elif [ -x /usr/bin/cargo ] && [ -d /usr/lib/rustlib/src/rust/library ]; then
    export PATH=/usr/bin:$PATH RUSTC_BOOTSTRAP=1
    cargo_=(/usr/bin/cargo test -Zbuild-std)
else
    echo "test-aarch64: no toolchain for $target: run 'rustup target add $target'," \
         "or 'apt-get install rustc-web rust-web-src cargo-web'" >&2
    exit 2
fi
common=(--release --target "$target" --target-dir target/aarch64)
"${cargo_[@]}" "${common[@]}" -p sfp-core --lib "$@" -- backend::conformance::aarch64_neon backend::conformance::integer::aarch64_neon backend::blocked
"${cargo_[@]}" "${common[@]}" -p sfp-tests --test backends "$@"
