//! What happens when the firmware cannot go on: a panic, a fault, an unexpected exception.
//!
//! With the `semihosting` feature (QEMU, or a board under a debug probe) the message goes to
//! the host and the run ends with a failure status, so a broken firmware fails a test instead
//! of hanging it. Without it (a board on its own) the part resets. Bad input from the link
//! never comes here; it gets an `Error` reply.

//!
//! The firmware's own messages are written without `core::fmt` (a few plain pieces: text,
//! a decimal, a hexadecimal word), so the formatting machinery takes no flash in the
//! firmware image (`netduinoplus2` has 128 KiB for code); a panic's message is reported when
//! it is a plain string, with its location always. [`fail`] and [`finish`] format, for the
//! check binaries.

use core::panic::PanicInfo;

use cortex_m_rt::{exception, ExceptionFrame};

/// One piece of a message written without `core::fmt`.
#[derive(Clone, Copy)]
enum Piece<'a> {
    Text(&'a str),
    Decimal(u32),
    Hex(u32),
}

/// Writes `pieces` and a newline after `sfp firmware: `.
#[cfg(feature = "semihosting")]
fn report_pieces(pieces: &[Piece<'_>]) {
    let Ok(mut out) = cortex_m_semihosting::hio::hstdout() else { return };
    let _ = out.write_all(b"sfp firmware: ");
    for piece in pieces {
        let mut digits = [0u8; 10];
        let bytes: &[u8] = match *piece {
            Piece::Text(t) => t.as_bytes(),
            Piece::Decimal(mut v) => {
                let mut at = digits.len();
                loop {
                    at -= 1;
                    digits[at] = b'0' + (v % 10) as u8;
                    v /= 10;
                    if v == 0 {
                        break;
                    }
                }
                &digits[at..]
            }
            Piece::Hex(v) => {
                digits[0] = b'0';
                digits[1] = b'x';
                for i in 0..8 {
                    let nibble = (v >> (28 - 4 * i)) & 0xf;
                    digits[2 + i] = if nibble < 10 { b'0' + nibble as u8 } else { b'a' + nibble as u8 - 10 };
                }
                &digits[..]
            }
        };
        let _ = out.write_all(bytes);
    }
    let _ = out.write_all(b"\n");
}

#[cfg(not(feature = "semihosting"))]
fn report_pieces(pieces: &[Piece<'_>]) {
    #[cfg(feature = "defmt")]
    for piece in pieces {
        match *piece {
            Piece::Text(t) => defmt::error!("sfp firmware: {=str}", t),
            Piece::Decimal(v) => defmt::error!("{=u32}", v),
            Piece::Hex(v) => defmt::error!("{=u32:#x}", v),
        }
    }
    let _ = pieces;
}

/// Reports `message` and stops.
pub fn fatal(message: &str) -> ! {
    report_pieces(&[Piece::Text("fatal: "), Piece::Text(message)]);
    stop()
}

/// Reports a formatted `message` and stops, as [`fatal`] does.
pub fn fail(message: core::fmt::Arguments<'_>) -> ! {
    report(message);
    stop()
}

/// Reports `message` and ends the run successfully (a check binary's last word): exit status 0
/// under semihosting, a wait for interrupts without it.
pub fn finish(message: core::fmt::Arguments<'_>) -> ! {
    report(message);
    #[cfg(feature = "semihosting")]
    cortex_m_semihosting::debug::exit(cortex_m_semihosting::debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

#[cfg(feature = "semihosting")]
fn report(message: core::fmt::Arguments<'_>) {
    cortex_m_semihosting::hprintln!("sfp firmware: {}", message);
}

#[cfg(not(feature = "semihosting"))]
fn report(message: core::fmt::Arguments<'_>) {
    #[cfg(feature = "defmt")]
    defmt::error!("sfp firmware: {}", defmt::Display2Format(&message));
    let _ = message;
}

#[cfg(feature = "semihosting")]
fn stop() -> ! {
    cortex_m_semihosting::debug::exit(cortex_m_semihosting::debug::EXIT_FAILURE);
    // Only reached without a semihosting host: stop here.
    loop {
        cortex_m::asm::wfi();
    }
}

#[cfg(not(feature = "semihosting"))]
fn stop() -> ! {
    cortex_m::peripheral::SCB::sys_reset()
}

#[panic_handler]
fn panic(info: &PanicInfo<'_>) -> ! {
    let (file, line, column) = info.location().map_or(("?", 0, 0), |l| (l.file(), l.line(), l.column()));
    let message = info.message().as_str().unwrap_or("(a formatted message)");
    report_pieces(&[
        Piece::Text("panic at "),
        Piece::Text(file),
        Piece::Text(":"),
        Piece::Decimal(line),
        Piece::Text(":"),
        Piece::Decimal(column),
        Piece::Text(": "),
        Piece::Text(message),
    ]);
    stop()
}

#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    report_pieces(&[Piece::Text("hard fault at pc "), Piece::Hex(frame.pc()), Piece::Text(", lr "), Piece::Hex(frame.lr())]);
    stop()
}

#[exception]
unsafe fn DefaultHandler(irqn: i16) {
    let sign = if irqn < 0 { "-" } else { "" };
    report_pieces(&[Piece::Text("unexpected exception "), Piece::Text(sign), Piece::Decimal(irqn.unsigned_abs() as u32)]);
    stop()
}
