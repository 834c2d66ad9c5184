//! The golden run's JSON report: accuracy against the host, cost on the device, and the
//! budget of a real part.

use std::path::Path;

use serde_json::{json, Value};

use crate::client::DeviceRollout;
use crate::elf::{BoardInfo, Sizes};

/// Tolerance for f32 blobs: `|device − host| ≤ F32_TOLERANCE · max(1, |host|)` per value.
/// (libm is software, so the device should match the host exactly; this only allows for a
/// compiler contracting `a·b + c` differently on the two targets.)
pub const F32_TOLERANCE: f64 = 1e-5;
/// Flash of the real part the firmware is budgeted for.
pub const BUDGET_FLASH_BYTES: u64 = 1024 * 1024;
/// RAM (statics and stack) of the real part the firmware is budgeted for.
pub const BUDGET_RAM_BYTES: u64 = 128 * 1024;

/// How far a device's outputs are from the expected ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Comparison {
    /// Largest absolute difference.
    pub max_abs_diff: f64,
    /// Largest `|a − b| / max(1, |b|)`.
    pub max_rel_diff: f64,
    /// Whether every value is within tolerance (exact when `exact`).
    pub passes: bool,
    /// Whether bit-for-bit equality was required (quantised blobs).
    pub exact: bool,
}

/// Compares `got` with `want`; `exact` requires identical bits.
pub fn compare(got: &[f32], want: &[f32], exact: bool) -> Comparison {
    let mut c = Comparison { max_abs_diff: 0.0, max_rel_diff: 0.0, passes: got.len() == want.len(), exact };
    for (&a, &b) in got.iter().zip(want) {
        let abs = if a.is_nan() || b.is_nan() { f64::INFINITY } else { (a as f64 - b as f64).abs() };
        let rel = abs / (b as f64).abs().max(1.0);
        c.max_abs_diff = c.max_abs_diff.max(abs);
        c.max_rel_diff = c.max_rel_diff.max(rel);
        c.passes &= if exact { a.to_bits() == b.to_bits() } else { rel <= F32_TOLERANCE };
    }
    if got.len() != want.len() {
        c.max_abs_diff = f64::INFINITY;
        c.max_rel_diff = f64::INFINITY;
    }
    c
}

/// The report, as JSON.
#[derive(Clone, Debug, PartialEq)]
pub struct Report(pub Value);

fn median(mut values: Vec<u64>) -> Option<u64> {
    values.sort_unstable();
    match values.len() {
        0 => None,
        n if n % 2 == 1 => Some(values[n / 2]),
        n => Some((values[n / 2 - 1] + values[n / 2]) / 2),
    }
}

fn finite(x: f64) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        json!("inf")
    }
}

fn ratio(num: Option<u64>, den: u64) -> Value {
    match num {
        Some(n) if den > 0 => json!(((n as f64 / den as f64) * 1e4).round() / 1e4),
        _ => Value::Null,
    }
}

/// `{name, macs, instructions}` for every layer of the program of the device's policy, from
/// its profile of the last step; empty where the device measured nothing.
fn layers(rollout: &DeviceRollout, measured: bool) -> Value {
    let info = &rollout.info;
    let (Ok(program), Ok(precision)) =
        (sfp_core::program::Program::new(&info.config), sfp_core::blob::Precision::from_code(info.precision))
    else {
        return json!([]);
    };
    if !measured || rollout.layers.len() != program.layers().len() {
        return json!([]);
    }
    let tabulated = sfp_core::Model::time_tabulated(precision);
    let rows: Vec<Value> = program
        .layers()
        .iter()
        .zip(&rollout.layers)
        .map(|(layer, &instructions)| {
            let macs = layer.macs(&info.config, tabulated);
            json!({ "name": layer.to_string(), "macs": macs, "instructions": instructions })
        })
        .collect();
    Value::Array(rows)
}

impl Report {
    /// Builds the report of one golden run.
    pub fn new(
        blob: &Path,
        device: &str,
        board: Option<&BoardInfo>,
        rollout: &DeviceRollout,
        sizes: Option<Sizes>,
        vs_host: Comparison,
        vs_reference: Option<Comparison>,
    ) -> Self {
        let info = &rollout.info;
        let measured = rollout.steps.iter().any(|s| s.instructions > 0);
        let warmup = rollout.steps.first().map(|s| s.instructions).filter(|_| measured);
        let later: Vec<u64> = rollout.steps.iter().skip(1).map(|s| s.instructions).collect();
        let step = median(later.clone()).filter(|_| measured);
        let mean = (!later.is_empty() && measured).then(|| later.iter().sum::<u64>() as f64 / later.len() as f64);
        let macs = info.macs_per_step;
        let macs_warmup = macs * info.config.window as u64;
        let blob_bytes = info.blob_bytes as u64;
        let stack_use = rollout.stats.stack;
        let stack = (stack_use.capacity > 0).then_some(stack_use.peak as u64);
        let flash = sizes.map(|s| s.flash() + blob_bytes);
        // The statics plus the part of the arena region the policy uses (the region is the rest
        // of the board's RAM, see memory.x; `arena_capacity_words` says how much).
        let arena_bytes = 4 * info.arena_words as u64;
        let ram = sizes.map(|s| s.ram() + arena_bytes);
        let ram_with_stack = ram.zip(stack).map(|(r, s)| r + s);
        let precision = match sfp_core::blob::Precision::from_code(info.precision) {
            Ok(p) => p.name().to_string(),
            Err(_) => format!("code {}", info.precision),
        };
        Self(json!({
            "blob": blob.display().to_string(),
            "device": device,
            "board": board.map(|b| b.name.as_str()),
            "cpu": board.map(|b| b.cpu.as_str()),
            "precision": precision,
            "config": {
                "action_dim": info.config.action_dim,
                "obs_dim": info.config.obs_dim,
                "n_obs_steps": info.config.n_obs_steps,
                "window": info.config.window,
                "down_dims": info.config.down_dims(),
                "kernel_size": info.config.kernel_size,
            },
            "steps": rollout.steps.len(),
            "instructions_per_warmup": warmup,
            "instructions_per_step": step,
            "instructions_per_step_statistic": "median over control steps k >= 1 (one network evaluation each)",
            "instructions_per_step_mean": mean,
            "instructions_per_step_min": later.iter().min().filter(|_| measured),
            "instructions_per_step_max": later.iter().max().filter(|_| measured),
            "instruction_counter": match (measured, board) {
                (true, Some(b)) => format!("{}; policy step only, not the link", b.clock),
                (true, None) => "device-reported counts; policy step only, not the link".to_string(),
                (false, _) => "not measured on this device".to_string(),
            },
            "macs_per_step": macs,
            "macs_per_warmup": macs_warmup,
            "instructions_per_mac": ratio(step, macs),
            "instructions_per_mac_warmup": ratio(warmup, macs_warmup),
            "flash_bytes": flash,
            "flash_bytes_breakdown": sizes.map(|s| json!({
                "text": s.text, "rodata": s.rodata, "data_initialisers": s.data, "blob": blob_bytes,
            })),
            "ram_bytes": ram,
            "ram_bytes_breakdown": sizes.map(|s| json!({ "data": s.data, "bss": s.bss, "arena": arena_bytes })),
            "stack_bytes": stack,
            "stack_bytes_statistic": "painted-stack high-water mark since reset, boot (blob check, model build) included",
            "stack_bytes_serving": (stack_use.capacity > 0).then_some(stack_use.serving),
            "stack_reserved_bytes": (stack_use.capacity > 0).then_some(stack_use.capacity),
            "ram_bytes_with_stack": ram_with_stack,
            "arena_words": info.arena_words,
            "arena_capacity_words": info.arena_capacity_words,
            "frame_capacity_bytes": info.frame_capacity_bytes,
            "blob_bytes": blob_bytes,
            "budget": {
                "flash_bytes": BUDGET_FLASH_BYTES,
                "ram_bytes_with_stack": BUDGET_RAM_BYTES,
                "fits_flash": flash.map(|f| f <= BUDGET_FLASH_BYTES),
                "fits_ram": ram_with_stack.map(|r| r <= BUDGET_RAM_BYTES),
            },
            "max_abs_diff_vs_host": finite(vs_host.max_abs_diff),
            "max_rel_diff_vs_host": finite(vs_host.max_rel_diff),
            "tolerance_vs_host": if vs_host.exact { "bit-exact".to_string() } else { format!("{F32_TOLERANCE:e} relative") },
            "matches_host": vs_host.passes,
            "max_abs_diff_vs_reference": vs_reference.map(|c| finite(c.max_abs_diff)),
            "layers": layers(rollout, measured),
            "layers_statistic": "instructions of each program layer in the last control step (steady state: one network evaluation); the rest of the step is the sampler's own work",
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comparison_rules() {
        let c = compare(&[1.0, 2.0], &[1.0, 2.0], true);
        assert!(c.passes && c.max_abs_diff == 0.0);
        assert!(!compare(&[1.0, 2.0], &[1.0, 2.000_001], true).passes);
        assert!(compare(&[100.0], &[100.000_5], false).passes, "relative to |b| above 1");
        assert!(!compare(&[0.0], &[2e-5], false).passes, "absolute below 1");
        assert!(!compare(&[f32::NAN], &[0.0], false).passes);
        assert!(!compare(&[1.0], &[1.0, 2.0], false).passes);
    }

    #[test]
    fn median_of_steps() {
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![5, 1, 3]), Some(3));
        assert_eq!(median(vec![4, 1, 3, 2]), Some(2));
    }
}
