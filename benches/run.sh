#!/usr/bin/env bash
# Latency of sfp-core (f32, host) against the PyTorch reference, at the three benchmark sizes.
# Run from the repository root: benches/run.sh
# Writes target/bench/{pytorch,rust}.json and target/bench/table.md, and prints the table.
set -euo pipefail

if [[ ! -f Cargo.toml || ! -d benches ]]; then
    echo "run this from the repository root: benches/run.sh" >&2
    exit 2
fi

target="${CARGO_TARGET_DIR:-target}"
mkdir -p "$target/bench"

cargo bench -p sfp-benches --bench latency
.venv/bin/python -m sfp_train.bench --out "$target/bench/pytorch.json"
cargo run --quiet --release -p sfp-benches --bin sfp-bench-report -- "$target"
