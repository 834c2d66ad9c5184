//! Joins the benchmark results into one table.
//!
//! `sfp-bench-report [TARGET_DIR]` (default `target`) reads criterion's medians of the
//! `latency` bench from `TARGET_DIR/criterion/`, adds each size's parameters and MACs per
//! step, writes them to `TARGET_DIR/bench/rust.json`, joins them with the PyTorch numbers in
//! `TARGET_DIR/bench/pytorch.json` (from `python -m sfp_train.bench`) and the ONNX Runtime
//! and tract numbers in `TARGET_DIR/bench/peers.json` (`python -m sfp_train.bench_peers`)
//! where those files exist, and prints two markdown tables (the steady-state step against
//! the peers; the warm-up), also written to `TARGET_DIR/bench/table.md`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use sfp_benches::{blob, config, label, network_params, GROUP, INT8_GROUP, SIZES, STEP, WARMUP};
use sfp_core::Model;

/// One size's sfp-core numbers.
struct RustRow {
    label: String,
    down_dims: Vec<u32>,
    kernel_size: u32,
    params: u64,
    macs: u64,
    step_us: Option<f64>,
    warmup_us: Option<f64>,
    int8_step_us: Option<f64>,
    int8_warmup_us: Option<f64>,
}

/// Criterion's median of benchmark `function/<label>` in µs, if it has been run.
fn criterion_median_us(target: &Path, group: &str, function: &str, label: &str) -> Option<f64> {
    let path = target.join("criterion").join(group).join(function).join(label).join("new/estimates.json");
    let text = std::fs::read_to_string(&path).ok()?;
    let estimates: Value = serde_json::from_str(&text).ok()?;
    Some(estimates["median"]["point_estimate"].as_f64()? / 1e3)
}

fn rust_rows(target: &Path) -> Vec<RustRow> {
    SIZES
        .iter()
        .map(|&(down_dims, kernel_size)| {
            let cfg = config(down_dims, kernel_size);
            let blob = blob(&cfg);
            let model = Model::from_blob(blob.as_bytes()).expect("blob loads");
            let label = label(&cfg);
            RustRow {
                step_us: criterion_median_us(target, GROUP, STEP, &label),
                warmup_us: criterion_median_us(target, GROUP, WARMUP, &label),
                int8_step_us: criterion_median_us(target, INT8_GROUP, STEP, &label),
                int8_warmup_us: criterion_median_us(target, INT8_GROUP, WARMUP, &label),
                label,
                down_dims: down_dims.to_vec(),
                kernel_size,
                params: network_params(&cfg),
                macs: model.macs(),
            }
        })
        .collect()
}

/// The entry of a results file (a JSON list) for `row`'s size.
fn entry_for<'v>(results: &'v Value, row: &RustRow) -> Option<&'v Value> {
    results.as_array()?.iter().find(|r| {
        let dims: Option<Vec<u32>> =
            r["down_dims"].as_array().and_then(|a| a.iter().map(|d| d.as_u64().map(|d| d as u32)).collect());
        dims.as_deref() == Some(&row.down_dims[..]) && r["kernel_size"].as_u64() == Some(u64::from(row.kernel_size))
    })
}

/// PyTorch's `(step µs, warm-up µs)` for a size, from `pytorch.json`.
fn pytorch_row(pytorch: &Value, row: &RustRow) -> Option<(f64, f64)> {
    let r = entry_for(pytorch, row)?;
    if let Some(params) = r["params"].as_u64() {
        if params != row.params {
            eprintln!("warning: {}: PyTorch counts {params} parameters, sfp-core {}", row.label, row.params);
        }
    }
    Some((r["step_us_median"].as_f64()?, r["warmup_us_median"].as_f64()?))
}

/// A results file of `out_dir`, or `Null` (with a note) when it has not been written.
fn read_results(out_dir: &Path, name: &str, what: &str) -> Result<Value, Box<dyn std::error::Error>> {
    match std::fs::read_to_string(out_dir.join(name)) {
        Ok(text) => Ok(serde_json::from_str(&text)?),
        Err(_) => {
            eprintln!("note: no {}; {what} columns left empty", out_dir.join(name).display());
            Ok(Value::Null)
        }
    }
}

fn fmt_us(v: Option<f64>) -> String {
    v.map_or_else(|| "–".to_owned(), |v| format!("{v:.1}"))
}

fn fmt_ratio(num: Option<f64>, den: Option<f64>) -> String {
    match (num, den) {
        (Some(n), Some(d)) if d > 0.0 => format!("{:.1}×", n / d),
        _ => "–".to_owned(),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let target = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "target".to_owned()));
    let out_dir = target.join("bench");
    std::fs::create_dir_all(&out_dir)?;

    let rows = rust_rows(&target);
    let rust_json: Vec<Value> = rows
        .iter()
        .map(|r| {
            json!({
                "down_dims": r.down_dims,
                "kernel_size": r.kernel_size,
                "params": r.params,
                "macs": r.macs,
                "step_us_median": r.step_us,
                "warmup_us_median": r.warmup_us,
                "int8x16_step_us_median": r.int8_step_us,
                "int8x16_warmup_us_median": r.int8_warmup_us,
            })
        })
        .collect();
    std::fs::write(out_dir.join("rust.json"), serde_json::to_string_pretty(&rust_json)? + "\n")?;

    let pytorch = read_results(&out_dir, "pytorch.json", "PyTorch")?;
    let peers = read_results(&out_dir, "peers.json", "ONNX Runtime and tract")?;

    let mut table = String::new();
    table.push_str(
        "| size | params | MACs/step | sfp-core f32 | sfp-core int8x16 | ONNX Runtime | tract | PyTorch eager \
         | f32 vs best peer |\n",
    );
    table.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &rows {
        let (pt_step, _) = pytorch_row(&pytorch, r).unzip();
        let peer = entry_for(&peers, r);
        let ort = peer.and_then(|p| p["onnxruntime_us_median"].as_f64());
        let tract = peer.and_then(|p| p["tract_us_median"].as_f64());
        let best_peer = [ort, tract, pt_step].into_iter().flatten().reduce(f64::min);
        writeln!(
            table,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.label,
            r.params,
            r.macs,
            fmt_us(r.step_us),
            fmt_us(r.int8_step_us),
            fmt_us(ort),
            fmt_us(tract),
            fmt_us(pt_step),
            fmt_ratio(best_peer, r.step_us),
        )?;
    }
    table.push_str(
        "\n| size | sfp-core f32 warm-up | sfp-core int8x16 warm-up | PyTorch eager warm-up | f32 vs PyTorch |\n",
    );
    table.push_str("|---|---:|---:|---:|---:|\n");
    for r in &rows {
        let (_, pt_warm) = pytorch_row(&pytorch, r).unzip();
        writeln!(
            table,
            "| {} | {} | {} | {} | {} |",
            r.label,
            fmt_us(r.warmup_us),
            fmt_us(r.int8_warmup_us),
            fmt_us(pt_warm),
            fmt_ratio(pt_warm, r.warmup_us),
        )?;
    }
    print!("{table}");
    std::fs::write(out_dir.join("table.md"), &table)?;
    Ok(())
}
