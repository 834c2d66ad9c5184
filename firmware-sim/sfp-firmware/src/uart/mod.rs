//! UART drivers shared by boards (polled, `embedded_io`), one file per UART design.

pub mod cmsdk;

pub use cmsdk::CmsdkUart;
