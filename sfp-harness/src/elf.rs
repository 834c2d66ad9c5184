//! What the host reads from a firmware ELF (with the `object` crate): section sizes, the model
//! partition (`_model_start`/`_model_end` from the board's `memory.x`), the board's own
//! description (`SFP_BOARD`, see `sfp_firmware::board_info!`), its arena (the `ARENA` region of
//! `memory.x`: `_sfp_arena_start`/`_sfp_arena_end`) and what the build runs (`SFP_BUILD`). So
//! the partition address, the QEMU machine and the arena size each have one source: the board
//! crate.

use std::path::Path;

use anyhow::{bail, Context, Result};
use object::{Object, ObjectSection, ObjectSymbol, SectionFlags, SectionKind};
use sfp_core::blob::Precision;

/// Section sizes of a firmware image, by what they cost on the part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sizes {
    /// Executable code, in flash.
    pub text: u64,
    /// Read-only data (the vector table, constants, CRC tables), in flash.
    pub rodata: u64,
    /// Initialised statics: in RAM, with their initial values also in flash.
    pub data: u64,
    /// Zero-initialised and uninitialised statics, in RAM only.
    pub bss: u64,
}

impl Sizes {
    /// Flash the firmware occupies (text + rodata + data initialisers).
    pub fn flash(&self) -> u64 {
        self.text + self.rodata + self.data
    }

    /// RAM taken by statics (data + bss), not counting the stack.
    pub fn ram(&self) -> u64 {
        self.data + self.bss
    }
}

/// A board's description from its ELF (`key=value` lines of `SFP_BOARD`).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct BoardInfo {
    /// The board's name (its directory under `firmware-sim/boards`).
    pub name: String,
    /// The core (`cortex-m4`, …), also QEMU's `-cpu`.
    pub cpu: String,
    /// QEMU's `-machine`, or `none` where QEMU does not emulate the board.
    pub qemu_machine: String,
    /// How SysTick ticks map to instructions on this board.
    pub clock: String,
}

impl BoardInfo {
    /// Parses `key=value` lines; unknown keys are ignored, missing ones are errors.
    pub fn parse(text: &str) -> Result<Self> {
        let get = |key: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(key).and_then(|rest| rest.strip_prefix('=')))
                .map(str::to_string)
                .with_context(|| format!("the board description has no {key}"))
        };
        Ok(Self { name: get("name")?, cpu: get("cpu")?, qemu_machine: get("qemu_machine")?, clock: get("clock")? })
    }
}

/// The `precisions=` line of a build description: `sfp_core::Precision` names.
fn parse_precisions(text: &str) -> Result<Vec<Precision>> {
    let line = text.lines().find_map(|l| l.strip_prefix("precisions=")).context("SFP_BUILD has no precisions")?;
    line.split_whitespace()
        .map(|name| {
            Precision::ALL.into_iter().find(|p| p.name() == name).with_context(|| format!("unknown precision {name}"))
        })
        .collect()
}

/// What a firmware ELF says about itself.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Firmware {
    /// Section sizes.
    pub sizes: Sizes,
    /// The model partition `(start, end)`, when the image defines it.
    pub partition: Option<(u32, u32)>,
    /// The board description, when the image has one.
    pub board: Option<BoardInfo>,
    /// The policy arena's capacity in f32 words (the `ARENA` region of the board's
    /// `memory.x`, between `_sfp_arena_start` and `_sfp_arena_end`), when the image has one.
    pub arena_words: Option<u32>,
    /// The `RAM` region of `memory.x` (statics and stack) `(start, end)`, from
    /// `_sfp_ram_start` / `_sfp_ram_end`, when the image has them.
    pub ram: Option<(u32, u32)>,
    /// The blob precisions the image runs (`precisions=` of `SFP_BUILD`), when it says.
    pub precisions: Option<Vec<Precision>>,
}

/// ELF section flags.
const SHF_WRITE: u64 = 0x1;
const SHF_ALLOC: u64 = 0x2;
const SHF_EXECINSTR: u64 = 0x4;

impl Firmware {
    /// Reads an ELF image's sizes, partition and board.
    pub fn parse(bytes: &[u8]) -> Result<Self> {
        let file = object::File::parse(bytes).context("not an ELF image")?;
        if file.format() != object::BinaryFormat::Elf {
            bail!("not an ELF image");
        }
        let mut sizes = Sizes::default();
        for section in file.sections() {
            let SectionFlags::Elf { sh_flags } = section.flags() else { continue };
            if sh_flags & SHF_ALLOC == 0 {
                continue;
            }
            let size = section.size();
            if section.kind() == SectionKind::UninitializedData {
                sizes.bss += size;
            } else if sh_flags & SHF_EXECINSTR != 0 {
                sizes.text += size;
            } else if sh_flags & SHF_WRITE != 0 {
                sizes.data += size;
            } else {
                sizes.rodata += size;
            }
        }
        let symbol = |name: &str| file.symbols().find(|s| s.name() == Ok(name));
        let address = |name: &str| symbol(name).map(|s| s.address() as u32);
        let partition = match (address("_model_start"), address("_model_end")) {
            (Some(start), Some(end)) if end > start => Some((start, end)),
            _ => None,
        };
        let text = |name: &str| -> Result<Option<&str>> {
            let Some(s) = symbol(name) else { return Ok(None) };
            let section = s.section_index().and_then(|i| file.section_by_index(i).ok());
            let data = section.and_then(|sec| sec.data_range(s.address(), s.size()).ok().flatten());
            let data = data.with_context(|| format!("{name} lies outside the image's sections"))?;
            Ok(Some(std::str::from_utf8(data).with_context(|| format!("{name} is not UTF-8"))?))
        };
        let board = text("SFP_BOARD")?.map(BoardInfo::parse).transpose()?;
        let precisions = text("SFP_BUILD")?.map(parse_precisions).transpose()?;
        let arena_words = match (address("_sfp_arena_start"), address("_sfp_arena_end")) {
            (Some(start), Some(end)) if end >= start => Some((end - start) / 4),
            _ => None,
        };
        let ram = match (address("_sfp_ram_start"), address("_sfp_ram_end")) {
            (Some(start), Some(end)) if end > start => Some((start, end)),
            _ => None,
        };
        Ok(Self { sizes, partition, board, arena_words, ram, precisions })
    }

    /// Reads the ELF at `path`.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::parse(&bytes).with_context(|| format!("{} is not a firmware ELF", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use object::write::{Object as Writer, Symbol, SymbolSection};
    use object::{Architecture, BinaryFormat, Endianness, SymbolFlags, SymbolKind, SymbolScope};

    use super::*;

    /// A small ARM ELF with text, rodata (holding a board description), data and bss, and
    /// the partition symbols.
    fn tiny_elf(board: &[u8]) -> Vec<u8> {
        let mut w = Writer::new(BinaryFormat::Elf, Architecture::Arm, Endianness::Little);
        let text = w.add_section(vec![], b".text".to_vec(), SectionKind::Text);
        w.append_section_data(text, &[0u8; 100], 4);
        let rodata = w.add_section(vec![], b".rodata".to_vec(), SectionKind::ReadOnlyData);
        w.append_section_data(rodata, &[0u8; 20], 4);
        let offset = w.append_section_data(rodata, board, 1);
        let build = b"precisions=int8x16 int8x8\n";
        let build_at = w.append_section_data(rodata, build, 1);
        let data = w.add_section(vec![], b".data".to_vec(), SectionKind::Data);
        w.append_section_data(data, &[0u8; 8], 4);
        let bss = w.add_section(vec![], b".bss".to_vec(), SectionKind::UninitializedData);
        w.append_section_bss(bss, 4096, 4);
        let mut symbol = |name: &str, value: u64, size: u64, section: SymbolSection| {
            w.add_symbol(Symbol {
                name: name.as_bytes().to_vec(),
                value,
                size,
                kind: SymbolKind::Data,
                scope: SymbolScope::Linkage,
                weak: false,
                section,
                flags: SymbolFlags::None,
            });
        };
        symbol("_model_start", 0x40000, 0, SymbolSection::Absolute);
        symbol("_model_end", 0x80000, 0, SymbolSection::Absolute);
        symbol("SFP_BOARD", offset, board.len() as u64, SymbolSection::Section(rodata));
        symbol("SFP_BUILD", build_at, build.len() as u64, SymbolSection::Section(rodata));
        // An arena region of 1000 words, above a 32 KiB RAM region.
        symbol("_sfp_arena_start", 0x2000_8000, 0, SymbolSection::Absolute);
        symbol("_sfp_arena_end", 0x2000_8000 + 4000, 0, SymbolSection::Absolute);
        symbol("_sfp_ram_start", 0x2000_0000, 0, SymbolSection::Absolute);
        symbol("_sfp_ram_end", 0x2000_8000, 0, SymbolSection::Absolute);
        w.write().unwrap()
    }

    #[test]
    fn sizes_partition_and_board() {
        let board = b"name=mps2-an386\ncpu=cortex-m4\nqemu_machine=mps2-an386\nclock=40 per tick\n";
        let fw = Firmware::parse(&tiny_elf(board)).unwrap();
        let build_len = "precisions=int8x16 int8x8\n".len() as u64;
        assert_eq!(fw.sizes, Sizes { text: 100, rodata: 20 + board.len() as u64 + build_len, data: 8, bss: 4096 });
        assert_eq!(fw.arena_words, Some(1000));
        assert_eq!(fw.ram, Some((0x2000_0000, 0x2000_8000)));
        assert_eq!(fw.precisions, Some(vec![Precision::Int8x16, Precision::Int8x8]));
        assert_eq!(fw.sizes.ram(), 4104);
        assert_eq!(fw.partition, Some((0x40000, 0x80000)));
        let info = fw.board.unwrap();
        assert_eq!(
            (info.name.as_str(), info.cpu.as_str(), info.qemu_machine.as_str()),
            ("mps2-an386", "cortex-m4", "mps2-an386")
        );
    }

    #[test]
    fn rejects_non_elf_truncation_and_incomplete_boards() {
        assert!(Firmware::parse(b"not an elf at all").is_err());
        let bytes = tiny_elf(b"name=x\n");
        assert!(Firmware::parse(&bytes).unwrap_err().to_string().contains("no cpu"));
        assert!(Firmware::parse(&bytes[..bytes.len() / 2]).is_err());
    }
}
