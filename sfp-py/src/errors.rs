//! Typed Python exceptions for the runtime's errors: `except sfp.InputError` catches a bad
//! observation without catching a corrupt blob. Every one derives from `sfp.SfpError`.

use pyo3::create_exception;
use pyo3::prelude::*;
use sfp_core::Error;

create_exception!(sfp, SfpError, pyo3::exceptions::PyException, "Any error of the sfp runtime.");
create_exception!(
    sfp,
    BlobError,
    SfpError,
    "A blob that does not load: truncated, corrupted, another version, a tensor missing or misshapen."
);
create_exception!(
    sfp,
    ExportError,
    SfpError,
    "A training bundle that does not convert (config.json, model.safetensors, calibration)."
);
create_exception!(
    sfp,
    InputError,
    SfpError,
    "An input the policy refuses: wrong length, NaN or infinite, outside the normaliser's range."
);
create_exception!(
    sfp,
    PolicyFailure,
    SfpError,
    "The policy could not produce an action (a non-finite output; the next step warms up again)."
);
create_exception!(
    sfp,
    DeviceError,
    SfpError,
    "The device (QEMU or a board) failed to start, answered with an error, or went silent."
);

/// Adds the exception classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("SfpError", py.get_type::<SfpError>())?;
    m.add("BlobError", py.get_type::<BlobError>())?;
    m.add("ExportError", py.get_type::<ExportError>())?;
    m.add("InputError", py.get_type::<InputError>())?;
    m.add("PolicyFailure", py.get_type::<PolicyFailure>())?;
    m.add("DeviceError", py.get_type::<DeviceError>())?;
    Ok(())
}

/// The Python exception of an `sfp-core` error, with its message.
pub fn core_error(e: Error) -> PyErr {
    let message = e.to_string();
    match e {
        Error::BufferLength { .. }
        | Error::NonFiniteObservation { .. }
        | Error::ObservationOutOfRange { .. }
        | Error::NoiseOutOfRange { .. }
        | Error::ObservationKind { .. } => InputError::new_err(message),
        Error::NonFiniteOutput | Error::NoiseExhausted | Error::UnscheduledTime | Error::ArenaTooSmall { .. } => {
            PolicyFailure::new_err(message)
        }
        _ => BlobError::new_err(message),
    }
}

/// An `sfp-export` error (a bundle that does not convert).
pub fn export_error(e: sfp_export::ExportError) -> PyErr {
    ExportError::new_err(e.to_string())
}

/// A device error, with its cause chain.
pub fn device_error(e: impl std::fmt::Display) -> PyErr {
    DeviceError::new_err(format!("{e:#}"))
}

/// An input the binding refuses before it reaches the device (e.g. a frame of the wrong size).
pub fn input_error(message: String) -> PyErr {
    InputError::new_err(message)
}
