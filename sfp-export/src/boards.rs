//! The firmware boards (`firmware-sim/boards/*`) as `sfp-export inspect` sees them: whether a
//! blob fits each one's flash model partition and RAM arena, and what a steady step costs.
//!
//! The table is generated (`build.rs`) from the boards' own files: the partition and arena
//! sizes are the `MODEL` and `ARENA` regions of each board's `memory.x`, the core, the
//! instructions per MAC and a real part's clock its `Cargo.toml`'s `[package.metadata.sfp]`
//! (a test reads those files again and fails if this table disagrees); the firmware
//! itself checks the same limits at boot, and `sfp-harness` refuses a blob that does not fit
//! before QEMU starts, both with these numbers.

use std::fmt::Write as _;

use sfp_core::blob::Precision;

use crate::BlobSummary;

/// One board's limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Board {
    /// The board's name (`--board`).
    pub name: &'static str,
    /// Its core.
    pub cpu: &'static str,
    /// Bytes of the flash model partition (`MODEL` in `memory.x`).
    pub partition_bytes: u64,
    /// Bytes of RAM the firmware gives the policy (`ARENA` in `memory.x`).
    pub arena_bytes: u64,
    /// Whether its default build runs f32 blobs (`netduinoplus2` is int8 only).
    pub runs_f32: bool,
    /// Whether its default build runs camera policies (the `camera` feature: the mps boards;
    /// `netduinoplus2` has no flash for it).
    pub runs_camera: bool,
    /// Instructions per MAC of a steady step on the default policy (`firmware-sim/ci.sh`,
    /// 2026-12-22): (int8x16 on this board, f32 on `mps2-an386`, the only board whose CI runs
    /// the default f32 policy; 0 where the board runs no f32), the board's
    /// `instructions-per-mac`; the estimate's factor. Small policies cost more per MAC (the
    /// fixed per-layer work weighs more: 5.94 for `small_w8_k5` f32), so the estimate is low
    /// for them.
    pub instructions_per_mac: (f64, f64),
    /// The real part's core clock in Hz, where the board is one (for a time estimate).
    pub clock_hz: Option<u64>,
}

// `pub const BOARDS: [Board; N]`, one row per board directory, written by `build.rs` from
// each board's memory.x and Cargo.toml: a new board needs no row here.
include!(concat!(env!("OUT_DIR"), "/boards.rs"));

/// Whether `summary`'s blob fits `board`, and why not.
pub fn verdict(board: &Board, summary: &BlobSummary) -> Result<(), String> {
    let f32 = summary.precision == Precision::F32 as u8;
    let mut why = Vec::new();
    if f32 && !board.runs_f32 {
        why.push("runs int8 blobs only (convert with --quantize int8)".to_string());
    }
    if summary.config.encoder.is_some() && !board.runs_camera {
        why.push("its firmware is built without camera support: it runs no camera policy".to_string());
    }
    if summary.blob_bytes as u64 > board.partition_bytes {
        why.push(format!(
            "flash: the blob is {} B, the model partition {} B",
            summary.blob_bytes, board.partition_bytes
        ));
    }
    if summary.arena_bytes as u64 > board.arena_bytes {
        why.push(format!(
            "RAM: the arena needs {} B ({} words), the board has {} B ({} words)",
            summary.arena_bytes,
            summary.arena_bytes / 4,
            board.arena_bytes,
            board.arena_bytes / 4
        ));
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(why.join("; "))
    }
}

/// The per-board table `sfp-export inspect` prints.
pub fn table(summary: &BlobSummary) -> String {
    let f32 = summary.precision == Precision::F32 as u8;
    let mut out = String::from(
        "boards            (flash: blob / model partition; RAM: arena / room; steady step: MACs x instructions per MAC of the default policy, an estimate)\n",
    );
    for board in &BOARDS {
        let flash = format!("flash {}/{} KiB", summary.blob_bytes.div_ceil(1024), board.partition_bytes >> 10);
        let ram = format!("RAM {}/{} KiB", summary.arena_bytes.div_ceil(1024), board.arena_bytes >> 10);
        let line = match verdict(board, summary) {
            Ok(()) => {
                let per_mac = if f32 { board.instructions_per_mac.1 } else { board.instructions_per_mac.0 };
                let instructions = summary.macs_per_step as f64 * per_mac;
                let mut cost = format!("~{:.1} M instructions/step", instructions / 1e6);
                if let Some(hz) = board.clock_hz {
                    let ms = instructions / hz as f64 * 1e3;
                    let _ = write!(cost, " (>= {ms:.0} ms at {} MHz, CPI >= 1)", hz / 1_000_000);
                }
                format!("fits: {flash}, {ram}, {cost}")
            }
            Err(why) => format!("DOES NOT FIT: {why}"),
        };
        let _ = writeln!(out, "  {:<15} {line}", board.name);
    }
    out.push_str(
        "  (the fix for a policy that does not fit: smaller down_dims or window, int8 instead of f32, or a board with more memory; sizes from firmware-sim/boards/*/memory.x)",
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `LENGTH = 96K` / `4M` / `0x1000` in bytes.
    fn parse_length(text: &str) -> u64 {
        let t = text.trim();
        if let Some(k) = t.strip_suffix('K') {
            k.parse::<u64>().unwrap() << 10
        } else if let Some(m) = t.strip_suffix('M') {
            m.parse::<u64>().unwrap() << 20
        } else if let Some(h) = t.strip_prefix("0x") {
            u64::from_str_radix(h, 16).unwrap()
        } else {
            t.parse().unwrap()
        }
    }

    /// The length of `region` in a memory.x's MEMORY block.
    fn region_length(memory_x: &str, region: &str) -> Option<u64> {
        memory_x.lines().find_map(|l| {
            let (name, rest) = l.trim().split_once(':')?;
            (name.trim() == region).then(|| parse_length(rest.split("LENGTH =").nth(1).expect("a LENGTH")))
        })
    }

    #[test]
    fn the_table_matches_every_boards_memory_map() {
        let boards = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/boards");
        let mut names: Vec<String> = std::fs::read_dir(&boards)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .filter(|n| boards.join(n).join("memory.x").is_file())
            .collect();
        names.sort();
        let mut listed: Vec<&str> = BOARDS.iter().map(|b| b.name).collect();
        listed.sort();
        assert_eq!(names, listed, "every board directory has a row, and no other");
        for board in &BOARDS {
            let text = std::fs::read_to_string(boards.join(board.name).join("memory.x")).unwrap();
            assert_eq!(region_length(&text, "MODEL"), Some(board.partition_bytes), "{}: MODEL", board.name);
            assert_eq!(region_length(&text, "ARENA"), Some(board.arena_bytes), "{}: ARENA", board.name);
            let manifest = std::fs::read_to_string(boards.join(board.name).join("Cargo.toml")).unwrap();
            let f32_default = manifest.lines().any(|l| l.trim().starts_with("default") && l.contains("\"f32\""));
            assert_eq!(f32_default, board.runs_f32, "{}: f32 in the default build", board.name);
        }
    }
}
