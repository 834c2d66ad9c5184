//! Joins the benchmark results into one table.
//!
//! `sfp-bench-report [TARGET_DIR]` (default `target`) reads criterion's medians of the
//! `latency` bench from `TARGET_DIR/criterion/`, adds each size's parameters and MACs per
//! step, writes them to `TARGET_DIR/bench/rust.json`, joins them with the PyTorch numbers in
//! `TARGET_DIR/bench/pytorch.json` (from `python -m sfp_train.bench`) where that file exists,
//! and prints a markdown table, also written to `TARGET_DIR/bench/table.md`.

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

/// PyTorch's `(step µs, warm-up µs)` for a size, from `pytorch.json`.
fn pytorch_row(pytorch: &Value, row: &RustRow) -> Option<(f64, f64)> {
    pytorch.as_array()?.iter().find_map(|r| {
        let dims: Vec<u32> =
            r["down_dims"].as_array()?.iter().map(|d| d.as_u64().map(|d| d as u32)).collect::<Option<_>>()?;
        if dims != row.down_dims || r["kernel_size"].as_u64()? != u64::from(row.kernel_size) {
            return None;
        }
        if let Some(params) = r["params"].as_u64() {
            if params != row.params {
                eprintln!("warning: {}: PyTorch counts {params} parameters, sfp-core {}", row.label, row.params);
            }
        }
        Some((r["step_us_median"].as_f64()?, r["warmup_us_median"].as_f64()?))
    })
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

    let pytorch: Value = match std::fs::read_to_string(out_dir.join("pytorch.json")) {
        Ok(text) => serde_json::from_str(&text)?,
        Err(_) => {
            eprintln!("note: no {}; PyTorch columns left empty", out_dir.join("pytorch.json").display());
            Value::Null
        }
    };

    let mut table = String::new();
    table.push_str(
        "| size | params | MACs/step | sfp-core f32 step µs | sfp-core f32 warm-up µs | sfp-core int8x16 step µs \
         | sfp-core int8x16 warm-up µs | PyTorch step µs | PyTorch warm-up µs | speed-up f32 (step) | speed-up f32 (warm-up) |\n",
    );
    table.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &rows {
        let (pt_step, pt_warm) = pytorch_row(&pytorch, r).unzip();
        writeln!(
            table,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.label,
            r.params,
            r.macs,
            fmt_us(r.step_us),
            fmt_us(r.warmup_us),
            fmt_us(r.int8_step_us),
            fmt_us(r.int8_warmup_us),
            fmt_us(pt_step),
            fmt_us(pt_warm),
            fmt_ratio(pt_step, r.step_us),
            fmt_ratio(pt_warm, r.warmup_us),
        )?;
    }
    print!("{table}");
    std::fs::write(out_dir.join("table.md"), &table)?;
    Ok(())
}
