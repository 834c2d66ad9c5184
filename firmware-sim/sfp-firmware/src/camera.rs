//! Cameras: where a policy with an image input takes each control step's frame from.
//!
//! The trait and the link-fed camera live in `sfp-link` (host-tested, the same code in the
//! firmware and the in-process device) and are re-exported here for boards:
//!
//! - [`CameraSource`][]: `shape()` (the frames' width, height and [`PixelFormat`], where fixed)
//!   and `capture(k)` (the frame of step `k`, borrowed from the camera's frame buffer);
//! - [`LinkCamera`]: the frames the host sends over the link (`FrameBegin` / `FrameChunk`,
//!   `docs/protocol.md`), held in the frame buffer the serve loop's handler carves from the
//!   arena behind the policy (`sfp_link::Handler::camera`);
//! - the device's own camera behind `sfp_link::Platform::capture`, filled into the same frame
//!   buffer by a `FrameCapture` request (`docs/protocol.md`). Under QEMU that is the
//!   semihosting camera (`semihosting_camera`: one file read per frame, because the emulated
//!   UART moves 17 KB/s); a board's camera port plugs in at the same method.
//!
//! A board with a camera port adds its own, e.g. on an STM32F407/F7/H7 a DCMI driver: the
//! sensor set up over I2C (SCCB) for its output format, the DCMI's crop window (`DCMI_CWSTRT`,
//! `DCMI_CWSIZE`) cut to 96 × 96, a DMA stream from `DCMI_DR` into a word-aligned slice of
//! the arena's free part, and `capture` starting a snapshot (`DCMI_CR.CM`, `CAPTURE`) and
//! waiting for the frame-complete flag before it lends the buffer out. `docs/camera.md` has
//! the real-board path: registers, formats, DMA streams and where the frame sits in RAM.

pub use sfp_link::camera::{CameraError, CameraSource, Frame, FrameShape, LinkCamera};
pub use sfp_link::protocol::PixelFormat;
