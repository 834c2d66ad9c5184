//! What happens when the firmware cannot go on: a panic, a fault, an unexpected exception.
//!
//! With the `semihosting` feature (QEMU, or a board under a debug probe) the message goes to
//! the host and the run ends with a failure status, so a broken firmware fails a test instead
//! of hanging it. Without it (a board on its own) the part resets. Bad input from the link
//! never comes here; it gets an `Error` reply.

use core::panic::PanicInfo;

use cortex_m_rt::{exception, ExceptionFrame};

/// Reports `message` and stops.
pub fn fatal(message: &str) -> ! {
    fail(format_args!("fatal: {message}"))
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
    report(format_args!("panic: {info}"));
    stop()
}

#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    report(format_args!("hard fault at pc {:#010x}, lr {:#010x}", frame.pc(), frame.lr()));
    stop()
}

#[exception]
unsafe fn DefaultHandler(irqn: i16) {
    report(format_args!("unexpected exception {irqn}"));
    stop()
}
