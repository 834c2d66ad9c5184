//! The only uses of semihosting: reporting a fatal error and ending the run.
//!
//! Under QEMU (`-semihosting-config enable=on`) the message goes to the host and QEMU exits
//! with a failure status, so a broken firmware fails a test instead of hanging it. Bad input
//! from the link never comes here; it gets an `Error` reply.

use core::panic::PanicInfo;

use cortex_m_rt::{exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};

/// Reports `message` and stops with a failure exit status.
pub fn fatal(message: &str) -> ! {
    hprintln!("sfp firmware: fatal: {}", message);
    exit_failure()
}

fn exit_failure() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    // Only reached without a semihosting host (a board without a probe): stop here.
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &PanicInfo<'_>) -> ! {
    hprintln!("sfp firmware: panic: {}", info);
    exit_failure()
}

#[exception]
unsafe fn HardFault(frame: &ExceptionFrame) -> ! {
    hprintln!("sfp firmware: hard fault at pc {:#010x}, lr {:#010x}", frame.pc(), frame.lr());
    exit_failure()
}

#[exception]
unsafe fn DefaultHandler(irqn: i16) {
    hprintln!("sfp firmware: unexpected exception {}", irqn);
    exit_failure()
}
