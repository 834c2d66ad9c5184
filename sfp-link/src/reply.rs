//! The device's reply encoder: postcard's encoding of a [`Response`], written field by field.
//!
//! The bytes are exactly what `postcard::to_slice(response)` writes (the tests compare the two
//! for every variant, at the extremes of every field); the host decodes them with postcard.
//! It exists for flash: the serializer serde derives, instantiated for the firmware at
//! opt-level 3, inlines the varint code at each of the replies' ~50 fields (4.8 KB on the
//! Cortex-M4), where this is one small routine per kind of field.

use crate::protocol::{BlobInfo, FrameInfo, Response};

/// Writes bytes into a buffer, remembering whether they all fitted.
struct Writer<'a> {
    buf: &'a mut [u8],
    len: usize,
    overflow: bool,
}

impl Writer<'_> {
    #[inline(never)]
    fn byte(&mut self, b: u8) {
        match self.buf.get_mut(self.len) {
            Some(slot) => {
                *slot = b;
                self.len += 1;
            }
            None => self.overflow = true,
        }
    }

    /// postcard's varint: 7 bits per byte, least significant first (the same bytes for a value
    /// whether the field is a `u16`, `u32` or `u64`).
    #[inline(never)]
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.byte(v as u8 | 0x80);
            v >>= 7;
        }
        self.byte(v as u8);
    }

    #[inline(never)]
    fn f32(&mut self, v: f32) {
        for b in v.to_le_bytes() {
            self.byte(b);
        }
    }

    fn u32s(&mut self, values: &[u32]) {
        for &v in values {
            self.varint(v as u64);
        }
    }

    fn blob_info(&mut self, i: &BlobInfo) {
        self.varint(i.protocol_version as u64);
        self.varint(i.format_version as u64);
        self.byte(i.precision);
        let c = &i.config;
        self.u32s(&[c.action_dim, c.obs_dim, c.n_obs_steps, c.window, c.levels]);
        self.u32s(&c.down_dims);
        self.u32s(&[c.kernel_size, c.n_groups, c.diffusion_step_embed_dim]);
        self.f32(c.time_embed_scale);
        self.byte(i.sampler);
        self.u32s(&[i.execute, i.euler_steps]);
        self.varint(i.macs_per_step);
        self.u32s(&[i.arena_words, i.arena_capacity_words, i.blob_bytes, i.blob_crc, i.frame_capacity_bytes]);
    }

    fn frame_info(&mut self, f: &FrameInfo) {
        self.byte(f.camera);
        self.varint(f.k as u64);
        self.varint(f.width as u64);
        self.varint(f.height as u64);
        self.byte(f.format);
        self.u32s(&[f.bytes, f.crc]);
    }
}

/// Encodes `response` into `buf` as postcard does; returns its length, or `None` if it does not
/// fit.
pub fn encode_response(response: &Response, buf: &mut [u8]) -> Option<usize> {
    let mut w = Writer { buf, len: 0, overflow: false };
    match response {
        Response::Ready(info) => {
            w.byte(0);
            w.blob_info(info);
        }
        Response::Queued { values } => {
            w.byte(1);
            w.varint(*values as u64);
        }
        Response::Action { k, values, evaluations, instructions } => {
            w.byte(2);
            w.varint(*k as u64);
            w.varint(values.len() as u64);
            for &v in values {
                w.f32(v);
            }
            w.varint(*evaluations as u64);
            w.varint(*instructions);
        }
        Response::Stats(s) => {
            w.byte(3);
            w.u32s(&[s.stack.peak, s.stack.serving, s.stack.capacity, s.steps]);
        }
        Response::Error { code, detail } => {
            w.byte(4);
            w.varint(*code as u64);
            w.varint(*detail as u64);
        }
        Response::Profile { layers } => {
            w.byte(5);
            w.varint(layers.len() as u64);
            for &l in layers {
                w.varint(l);
            }
        }
        Response::FrameAwaiting { camera, seq, remaining } => {
            w.byte(6);
            w.byte(*camera);
            w.u32s(&[*seq, *remaining]);
        }
        Response::FrameHeld(info) => {
            w.byte(7);
            w.frame_info(info);
        }
    }
    (!w.overflow).then_some(w.len)
}
