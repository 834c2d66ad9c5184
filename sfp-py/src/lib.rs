//! `sfp` from Python: the extension module `sfp._native`, wrapped with numpy by the pure
//! Python package in `python/sfp/` (that package is the API users import).
//!
//! - `blob::Blob`: a blob in memory (load, save, convert a training bundle to one).
//! - `policy::Policy`: the host runtime, `reset(seed)` / `step(obs)` / `window()`.
//! - `device::Device`: the same policy on the emulated MCU (QEMU) or a serial board.
//! - `errors`: one Python exception class per kind of runtime error.

mod blob;
mod device;
mod errors;
mod policy;

use pyo3::prelude::*;

/// The module `sfp._native`.
#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_class::<blob::Blob>()?;
    m.add_class::<policy::Policy>()?;
    m.add_class::<device::Device>()?;
    Ok(())
}
