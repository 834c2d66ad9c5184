#!/usr/bin/env bash
# Host latency of sfp-core (f32 and int8x16, one step, batch 1, one thread) against its peers
# on the same networks, at the three benchmark sizes: ONNX Runtime and tract (the PyTorch
# network exported to ONNX) and PyTorch eager. Run from the repository root on an idle
# machine: benches/run.sh (it installs onnxruntime, onnx and tract into .venv on first use).
# Writes target/bench/{rust,pytorch,peers}.json and target/bench/table.md, and prints it.
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail

if [[ ! -f Cargo.toml || ! -d benches ]]; then
    echo "run this from the repository root: benches/run.sh" >&2
    exit 2
fi

target="${CARGO_TARGET_DIR:-target}"
mkdir -p "$target/bench"

cargo bench -p sfp-benches --bench latency
.venv/bin/python -m sfp_train.bench --out "$target/bench/pytorch.json"
# The peers (training[bench]: onnxruntime, onnx, tract) are installed on first use.
.venv/bin/python -c "import onnxruntime, onnx, tract" 2>/dev/null || .venv/bin/pip install -q -e 'training[bench]'
.venv/bin/python -m sfp_train.bench_peers --out "$target/bench/peers.json"
cargo run --quiet --release -p sfp-benches --bin sfp-bench-report -- "$target"
