//! Framing: `COBS(postcard(message) ‖ CRC-32 LE) ‖ 0x00`.
//!
//! The CRC sits inside the COBS block, so a corrupted byte anywhere (payload or checksum) is
//! caught, and the `0x00` delimiter cannot appear inside a frame. The receiver keeps at most
//! [`MAX_FRAME`] bytes: a longer frame is discarded up to its delimiter and reported once, so a
//! stream of garbage can neither hang the receiver nor make it index out of bounds.

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::cobs_encode;
use crate::protocol::{Response, MAX_PAYLOAD};

/// The CRC of a frame: the blob's own (CRC-32/ISO-HDLC, as zlib computes it).
pub use sfp_core::blob::CRC;
/// Bytes of the checksum at the end of a decoded frame.
pub const CRC_LEN: usize = 4;
/// Longest encoded frame, without its delimiter: the receive buffer size.
pub const MAX_FRAME: usize = cobs_encode::max_encoded_len(MAX_PAYLOAD + CRC_LEN);
/// The frame delimiter. An empty frame (two delimiters in a row) is ignored, so a host may
/// send a lone `0x00` to flush whatever partial bytes a receiver holds.
pub const DELIMITER: u8 = 0x00;

/// Why a frame could not be read or written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// More than [`MAX_FRAME`] bytes before the delimiter; the frame was dropped.
    Oversized,
    /// Not valid COBS.
    Framing,
    /// Too short to hold a checksum.
    Short,
    /// The CRC-32 does not match.
    Checksum {
        /// The CRC computed over the received bytes.
        computed: u32,
    },
    /// The payload is not a valid message of the expected type.
    Decode,
    /// A message to send does not fit [`MAX_PAYLOAD`] (a bug: the limits are checked by tests).
    Encode,
}

/// Scratch for encoding one frame (payload plus checksum).
pub type EncodeBuffer = [u8; MAX_PAYLOAD + CRC_LEN];

/// Encodes `message` as one frame, delimiter included, handing the bytes to `sink`.
///
/// `scratch` holds the postcard payload while the COBS encoder streams it out.
pub fn write_frame<T: Serialize>(
    message: &T,
    scratch: &mut EncodeBuffer,
    mut sink: impl FnMut(u8),
) -> Result<(), FrameError> {
    let len = postcard::to_slice(message, &mut scratch[..MAX_PAYLOAD]).map_err(|_| FrameError::Encode)?.len();
    seal(scratch, len, &mut sink);
    Ok(())
}

/// Encodes a reply as one frame, as [`write_frame`] does (the same bytes), with the device's
/// small reply encoder ([`crate::reply`]) instead of serde's.
pub fn write_response(
    response: &Response,
    scratch: &mut EncodeBuffer,
    mut sink: impl FnMut(u8),
) -> Result<(), FrameError> {
    let len = crate::reply::encode_response(response, &mut scratch[..MAX_PAYLOAD]).ok_or(FrameError::Encode)?;
    seal(scratch, len, &mut sink);
    Ok(())
}

/// Appends the CRC to the `len`-byte payload in `scratch` and streams the COBS block and the
/// delimiter to `sink`.
fn seal(scratch: &mut EncodeBuffer, len: usize, sink: &mut impl FnMut(u8)) {
    let crc = CRC.checksum(&scratch[..len]);
    scratch[len..len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    cobs_encode::encode(&scratch[..len + CRC_LEN], &mut *sink);
    sink(DELIMITER);
}

/// Decodes a complete message from a frame's payload (as returned by [`FrameDecoder::push`]).
/// Trailing bytes are an error: a frame holds exactly one message.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, FrameError> {
    match postcard::take_from_bytes::<T>(payload) {
        Ok((message, [])) => Ok(message),
        _ => Err(FrameError::Decode),
    }
}

/// Assembles frames from a byte stream, one byte at a time (a UART delivers nothing larger).
pub struct FrameDecoder {
    buf: [u8; MAX_FRAME],
    len: usize,
    overflowed: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self { buf: [0; MAX_FRAME], len: 0, overflowed: false }
    }

    /// Takes one received byte. At a delimiter, returns the checked payload of the frame it
    /// ends (or why it is bad); otherwise `None`. Empty frames are skipped.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], FrameError>> {
        if byte != DELIMITER {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflowed = true;
            }
            return None;
        }
        let (len, overflowed) = (self.len, self.overflowed);
        self.len = 0;
        self.overflowed = false;
        if overflowed {
            return Some(Err(FrameError::Oversized));
        }
        if len == 0 {
            return None;
        }
        Some(Self::check(&mut self.buf[..len]))
    }

    fn check(frame: &mut [u8]) -> Result<&[u8], FrameError> {
        let n = cobs::decode_in_place(frame).map_err(|_| FrameError::Framing)?;
        if n < CRC_LEN {
            return Err(FrameError::Short);
        }
        let (payload, crc) = frame[..n].split_at(n - CRC_LEN);
        let stored = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
        let computed = CRC.checksum(payload);
        if stored != computed {
            return Err(FrameError::Checksum { computed });
        }
        Ok(payload)
    }
}
