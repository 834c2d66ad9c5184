//! Camera frames on the device: the frame buffer the link fills ([`FrameStore`]) and the
//! [`CameraSource`] trait a camera implements.
//!
//! A frame larger than one link payload comes as a [`Request::FrameBegin`] (camera, step `k`,
//! geometry, pixel format, total bytes, CRC-32 of the whole frame) followed by numbered
//! [`Request::FrameChunk`]s. [`FrameStore`] assembles them in the device's frame buffer —
//! on a board, the part of the arena the policy does not use — and checks the frame's CRC at
//! the last chunk; it then holds the frame, the latest one per camera, until that camera's
//! next `FrameBegin` or a `Reset`. Every refused request leaves the store as it was (the open
//! frame keeps waiting for the same chunk), as it leaves the policy.
//!
//! Today no policy reads a frame (no blob has an image encoder yet): the device accepts,
//! checks and holds frames, and [`LinkCamera`] hands the held one out through
//! [`CameraSource`], the interface a future encoder step will take its frame from, whichever
//! camera feeds it (the link in QEMU, a DCMI port on a board: `docs/camera.md`).
//!

use heapless::Vec;
use sfp_core::blob::CRC;

use crate::protocol::{ErrorCode, FrameInfo, PixelFormat, Request, Response, MAX_CAMERAS, MAX_CHUNK_BYTES};

/// The geometry of a frame: what a camera delivers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameShape {
    /// Pixels per row.
    pub width: u16,
    /// Rows.
    pub height: u16,
    /// How each pixel is stored.
    pub format: PixelFormat,
}

impl FrameShape {
    /// Bytes of one frame of this shape.
    pub const fn bytes(&self) -> u64 {
        self.width as u64 * self.height as u64 * self.format.bytes_per_pixel() as u64
    }
}

/// The [`Request::FrameBegin`] header of `pixels` as camera `camera`'s frame of step `k` (the
/// host's side: its length and CRC-32 computed here).
pub fn frame_info(camera: u8, k: u32, shape: FrameShape, pixels: &[u8]) -> FrameInfo {
    FrameInfo {
        camera,
        k,
        width: shape.width,
        height: shape.height,
        format: shape.format as u8,
        bytes: u32::try_from(pixels.len()).unwrap_or(u32::MAX),
        crc: CRC.checksum(pixels),
    }
}

/// The [`Request::FrameChunk`]s that carry `pixels` for `camera`, `chunk` bytes each (1 to
/// [`MAX_CHUNK_BYTES`]; the last one shorter), numbered from 0 (the host's side).
pub fn frame_chunks(camera: u8, pixels: &[u8], chunk: usize) -> impl Iterator<Item = Request> + '_ {
    let chunk = chunk.clamp(1, MAX_CHUNK_BYTES);
    pixels.chunks(chunk).enumerate().map(move |(seq, bytes)| Request::FrameChunk {
        camera,
        seq: seq as u32,
        // Cannot fail: a chunk is at most MAX_CHUNK_BYTES long.
        bytes: Vec::from_slice(bytes).unwrap_or_default(),
    })
}

/// A frame a [`CameraSource`] delivered, in its frame buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The camera.
    pub camera: u8,
    /// The control step it belongs to.
    pub k: u32,
    /// Its geometry.
    pub shape: FrameShape,
    /// Its pixels, row-major (`shape.bytes()` of them).
    pub pixels: &'a [u8],
}

/// Why a [`CameraSource`] has no frame to give.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraError {
    /// No complete frame (none sent or captured yet, or one still arriving).
    NoFrame,
    /// The frame held belongs to another control step.
    Stale {
        /// The step of the frame held.
        held_k: u32,
    },
    /// The camera hardware failed (a driver's own code: DCMI overrun, DMA error, timeout).
    Capture(u32),
}

/// A camera: where a policy with an image input takes the frame of each control step from.
///
/// A board with a camera port implements it over its hardware: on an STM32F4/F7/H7, the DCMI
/// set to a crop window (e.g. 96 × 96) and a DMA stream into a frame buffer carved from the
/// arena; `capture` starts a snapshot and waits for the frame-complete flag
/// (`docs/camera.md`). In QEMU the frames come over the link: [`LinkCamera`].
pub trait CameraSource {
    /// The shape of the frames this camera delivers, where it is fixed (a DCMI window set at
    /// start-up); `None` where it is not known before a frame arrives.
    fn shape(&self) -> Option<FrameShape>;

    /// The frame of control step `k`, borrowed from the camera's frame buffer until the next
    /// call: captured now (a camera port) or the one the host sent (the link).
    fn capture(&mut self, k: u32) -> Result<Frame<'_>, CameraError>;
}

/// A frame the store holds: its header and where its bytes start.
#[derive(Clone, Copy, Debug)]
struct Held {
    info: FrameInfo,
    offset: usize,
}

/// The frame being received.
#[derive(Clone, Copy, Debug)]
struct Open {
    info: FrameInfo,
    offset: usize,
    received: usize,
    next_seq: u32,
}

/// A refused frame request: its error code and detail.
pub(crate) type Refused = (ErrorCode, u32);

/// The frame buffer and what it holds: the latest complete frame of each camera, packed from
/// its start (each on a 4-byte boundary), and at most one frame being received, right after
/// them.
///
/// Memory is the buffer it is given and a few dozen bytes of bookkeeping; a frame that does
/// not fit beside the other cameras' frames is refused ([`ErrorCode::FrameTooLarge`]).
#[derive(Debug)]
pub struct FrameStore<'f> {
    buf: &'f mut [u8],
    /// Per camera id.
    held: [Option<Held>; MAX_CAMERAS],
    /// Bytes the held frames take from the start of `buf` (where the open frame starts).
    used: usize,
    open: Option<Open>,
}

/// Bytes a held frame of `bytes` takes: rounded up to a whole word, so every frame starts on a
/// 4-byte boundary (the frame buffer does; a DMA stream and word loads want it).
const fn span(bytes: u32) -> usize {
    (bytes as usize + 3) & !3
}

fn saturate(v: u64) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

impl<'f> FrameStore<'f> {
    /// A store over `buf` (its whole words: a multiple of 4 bytes), holding nothing.
    pub fn new(buf: &'f mut [u8]) -> Self {
        let words = buf.len() & !3;
        Self { buf: &mut buf[..words], held: [None; MAX_CAMERAS], used: 0, open: None }
    }

    /// Bytes of the frame buffer.
    pub fn capacity(&self) -> usize {
        self.buf.len()
    }

    /// Drops every held frame and the open one (a `Reset`).
    pub fn clear(&mut self) {
        self.held = [None; MAX_CAMERAS];
        self.used = 0;
        self.open = None;
    }

    fn slot(&self, camera: u8) -> Option<Held> {
        *self.held.get(camera as usize)?
    }

    /// The latest complete frame of `camera`: its header and bytes.
    pub fn held(&self, camera: u8) -> Option<(FrameInfo, &[u8])> {
        let h = self.slot(camera)?;
        let bytes = self.buf.get(h.offset..h.offset + h.info.bytes as usize)?;
        Some((h.info, bytes))
    }

    /// The frame being received, if any: its header, the next chunk number and the bytes
    /// still to come.
    pub fn open(&self) -> Option<(FrameInfo, u32, u32)> {
        self.open.map(|o| (o.info, o.next_seq, (o.info.bytes as usize - o.received) as u32))
    }

    /// Drops `camera`'s held frame, moving the frames after it down so the rest stay packed.
    fn release(&mut self, camera: u8) {
        let Some(Held { offset, info }) = self.held.get_mut(camera as usize).and_then(Option::take) else { return };
        let len = span(info.bytes);
        // Moved in pieces no longer than the gap, so each copy's source and destination are
        // disjoint (a plain memcpy: `copy_within` would link memmove, 0.8 KB of flash).
        let mut from = offset + len;
        while from < self.used {
            let n = len.min(self.used - from);
            let (dst, src) = self.buf.split_at_mut(from);
            dst[from - len..from - len + n].copy_from_slice(&src[..n]);
            from += n;
        }
        self.used -= len;
        for h in self.held.iter_mut().flatten() {
            if h.offset > offset {
                h.offset -= len;
            }
        }
    }

    /// Opens a frame (the step `k` is the caller's to check): refused, with nothing changed,
    /// if the camera, format, shape or size is wrong; otherwise `camera`'s held frame is
    /// released, any open frame abandoned, and the reply asks for chunk 0.
    pub(crate) fn begin(&mut self, info: &FrameInfo) -> Result<Response, Refused> {
        if info.camera as usize >= MAX_CAMERAS {
            return Err((ErrorCode::FrameCamera, MAX_CAMERAS as u32));
        }
        let format = info.pixel_format().ok_or((ErrorCode::FrameFormat, info.format as u32))?;
        let implied = FrameShape { width: info.width, height: info.height, format }.bytes();
        if implied == 0 || implied != info.bytes as u64 {
            return Err((ErrorCode::FrameShape, saturate(implied)));
        }
        let own = self.slot(info.camera).map_or(0, |h| span(h.info.bytes));
        let room = self.buf.len() - (self.used - own);
        if info.bytes as usize > room {
            return Err((ErrorCode::FrameTooLarge, saturate(room as u64)));
        }
        self.release(info.camera);
        self.open = Some(Open { info: *info, offset: self.used, received: 0, next_seq: 0 });
        Ok(Response::FrameAwaiting { camera: info.camera, seq: 0, remaining: info.bytes })
    }

    /// Takes the open frame's next chunk: refused, with nothing changed, if no frame is open
    /// or the camera, sequence number or size is wrong, or (the last chunk) the frame's CRC
    /// does not match; otherwise the frame moves on, or is complete and held.
    pub(crate) fn chunk(&mut self, camera: u8, seq: u32, bytes: &[u8]) -> Result<Response, Refused> {
        let mut open = self.open.ok_or((ErrorCode::NoFrameOpen, 0))?;
        if camera != open.info.camera {
            return Err((ErrorCode::FrameCamera, open.info.camera as u32));
        }
        if seq != open.next_seq {
            return Err((ErrorCode::FrameSequence, open.next_seq));
        }
        let total = open.info.bytes as usize;
        let remaining = total - open.received;
        if bytes.is_empty() || bytes.len() > remaining {
            return Err((ErrorCode::FrameChunkSize, remaining as u32));
        }
        let at = open.offset + open.received;
        // In bounds: `begin` checked that the whole frame fits after the held ones.
        let Some(dst) = self.buf.get_mut(at..at + bytes.len()) else {
            return Err((ErrorCode::FrameTooLarge, self.buf.len() as u32));
        };
        // The bytes past `received` are no part of the store's state, so writing them before
        // the CRC is checked leaves a refused last chunk's frame as it was.
        dst.copy_from_slice(bytes);
        open.received += bytes.len();
        open.next_seq = seq.wrapping_add(1);
        if open.received < total {
            self.open = Some(open);
            return Ok(Response::FrameAwaiting {
                camera,
                seq: open.next_seq,
                remaining: (total - open.received) as u32,
            });
        }
        self.finish(open)
    }

    /// Fills the frame `begin` just opened with `fill` (the device's own camera) and finishes
    /// it as the last chunk would: refused with [`ErrorCode::NoCameraSource`] when `fill`
    /// delivers nothing, [`ErrorCode::FrameChecksum`] on a CRC mismatch; the open frame is
    /// closed either way.
    #[cfg(feature = "camera")]
    pub(crate) fn capture(
        &mut self,
        info: &FrameInfo,
        fill: impl FnOnce(&mut [u8]) -> bool,
    ) -> Result<Response, Refused> {
        let Some(mut open) = self.open.take() else { return Err((ErrorCode::NoFrameOpen, 0)) };
        let total = info.bytes as usize;
        // In bounds: `begin` checked that the whole frame fits after the held ones.
        let Some(dst) = self.buf.get_mut(open.offset..open.offset + total) else {
            return Err((ErrorCode::FrameTooLarge, self.buf.len() as u32));
        };
        if !fill(dst) {
            return Err((ErrorCode::NoCameraSource, info.camera as u32));
        }
        open.received = total;
        self.finish(open)
    }

    /// A frame whose bytes are all in: held if its CRC matches, else refused with `self.open`
    /// left as the caller has it (a chunk's frame stays open for the chunk to be sent again).
    fn finish(&mut self, open: Open) -> Result<Response, Refused> {
        let total = open.info.bytes as usize;
        let computed = CRC.checksum(&self.buf[open.offset..open.offset + total]);
        if computed != open.info.crc {
            return Err((ErrorCode::FrameChecksum, computed));
        }
        self.open = None;
        let camera = open.info.camera;
        if let Some(slot) = self.held.get_mut(camera as usize) {
            *slot = Some(Held { info: open.info, offset: open.offset });
            // Within the buffer: its length is whole words and the frame fitted.
            self.used += span(open.info.bytes);
        }
        Ok(Response::FrameHeld(open.info))
    }
}

/// The link-fed camera: the frames the host sends ([`FrameStore`]) as a [`CameraSource`].
#[derive(Clone, Copy, Debug)]
pub struct LinkCamera<'s, 'f> {
    store: &'s FrameStore<'f>,
    camera: u8,
}

impl<'s, 'f> LinkCamera<'s, 'f> {
    /// Camera `camera` of `store`.
    pub fn new(store: &'s FrameStore<'f>, camera: u8) -> Self {
        Self { store, camera }
    }
}

impl CameraSource for LinkCamera<'_, '_> {
    fn shape(&self) -> Option<FrameShape> {
        let (info, _) = self.store.held(self.camera)?;
        Some(FrameShape { width: info.width, height: info.height, format: info.pixel_format()? })
    }

    fn capture(&mut self, k: u32) -> Result<Frame<'_>, CameraError> {
        let (info, pixels) = self.store.held(self.camera).ok_or(CameraError::NoFrame)?;
        if info.k != k {
            return Err(CameraError::Stale { held_k: info.k });
        }
        let format = info.pixel_format().ok_or(CameraError::NoFrame)?;
        let shape = FrameShape { width: info.width, height: info.height, format };
        Ok(Frame { camera: self.camera, k, shape, pixels })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_store_uses_whole_words_of_its_buffer() {
        let mut buf = [0u8; 10];
        let store = FrameStore::new(&mut buf);
        assert_eq!(store.capacity(), 8);
        assert_eq!(span(0), 0);
        assert_eq!(span(5), 8);
        assert_eq!(span(8), 8);
    }
}
