//! `sfp-harness check-silicon`: checks a silicon build of an STM32F405 board
//! (`build-firmware --board netduinoplus2 --silicon`) from its ELF, since no part is attached
//! here: the clock tree it programs (the `SFP_CLOCK` words, the very constants the firmware
//! writes to the RCC and the flash interface) decodes to a 168 MHz core within the part's
//! limits, and the vector table at the start of flash points at the ELF's own stack top,
//! reset handler and SysTick handler, with the whole image below the model partition (so
//! `probe-rs download`, `dfu-util -s 0x08000000` and the partition's address all agree).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, ensure, Context, Result};
use object::{Object, ObjectSection, ObjectSymbol};

/// The clock configuration as the firmware stores it (`Stm32Clock::words`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClockWords {
    /// The crystal in Hz.
    pub hse_hz: u32,
    /// RCC_PLLCFGR.
    pub pllcfgr: u32,
    /// RCC_CFGR (prescalers; SW added once the PLL locks).
    pub cfgr: u32,
    /// FLASH_ACR.
    pub flash_acr: u32,
    /// The core clock the firmware assumes.
    pub sysclk_hz: u32,
    /// The APB2 clock the firmware assumes (USART1's baud rate).
    pub pclk2_hz: u32,
}

impl ClockWords {
    /// Parses the seven words (magic `CLK1` first).
    pub fn parse(words: &[u32]) -> Result<Self> {
        ensure!(words.len() == 7, "SFP_CLOCK has {} words, not 7", words.len());
        ensure!(words[0] == u32::from_le_bytes(*b"CLK1"), "SFP_CLOCK does not start with CLK1");
        Ok(Self {
            hse_hz: words[1],
            pllcfgr: words[2],
            cfgr: words[3],
            flash_acr: words[4],
            sysclk_hz: words[5],
            pclk2_hz: words[6],
        })
    }
}

/// The clock tree decoded from the register values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClockTree {
    /// PLLM, PLLN, PLLP, PLLQ.
    pub m: u32,
    /// PLLN.
    pub n: u32,
    /// PLLP (2, 4, 6 or 8).
    pub p: u32,
    /// PLLQ.
    pub q: u32,
    /// Core (AHB) clock in Hz.
    pub sysclk_hz: f64,
    /// PLL48CK (USB, SDIO) in Hz.
    pub pll48_hz: f64,
    /// APB1 and APB2 clocks in Hz.
    pub apb_hz: (f64, f64),
    /// Flash wait states.
    pub wait_states: u32,
}

fn apb_divider(bits: u32) -> u32 {
    if bits & 0b100 == 0 {
        1
    } else {
        2 << (bits & 0b11)
    }
}

/// Decodes and checks `c` against RM0090's limits for the STM32F405 at 2.7-3.6 V, and that it
/// gives `want_hz` on the core.
pub fn check_clock(c: &ClockWords, want_hz: u32) -> Result<ClockTree> {
    let m = c.pllcfgr & 0x3f;
    let n = (c.pllcfgr >> 6) & 0x1ff;
    let p = 2 * (((c.pllcfgr >> 16) & 0b11) + 1);
    let q = (c.pllcfgr >> 24) & 0xf;
    ensure!(c.pllcfgr & (1 << 22) != 0, "the PLL's source is not the HSE (PLLSRC = 0)");
    ensure!((2..=63).contains(&m), "PLLM = {m} (2-63)");
    ensure!((50..=432).contains(&n), "PLLN = {n} (50-432)");
    ensure!((2..=15).contains(&q), "PLLQ = {q} (2-15)");
    let input = c.hse_hz as f64 / m as f64;
    ensure!((1e6..=2e6).contains(&input), "PLL input {:.3} MHz (1-2 MHz)", input / 1e6);
    let vco = input * n as f64;
    ensure!((100e6..=432e6).contains(&vco), "VCO {:.1} MHz (100-432 MHz)", vco / 1e6);
    let sysclk = vco / p as f64;
    let hpre = (c.cfgr >> 4) & 0xf;
    ensure!(hpre < 8, "AHB prescaler HPRE = {hpre:#b}: the core would not run at the PLL's rate");
    ensure!(c.cfgr & 0b11 == 0, "CFGR's SW is set before the PLL locks");
    let apb1 = sysclk / apb_divider((c.cfgr >> 10) & 0b111) as f64;
    let apb2 = sysclk / apb_divider((c.cfgr >> 13) & 0b111) as f64;
    ensure!(sysclk <= 168e6, "SYSCLK {:.1} MHz above 168 MHz", sysclk / 1e6);
    ensure!(apb1 <= 42e6, "APB1 {:.1} MHz above 42 MHz", apb1 / 1e6);
    ensure!(apb2 <= 84e6, "APB2 {:.1} MHz above 84 MHz", apb2 / 1e6);
    ensure!((sysclk - want_hz as f64).abs() < 1.0, "SYSCLK {:.3} MHz, not {} MHz", sysclk / 1e6, want_hz / 1_000_000);
    ensure!(
        (sysclk - c.sysclk_hz as f64).abs() < 1.0,
        "the firmware assumes {} Hz but programs {sysclk} Hz",
        c.sysclk_hz
    );
    ensure!(
        (apb2 - c.pclk2_hz as f64).abs() < 1.0,
        "the USART's baud rate assumes APB2 = {} Hz, it is {apb2}",
        c.pclk2_hz
    );
    // RM0090 table 10 (2.7-3.6 V): one wait state per 30 MHz above the first.
    let wait_states = c.flash_acr & 0b111;
    let needed = (sysclk / 30e6).ceil() as u32 - 1;
    ensure!(wait_states >= needed, "{wait_states} flash wait states at {:.0} MHz (needs {needed})", sysclk / 1e6);
    for (bit, name) in [(8, "prefetch"), (9, "instruction cache"), (10, "data cache")] {
        ensure!(c.flash_acr & (1 << bit) != 0, "FLASH_ACR leaves the {name} off");
    }
    Ok(ClockTree { m, n, p, q, sysclk_hz: sysclk, pll48_hz: vco / q as f64, apb_hz: (apb1, apb2), wait_states })
}

/// Checks the silicon ELF at `firmware` (clock tree at `want_hz`, vector table, layout) and
/// returns a summary.
pub fn check_silicon(firmware: &Path, want_hz: u32) -> Result<String> {
    let bytes = std::fs::read(firmware).with_context(|| format!("cannot read {}", firmware.display()))?;
    let file = object::File::parse(&*bytes).context("not an ELF image")?;
    let symbol = |name: &str| file.symbols().find(|s| s.name() == Ok(name));
    let address = |name: &str| symbol(name).map(|s| s.address() as u32).with_context(|| format!("no symbol {name}"));
    let words_at = |addr: u64, len: u64| -> Result<Vec<u32>> {
        let data = file
            .sections()
            .find_map(|s| s.data_range(addr, len).ok().flatten())
            .with_context(|| format!("no section holds {len} bytes at {addr:#x}"))?;
        Ok(data.chunks_exact(4).map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect())
    };
    let clock_symbol = symbol("SFP_CLOCK").context("no SFP_CLOCK: not a silicon build of an STM32F4 board")?;
    let clock = ClockWords::parse(&words_at(clock_symbol.address(), clock_symbol.size())?)?;
    let tree = check_clock(&clock, want_hz)?;

    let vectors = file.section_by_name(".vector_table").context("no .vector_table section")?;
    let table = words_at(vectors.address(), 16 * 4)?;
    let (model_start, ram_end) = (address("_model_start")?, address("_stack_start")?);
    let flash_start = vectors.address() as u32;
    ensure!(flash_start == 0x0800_0000, "the vector table is at {flash_start:#x}, not the start of flash 0x08000000");
    ensure!(table[0] == ram_end & !7, "initial SP {:#x}, the stack top is {ram_end:#x}", table[0]);
    let reset = address("Reset")?;
    ensure!(table[1] == reset | 1, "reset vector {:#x}, Reset is at {reset:#x} (Thumb bit set)", table[1]);
    let systick = address("SysTick")?;
    ensure!(table[15] == systick | 1, "SysTick vector {:#x}, SysTick is at {systick:#x}", table[15]);
    for s in file.sections() {
        let (start, size) = (s.address(), s.size());
        let in_flash = (0x0800_0000..0x0810_0000).contains(&start) && size > 0;
        if in_flash && start + size > model_start as u64 {
            bail!("section {} ends at {:#x}, inside the model partition at {model_start:#x}", s.name()?, start + size);
        }
    }
    let mut out = String::new();
    let _ = writeln!(
        out,
        "clock: SYSCLK {:.0} MHz = HSE {} MHz / M {} x N {} / P {} (VCO {:.0} MHz), PLL48 {:.0} MHz; APB1 {:.0} MHz, APB2 {:.0} MHz (USART1 rate); flash {} wait states, prefetch, I- and D-cache on",
        tree.sysclk_hz / 1e6,
        clock.hse_hz / 1_000_000,
        tree.m,
        tree.n,
        tree.p,
        clock.hse_hz as f64 / tree.m as f64 * tree.n as f64 / 1e6,
        tree.pll48_hz / 1e6,
        tree.apb_hz.0 / 1e6,
        tree.apb_hz.1 / 1e6,
        tree.wait_states
    );
    let _ = writeln!(
        out,
        "vector table at {flash_start:#010x}: SP {:#010x}, Reset {:#010x}, SysTick {:#010x}; image below the model partition at {model_start:#010x}",
        table[0], table[1], table[15]
    );
    let _ = write!(
        out,
        "flash: probe-rs download --chip STM32F405RGTx <elf>; policy: --binary-format bin --base-address {model_start:#010x}; DFU: dfu-util -a 0 -s {flash_start:#010x} -D fw.bin, dfu-util -a 0 -s {model_start:#010x}:leave -D policy.sfp"
    );
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The firmware's own formula (`Stm32Clock::mhz168`), written out.
    fn good(hse_mhz: u32) -> ClockWords {
        ClockWords {
            hse_hz: hse_mhz * 1_000_000,
            pllcfgr: (1 << 29) | (7 << 24) | (1 << 22) | (336 << 6) | hse_mhz,
            cfgr: (0b100 << 13) | (0b101 << 10),
            flash_acr: 5 | (1 << 8) | (1 << 9) | (1 << 10),
            sysclk_hz: 168_000_000,
            pclk2_hz: 84_000_000,
        }
    }

    #[test]
    fn the_168_mhz_trees_pass() {
        for hse in [25, 12, 8] {
            let tree = check_clock(&good(hse), 168_000_000).unwrap();
            assert_eq!((tree.sysclk_hz, tree.pll48_hz, tree.apb_hz), (168e6, 48e6, (42e6, 84e6)));
            assert_eq!(tree.wait_states, 5);
        }
    }

    #[test]
    fn wrong_trees_are_refused() {
        type Breaker = fn(&mut ClockWords);
        let cases: [(&str, Breaker); 7] = [
            ("not 168", |c| c.pllcfgr = (c.pllcfgr & !(0x1ff << 6)) | (288 << 6)),
            ("wait states", |c| c.flash_acr = (c.flash_acr & !7) | 4),
            ("prefetch", |c| c.flash_acr &= !(1 << 8)),
            ("APB2", |c| c.cfgr &= !(0b111 << 13)),
            ("HSE", |c| c.pllcfgr &= !(1 << 22)),
            ("assumes", |c| c.sysclk_hz = 16_000_000),
            ("crystal", |c| c.hse_hz = 8_000_000),
        ];
        for (what, break_it) in cases {
            let mut c = good(25);
            break_it(&mut c);
            assert!(check_clock(&c, 168_000_000).is_err(), "{what} passed");
        }
        let words = [
            u32::from_le_bytes(*b"CLK1"),
            25_000_000,
            good(25).pllcfgr,
            good(25).cfgr,
            good(25).flash_acr,
            168_000_000,
            84_000_000,
        ];
        assert_eq!(ClockWords::parse(&words).unwrap(), good(25));
        assert!(ClockWords::parse(&words[..6]).is_err());
    }
}
