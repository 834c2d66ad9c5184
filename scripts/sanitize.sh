#!/usr/bin/env bash
# The host's unsafe code under sanitizers (docs/reliability.md, "Sanitizers"): an
# AddressSanitizer fuzzing campaign of the `blob` and `bundle` targets (the AVX2 backend, the
# host default, with its intrinsics and pointer loads, runs inside them), and Miri over the
# tests it can run — the reference and portable kernels, the blob reader, the window, the noise
# sources, the link's frame decoder and COBS — with the portable kernels selected
# (`--cfg sfp_portable_kernels`: Miri does not run AVX2 intrinsics).
#
#   scripts/sanitize.sh [SECONDS_PER_TARGET] [asan|miri ...]
#
# SECONDS_PER_TARGET (default 300) bounds each ASan target; Miri runs its test list once.
# Needs the nightly toolchain (cargo-fuzz's) and installs its miri and rust-src components if
# missing. Not part of CI (a CI minute of plain fuzzing stays in scripts/fuzz.sh): ASan runs a
# few times fewer inputs per second, and Miri is three to four orders of magnitude slower than
# native code. Logs go to target/sanitize/.
set -euo pipefail
if [ "${1:-}" = -h ] || [ "${1:-}" = --help ]; then
    sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'
    exit 0
fi
cd "$(dirname "$0")/.."
seconds=${1:-300}
shift || true
parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(asan miri)
logs=$PWD/target/sanitize
mkdir -p "$logs"

asan() {
    (cd fuzz && cargo +nightly fuzz build -s address blob && cargo +nightly fuzz build -s address bundle)
    local work
    work=$(mktemp -d)
    for t in blob bundle; do
        cp -r "fuzz/corpus/$t" "$work/$t"
        echo "sanitize: $t under AddressSanitizer for ${seconds} s" >&2
        (cd fuzz && cargo +nightly fuzz run -s address "$t" "$work/$t" -- -max_total_time="$seconds" \
            -timeout=20 -print_final_stats=1) 2>"$logs/asan-$t.log" || {
            grep -E "ERROR|SUMMARY|panicked|Test unit written" "$logs/asan-$t.log" >&2 || tail -30 "$logs/asan-$t.log" >&2
            echo "sanitize: $t FAILED under ASan (input under fuzz/artifacts/$t/)" >&2
            exit 1
        }
        local runs rate
        runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$logs/asan-$t.log" | grep -o '[0-9]*$')
        rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$logs/asan-$t.log" | grep -o '[0-9]*$')
        echo "sanitize: asan $t ok, $runs executions ($rate per second), no ASan report" >&2
    done
    rm -rf "$work"
}

miri() {
    rustup component list --toolchain nightly --installed | grep -q '^miri' ||
        rustup component add miri rust-src --toolchain nightly
    export RUSTFLAGS="--cfg sfp_portable_kernels" MIRIFLAGS="-Zmiri-disable-isolation" PROPTEST_CASES=2
    local start=$SECONDS
    # sfp-core: the blob reader on hand-made blobs (every byte flipped and resealed, every
    # truncation), the portable f32 convolutions against the references, the window and the
    # noise sources (libtest filters, OR-ed). The loader's integration tests convert bundles,
    # and each conversion's act check steps a network: far too slow under Miri.
    cargo +nightly miri test --target-dir target/miri -p sfp-core --lib -- \
        blob::tests backend::portable::conv window:: noise:: \
        2>&1 | tee "$logs/miri-sfp-core.log" | grep -E "^test result|FAILED|Undefined Behavior" >&2
    # The link: the COBS encoder (library tests) and the frame decoder (tests/framing.rs).
    cargo +nightly miri test --target-dir target/miri -p sfp-link --lib --test framing 2>&1 |
        tee "$logs/miri-sfp-link.log" | grep -E "^test result|FAILED|Undefined Behavior" >&2
    if grep -qE "Undefined Behavior|test result: FAILED" "$logs"/miri-*.log; then
        echo "sanitize: Miri FAILED (logs in $logs)" >&2
        exit 1
    fi
    echo "sanitize: miri ok in $((SECONDS - start)) s (logs in $logs)" >&2
}

for part in "${parts[@]}"; do
    case "$part" in
        asan) asan ;;
        miri) miri ;;
        *) echo "sanitize: unknown part '$part' (asan, miri)" >&2; exit 2 ;;
    esac
done
