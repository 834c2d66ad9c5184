//! Consistent Overhead Byte Stuffing: removes every `0x00` from a frame so `0x00` can mark
//! frame ends on the wire. A receiver that joins mid-stream, or loses bytes, resynchronises
//! at the next `0x00`; no length field can be misread into a long wait.
//!
//! Encoding: each block is a code byte `n` (1 to 255) followed by `n - 1` non-zero bytes; a
//! block with `n < 255` stands for its bytes plus one `0x00`, except at the end of the frame.
//! Overhead is one byte per 254, plus one.

/// Bytes COBS needs for an input of `len` bytes (without the frame delimiter).
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Why a received block sequence is not valid COBS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobsError {
    /// A `0x00` inside the frame, where only the delimiter may have one.
    ZeroByte,
    /// A code byte promises more bytes than the frame has.
    Truncated,
}

/// Encodes `input`, handing the encoded bytes (never `0x00`) to `sink` one at a time.
///
/// Streaming keeps the transmit path free of a second frame-sized buffer on the device.
pub fn encode(input: &[u8], mut sink: impl FnMut(u8)) {
    let mut at = 0;
    loop {
        let rest = &input[at..];
        let max = rest.len().min(254);
        match rest[..max].iter().position(|&b| b == 0) {
            Some(run) => {
                sink(run as u8 + 1);
                rest[..run].iter().for_each(|&b| sink(b));
                at += run + 1;
            }
            None => {
                sink(max as u8 + 1);
                rest[..max].iter().for_each(|&b| sink(b));
                at += max;
                if max < 254 {
                    return;
                }
            }
        }
    }
}

/// Decodes a frame (without its delimiter) in place and returns the decoded length.
///
/// Decoded bytes are never longer than encoded ones, so the write position never passes the
/// read position and no second buffer is needed.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let (mut read, mut write) = (0, 0);
    while read < buf.len() {
        let code = buf[read] as usize;
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        read += 1;
        let end = read + code - 1;
        if end > buf.len() {
            return Err(CobsError::Truncated);
        }
        if buf[read..end].contains(&0) {
            return Err(CobsError::ZeroByte);
        }
        buf.copy_within(read..end, write);
        write += end - read;
        read = end;
        if code < 255 && read < buf.len() {
            buf[write] = 0;
            write += 1;
        }
    }
    Ok(write)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    use super::*;

    fn roundtrip(input: &[u8]) {
        let mut encoded = Vec::new();
        encode(input, |b| encoded.push(b));
        assert!(!encoded.contains(&0), "encoded {input:?} contains a zero");
        assert!(encoded.len() <= max_encoded_len(input.len()), "len {} for {}", encoded.len(), input.len());
        let n = decode_in_place(&mut encoded).unwrap();
        assert_eq!(&encoded[..n], input);
    }

    #[test]
    fn roundtrips_edge_cases() {
        roundtrip(&[]);
        roundtrip(&[0]);
        roundtrip(&[0, 0, 0]);
        roundtrip(&[1, 2, 0, 3]);
        roundtrip(&[1, 2, 3, 0]);
        for len in [253, 254, 255, 508, 509, 1000] {
            let nonzero: Vec<u8> = (0..len).map(|i| (i % 255 + 1) as u8).collect();
            roundtrip(&nonzero);
            let mut with_zeros = nonzero.clone();
            with_zeros[len / 2] = 0;
            with_zeros[len - 1] = 0;
            roundtrip(&with_zeros);
        }
        let all: Vec<u8> = (0..=255u8).cycle().take(3000).collect();
        roundtrip(&all);
    }

    #[test]
    fn known_encoding() {
        let mut out = Vec::new();
        encode(&[0x11, 0x22, 0x00, 0x33], |b| out.push(b));
        assert_eq!(out, [0x03, 0x11, 0x22, 0x02, 0x33]);
    }

    #[test]
    fn rejects_invalid() {
        assert_eq!(decode_in_place(&mut [0x05, 1, 2]), Err(CobsError::Truncated));
        assert_eq!(decode_in_place(&mut [0x03, 1, 0]), Err(CobsError::ZeroByte));
        assert_eq!(decode_in_place(&mut [0x00]), Err(CobsError::ZeroByte));
    }
}
