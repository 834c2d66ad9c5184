//! Just enough of ELF32 (little-endian) to size a firmware image and read a linker symbol,
//! so the report needs no binutils and the partition address has one source: `memory.x`.

use anyhow::{bail, Context, Result};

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

const SHF_WRITE: u32 = 0x1;
const SHF_ALLOC: u32 = 0x2;
const SHF_EXECINSTR: u32 = 0x4;
const SHT_SYMTAB: u32 = 2;
const SHT_NOBITS: u32 = 8;

struct Section {
    kind: u32,
    flags: u32,
    offset: usize,
    size: usize,
    link: usize,
}

/// A parsed ELF32 image.
pub struct Elf<'a> {
    bytes: &'a [u8],
    sections: Vec<Section>,
}

fn u16_at(b: &[u8], at: usize) -> Result<u16> {
    let s = b.get(at..at + 2).context("ELF truncated")?;
    Ok(u16::from_le_bytes([s[0], s[1]]))
}

fn u32_at(b: &[u8], at: usize) -> Result<u32> {
    let s = b.get(at..at + 4).context("ELF truncated")?;
    Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

impl<'a> Elf<'a> {
    /// Parses the section table.
    pub fn parse(bytes: &'a [u8]) -> Result<Self> {
        if bytes.get(..6) != Some(&[0x7f, b'E', b'L', b'F', 1, 1][..]) {
            bail!("not a little-endian ELF32 file");
        }
        let shoff = u32_at(bytes, 0x20)? as usize;
        let shentsize = u16_at(bytes, 0x2e)? as usize;
        let shnum = u16_at(bytes, 0x30)? as usize;
        if shentsize < 40 {
            bail!("ELF section headers too small");
        }
        let sections = (0..shnum)
            .map(|i| {
                let h = shoff + i * shentsize;
                Ok(Section {
                    kind: u32_at(bytes, h + 4)?,
                    flags: u32_at(bytes, h + 8)?,
                    offset: u32_at(bytes, h + 16)? as usize,
                    size: u32_at(bytes, h + 20)? as usize,
                    link: u32_at(bytes, h + 24)? as usize,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { bytes, sections })
    }

    /// Sizes of the loaded sections, classified by their flags (as `size` does).
    pub fn sizes(&self) -> Sizes {
        let mut s = Sizes::default();
        for sec in self.sections.iter().filter(|s| s.flags & SHF_ALLOC != 0) {
            let size = sec.size as u64;
            if sec.kind == SHT_NOBITS {
                s.bss += size;
            } else if sec.flags & SHF_EXECINSTR != 0 {
                s.text += size;
            } else if sec.flags & SHF_WRITE != 0 {
                s.data += size;
            } else {
                s.rodata += size;
            }
        }
        s
    }

    /// The value of the symbol called `name`, if the image has a symbol table with it.
    pub fn symbol(&self, name: &str) -> Result<Option<u32>> {
        let Some(symtab) = self.sections.iter().find(|s| s.kind == SHT_SYMTAB) else { return Ok(None) };
        let strtab = self.sections.get(symtab.link).context("ELF symbol table has no string table")?;
        let strings = self.bytes.get(strtab.offset..strtab.offset + strtab.size).context("ELF truncated")?;
        for i in 0..symtab.size / 16 {
            let at = symtab.offset + i * 16;
            let name_at = u32_at(self.bytes, at)? as usize;
            let found = strings.get(name_at..).and_then(|s| s.split(|&b| b == 0).next()).unwrap_or_default();
            if found == name.as_bytes() {
                return Ok(Some(u32_at(self.bytes, at + 4)?));
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal ELF32: null section, .text (4 bytes), .rodata, .data, .bss, .symtab, .strtab.
    fn tiny_elf() -> Vec<u8> {
        let strtab = b"\0_model_start\0other\0".to_vec();
        let mut symtab = vec![0u8; 16];
        for (name, value) in [(1u32, 0x40000u32), (14, 7)] {
            let mut sym = [0u8; 16];
            sym[0..4].copy_from_slice(&name.to_le_bytes());
            sym[4..8].copy_from_slice(&value.to_le_bytes());
            symtab.extend_from_slice(&sym);
        }
        let mut body = vec![0u8; 52];
        let sym_off = body.len();
        body.extend_from_slice(&symtab);
        let str_off = body.len();
        body.extend_from_slice(&strtab);
        let shoff = body.len();
        let sections: [(u32, u32, usize, usize, u32); 7] = [
            (0, 0, 0, 0, 0),
            (1, SHF_ALLOC | SHF_EXECINSTR, 0, 100, 0),
            (1, SHF_ALLOC, 0, 20, 0),
            (1, SHF_ALLOC | SHF_WRITE, 0, 8, 0),
            (SHT_NOBITS, SHF_ALLOC | SHF_WRITE, 0, 4096, 0),
            (SHT_SYMTAB, 0, sym_off, symtab.len(), 6),
            (3, 0, str_off, strtab.len(), 0),
        ];
        for (kind, flags, offset, size, link) in sections {
            let mut h = [0u8; 40];
            h[4..8].copy_from_slice(&kind.to_le_bytes());
            h[8..12].copy_from_slice(&flags.to_le_bytes());
            h[16..20].copy_from_slice(&(offset as u32).to_le_bytes());
            h[20..24].copy_from_slice(&(size as u32).to_le_bytes());
            h[24..28].copy_from_slice(&link.to_le_bytes());
            body.extend_from_slice(&h);
        }
        body[..6].copy_from_slice(&[0x7f, b'E', b'L', b'F', 1, 1]);
        body[0x20..0x24].copy_from_slice(&(shoff as u32).to_le_bytes());
        body[0x2e..0x30].copy_from_slice(&40u16.to_le_bytes());
        body[0x30..0x32].copy_from_slice(&7u16.to_le_bytes());
        body
    }

    #[test]
    fn sizes_and_symbols() {
        let bytes = tiny_elf();
        let elf = Elf::parse(&bytes).unwrap();
        assert_eq!(elf.sizes(), Sizes { text: 100, rodata: 20, data: 8, bss: 4096 });
        assert_eq!(elf.sizes().flash(), 128);
        assert_eq!(elf.sizes().ram(), 4104);
        assert_eq!(elf.symbol("_model_start").unwrap(), Some(0x40000));
        assert_eq!(elf.symbol("other").unwrap(), Some(7));
        assert_eq!(elf.symbol("missing").unwrap(), None);
    }

    #[test]
    fn rejects_non_elf_and_truncation() {
        assert!(Elf::parse(b"not an elf at all").is_err());
        let bytes = tiny_elf();
        assert!(Elf::parse(&bytes[..bytes.len() - 20]).is_err());
    }
}
