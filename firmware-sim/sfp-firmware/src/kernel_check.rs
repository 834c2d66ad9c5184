//! The on-target kernel check: the integer kernels of the backend this build runs
//! (`sfp_core::backend::DefaultKernels`, the Cortex-M DSP kernels on a DSP core) against the
//! scalar reference on pseudo-random shapes, and its quantised element-wise passes (the
//! Helium ones on the M55) against their definitions (`sfp_core::backend::kernel_check`). A board's
//! `kernel-check` binary calls [`run`]; `firmware-sim/ci.sh` runs it in QEMU, so the inline
//! assembly is checked output for output in CI, not only on the default policy's shapes.

use sfp_core::backend::kernel_check::{check_elementwise_passes, check_integer_kernels};
use sfp_core::backend::DefaultKernels;

use crate::fatal::{fail, finish};

/// Cases per run: every kind of case thousands of times (about 3 s in QEMU).
pub const CASES: u32 = 20_000;
/// Element-wise cases per run.
pub const ELEMENTWISE_CASES: u32 = 3_000;
/// The seed the cases are drawn from.
pub const SEED: u64 = 0x5f9_c0de;

/// Words of memory [`run`] needs.
pub const MEMORY_WORDS: usize = sfp_core::backend::kernel_check::MEMORY_BYTES / 8;

/// The whole of a board's `kernel-check` binary (`src/bin/kernel-check.rs`): an entry point
/// that runs [`run`] in the board's arena region (the memory the firmware gives a policy, see
/// [`crate::arena`]). The board crate depends on `cortex-m-rt`.
#[macro_export]
macro_rules! kernel_check_main {
    () => {
        #[cortex_m_rt::entry]
        fn main() -> ! {
            let Some(memory) = $crate::arena::take_u64() else { $crate::fatal::fatal("arena taken twice") };
            if memory.len() < $crate::kernel_check::MEMORY_WORDS {
                $crate::fatal::fatal("the board's arena is smaller than the kernel check's memory")
            }
            $crate::kernel_check::run(&mut memory[..$crate::kernel_check::MEMORY_WORDS])
        }
    };
}

/// Runs the check in `memory` (at least `kernel_check::MEMORY_BYTES`) and ends the run: exit
/// status 0 with the number of outputs compared, or a fatal error naming the first mismatch.
pub fn run(memory: &mut [u64]) -> ! {
    let checks = check_integer_kernels::<DefaultKernels>(SEED, CASES, memory).and_then(|outputs| {
        Ok((outputs, check_elementwise_passes::<DefaultKernels>(SEED, ELEMENTWISE_CASES, memory)?))
    });
    match checks {
        Ok((outputs, values)) => finish(format_args!(
            "kernel check passed: {CASES} cases, {outputs} outputs equal to the reference; \
             {ELEMENTWISE_CASES} element-wise cases, {values} outputs equal to the definitions ({})",
            core::any::type_name::<DefaultKernels>()
        )),
        Err(e) => fail(format_args!("kernel check failed: {e}")),
    }
}
