//! UART drivers shared by boards (polled, `embedded_io`), one file per UART design.

pub mod cmsdk;
pub mod stm32;

pub use cmsdk::CmsdkUart;
pub use stm32::Stm32Usart;
