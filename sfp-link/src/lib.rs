//! `sfp-link`: the serial link between an sfp host (an environment, a test harness) and a
//! device running a Shifted Flow Policy.
//!
//! One crate holds everything both ends must agree on, so they cannot drift apart:
//!
//! - [`protocol`]: the messages. Host → device [`Request`]: `Reset{seed}`, `Observation{k,
//!   values}`, `Noise{rows}` (injected noise for golden runs), `Stats`, `Profile`,
//!   `FrameBegin` / `FrameChunk` (a camera frame in numbered chunks). Device → host
//!   [`Response`]: `Ready{blob info}`, `Queued`, `Action{k, values, evaluations,
//!   instructions}`, `Stats`, `Profile`, `FrameAwaiting`, `FrameHeld`, `Error{code, detail}`.
//!   Strictly one reply per request.
//! - [`camera`]: the device's frame buffer ([`camera::FrameStore`]) and the
//!   [`camera::CameraSource`] trait a camera (the link, a board's DCMI port) implements.
//! - [`frame`]: `COBS(postcard(message) ‖ CRC-32) ‖ 0x00` framing with a bounded receiver;
//!   [`reply`]: the device's small encoder of its replies (postcard's bytes, less flash).
//! - [`partition`]: finding and checking the blob in the device's model partition.
//! - [`handler`] and [`server`]: the device loop itself, as plain `no_std` code, so the same
//!   logic runs in the firmware (over the UART) and in-process on the host (no emulator).
//!
//! Guarantees: `#![no_std]`, no allocation, every buffer has a fixed size stated here; a
//! malformed, oversized, corrupted or out-of-order frame gets an [`Response::Error`] and the
//! device keeps serving; nothing indexes out of bounds or waits for bytes that may never come
//! (a receiver only ever waits for the next `0x00`).
//!
//! ```
//! use sfp_link::frame::{decode, write_frame, FrameDecoder, CRC_LEN};
//! use sfp_link::protocol::{Request, MAX_PAYLOAD};
//!
//! let mut wire = Vec::new();
//! let mut scratch = [0u8; MAX_PAYLOAD + CRC_LEN];
//! write_frame(&Request::Reset { seed: 7 }, &mut scratch, |b| wire.push(b)).unwrap();
//!
//! let mut rx = FrameDecoder::new();
//! let mut got = None;
//! for b in wire {
//!     if let Some(frame) = rx.push(b) {
//!         got = Some(decode::<Request>(frame.unwrap()).unwrap());
//!     }
//! }
//! assert_eq!(got, Some(Request::Reset { seed: 7 }));
//! ```
#![no_std]
#![forbid(unsafe_code)]

pub mod camera;
pub mod cobs_encode;
pub mod frame;
pub mod handler;
pub mod noise_queue;
pub mod partition;
pub mod protocol;
pub mod reply;
pub mod server;

pub use frame::{FrameDecoder, FrameError};
pub use handler::{Handler, Platform, Unmeasured};
pub use partition::{load, LoadedModel};
pub use protocol::{BlobInfo, DeviceStats, ErrorCode, FrameInfo, ModelFault, PixelFormat, Request, Response, StackUse};
pub use server::Server;
