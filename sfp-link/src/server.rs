//! The device loop: bytes in from the link, bytes out to it.

use crate::frame::{decode, write_response, EncodeBuffer, FrameDecoder, CRC_LEN};
use crate::handler::{Handler, Platform};
use crate::protocol::{ErrorCode, Request, Response, MAX_PAYLOAD};

/// Frames, decodes and answers requests arriving one byte at a time.
///
/// The firmware feeds it UART bytes; the host harness feeds it bytes in-process. Memory is
/// fixed: one receive buffer ([`crate::frame::MAX_FRAME`]) and one transmit scratch buffer.
pub struct Server<'m, 'w, P> {
    decoder: FrameDecoder,
    scratch: EncodeBuffer,
    handler: Handler<'m, 'w, P>,
}

impl<'m, 'w, P: Platform> Server<'m, 'w, P> {
    /// A server answering with `handler`.
    pub fn new(handler: Handler<'m, 'w, P>) -> Self {
        Self { decoder: FrameDecoder::new(), scratch: [0; MAX_PAYLOAD + CRC_LEN], handler }
    }

    /// The request handler.
    pub fn handler(&mut self) -> &mut Handler<'m, 'w, P> {
        &mut self.handler
    }

    /// Takes one received byte; when it completes a frame, writes the whole reply frame to
    /// `tx` before returning. Returns whether a reply was sent.
    pub fn on_byte(&mut self, byte: u8, mut tx: impl FnMut(u8)) -> bool {
        let reply = match self.decoder.push(byte) {
            None => return false,
            Some(Err(e)) => self.handler.frame_error(e),
            Some(Ok(payload)) => match decode::<Request>(payload) {
                Ok(request) => self.handler.handle(&request),
                Err(e) => self.handler.frame_error(e),
            },
        };
        if write_response(&reply, &mut self.scratch, &mut tx).is_err() {
            // Every reply fits MAX_PAYLOAD (tested); should one ever not, the host still gets
            // a reply rather than silence. This small frame always encodes.
            let _ = write_response(&Response::Error { code: ErrorCode::Decode, detail: 0 }, &mut self.scratch, tx);
        }
        true
    }
}
