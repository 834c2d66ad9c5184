//! Whether a blob fits a firmware image, checked on the host before the device starts: the
//! model partition (flash), the arena region (RAM) and the precisions the build runs, each
//! read from the ELF (`memory.x` is their one source). A refusal names the need, the room and
//! the fix; the device would only answer `Error{NoModel, <fault>}`.

use anyhow::{bail, Result};
use sfp_core::blob::Precision;
use sfp_core::Model;

use crate::elf::Firmware;

/// What a blob needs of a device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Need {
    /// Blob length in bytes (flash).
    pub blob_bytes: u64,
    /// Arena in f32 words (RAM).
    pub arena_words: u64,
    /// The blob's precision.
    pub precision: Precision,
}

impl Need {
    /// Reads the need from a blob; `None` where the blob does not parse (the device then
    /// reports the fault itself).
    pub fn of(blob: &[u8]) -> Option<Self> {
        let model = Model::from_blob(blob).ok()?;
        Some(Self {
            blob_bytes: blob.len() as u64,
            arena_words: model.arena_len() as u64,
            precision: model.precision(),
        })
    }
}

/// Refuses `blob` if `image` cannot run it, naming need, room and fix.
pub fn check(image: &Firmware, blob: &[u8]) -> Result<()> {
    let board = image.board.as_ref().map_or("this", |b| b.name.as_str());
    if let Some((start, end)) = image.partition {
        let room = (end - start) as u64;
        let len = blob.len() as u64;
        if len > room {
            bail!(
                "the blob does not fit {board}'s flash: it is {len} bytes, the model partition holds {room} bytes \
                 at {start:#x} (MODEL in firmware-sim/boards/{board}/memory.x); fix: quantise it \
                 (sfp-export convert --quantize int8), train smaller down_dims, or use a board with more flash \
                 (sfp-export inspect lists each board's room)"
            );
        }
    }
    let Some(need) = Need::of(blob) else { return Ok(()) };
    if let Some(precisions) = &image.precisions {
        if !precisions.contains(&need.precision) {
            let runs: Vec<&str> = precisions.iter().map(|p| p.name()).collect();
            bail!(
                "{board}'s firmware does not run {} blobs (this build runs {}); fix: convert with \
                 sfp-export convert --quantize int8{}",
                need.precision.name(),
                runs.join(", "),
                if image.board.as_ref().is_some_and(|b| b.name == "netduinoplus2") {
                    ""
                } else {
                    ", or build without --int8-only"
                }
            );
        }
    }
    if let Some(room) = image.arena_words.map(u64::from) {
        if need.arena_words > room {
            let ram = image.ram.map_or(String::new(), |(s, e)| {
                format!("; the other {} bytes of RAM at {s:#x} hold the statics and the stack", e - s)
            });
            bail!(
                "the policy does not fit {board}'s RAM: its arena needs {} words ({} bytes), the firmware's arena \
                 region has {room} words ({} bytes; ARENA in firmware-sim/boards/{board}/memory.x{ram}); fix: \
                 {}smaller down_dims or window, or a board with more RAM (sfp-export inspect lists each board's room)",
                need.arena_words,
                4 * need.arena_words,
                4 * room,
                match need.precision {
                    Precision::F32 => "int8 (sfp-export convert --quantize int8: a smaller arena), ",
                    Precision::Int8x16 => "8-bit activations (sfp-export convert --quantize int8 --activations 8), ",
                    _ => "",
                }
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::elf::{BoardInfo, Sizes};

    fn image(arena_words: u32, partition: u32, precisions: Vec<Precision>) -> Firmware {
        Firmware {
            sizes: Sizes::default(),
            partition: Some((0x0802_0000, 0x0802_0000 + partition)),
            board: Some(BoardInfo { name: "netduinoplus2".into(), ..Default::default() }),
            arena_words: Some(arena_words),
            ram: Some((0x2000_0000, 0x2000_8000)),
            precisions: Some(precisions),
        }
    }

    #[test]
    fn refusals_name_need_room_and_fix() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/small_w8_k5");
        let blob =
            sfp_export::AlignedBytes::new(&sfp_export::convert_f32(&sfp_export::Bundle::load(&dir).unwrap()).unwrap());
        let need = Need::of(blob.as_bytes()).unwrap();
        let all = Precision::ALL.to_vec();
        let fits = image(need.arena_words as u32, 1 << 20, all.clone());
        check(&fits, blob.as_bytes()).unwrap();

        let short = image(need.arena_words as u32 - 1, 1 << 20, all.clone());
        let e = check(&short, blob.as_bytes()).unwrap_err().to_string();
        assert!(e.contains(&format!("needs {} words", need.arena_words)), "{e}");
        assert!(e.contains(&format!("has {} words", need.arena_words - 1)), "{e}");
        assert!(e.contains("fix:") && e.contains("RAM"), "{e}");

        let small_flash = image(u32::MAX / 8, need.blob_bytes as u32 - 1, all);
        let e = check(&small_flash, blob.as_bytes()).unwrap_err().to_string();
        assert!(e.contains(&format!("it is {} bytes", need.blob_bytes)), "{e}");
        assert!(e.contains(&format!("holds {} bytes", need.blob_bytes - 1)), "{e}");

        let other: Vec<Precision> = Precision::ALL.into_iter().filter(|p| *p != need.precision).collect();
        let e = check(&image(u32::MAX / 8, 1 << 20, other), blob.as_bytes()).unwrap_err().to_string();
        assert!(e.contains("does not run") && e.contains(need.precision.name()), "{e}");
    }
}
