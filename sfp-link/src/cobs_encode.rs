//! Consistent Overhead Byte Stuffing, the sending half: removes every `0x00` from a frame so
//! `0x00` can mark frame ends on the wire. A receiver that joins mid-stream, or loses bytes,
//! resynchronises at the next `0x00`; no length field can be misread into a long wait.
//!
//! Encoding: each block is a code byte `n` (1 to 255) followed by `n - 1` non-zero bytes; a
//! block with `n < 255` stands for its bytes plus one `0x00`, except at the end of the frame.
//! Overhead is one byte per 254, plus one.
//!
//! Receiving uses the `cobs` crate (`cobs::decode_in_place`). Sending stays here because the
//! crate encodes into a second frame-sized buffer, and this encoder streams each byte to the
//! UART instead (one buffer less on the device); the tests hold it to the crate's encoding.

/// Bytes COBS needs for an input of `len` bytes (without the frame delimiter).
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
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
                // A full block that ends the input needs no empty block after it.
                if max < 254 || at == input.len() {
                    return;
                }
            }
        }
    }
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
        // The crate writes nothing for an empty input; a frame always has its code byte.
        if !input.is_empty() {
            let mut by_crate = std::vec![0u8; cobs::max_encoding_length(input.len())];
            let n = cobs::encode(input, &mut by_crate);
            assert_eq!(encoded, by_crate[..n], "the crate encodes {input:?} the same way");
        }
        let n = cobs::decode_in_place(&mut encoded).unwrap();
        assert_eq!(&encoded[..n], input);
    }

    #[test]
    fn roundtrips_through_the_cobs_crate() {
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
}
