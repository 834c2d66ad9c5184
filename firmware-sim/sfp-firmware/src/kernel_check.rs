//! The on-target kernel check: the integer kernels of the backend this build runs
//! (`sfp_core::backend::DefaultKernels`, the Cortex-M DSP kernels on a DSP core) against the
//! scalar reference on pseudo-random shapes (`sfp_core::backend::self_check`). A board's
//! `kernel-check` binary calls [`run`]; `firmware-sim/ci.sh` runs it in QEMU, so the inline
//! assembly is checked output for output in CI, not only on the default policy's shapes.

use sfp_core::backend::self_check::check_integer_kernels;
use sfp_core::backend::DefaultKernels;

use crate::fatal::{fail, finish};

/// Cases per run: every kind of case thousands of times (about 3 s in QEMU).
pub const CASES: u32 = 20_000;
/// The seed the cases are drawn from.
pub const SEED: u64 = 0x5f9_c0de;

/// Runs the check in `memory` (at least `self_check::MEMORY_BYTES`) and ends the run: exit
/// status 0 with the number of outputs compared, or a fatal error naming the first mismatch.
pub fn run(memory: &mut [u64]) -> ! {
    match check_integer_kernels::<DefaultKernels>(SEED, CASES, memory) {
        Ok(outputs) => finish(format_args!(
            "kernel check passed: {CASES} cases, {outputs} outputs equal to the reference ({})",
            core::any::type_name::<DefaultKernels>()
        )),
        Err(e) => fail(format_args!("kernel check failed: {e}")),
    }
}
