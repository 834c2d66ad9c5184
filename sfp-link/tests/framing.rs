//! The wire format on its own: roundtrips, size bounds, and every way a frame can go bad.

use heapless::Vec as HVec;
use sfp_core::ModelConfig;
use sfp_link::frame::{decode, write_frame, FrameDecoder, FrameError, CRC_LEN, MAX_FRAME};
use sfp_link::protocol::*;

fn frame<T: serde::Serialize>(message: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let mut scratch = [0u8; MAX_PAYLOAD + CRC_LEN];
    write_frame(message, &mut scratch, |b| out.push(b)).expect("message fits");
    out
}

/// Every frame result the decoder produces for `bytes`.
fn receive(rx: &mut FrameDecoder, bytes: &[u8]) -> Vec<Result<Vec<u8>, FrameError>> {
    bytes.iter().filter_map(|&b| rx.push(b).map(|r| r.map(<[u8]>::to_vec))).collect()
}

fn requests() -> Vec<Request> {
    let full_noise: HVec<f32, MAX_NOISE_VALUES> = (0..MAX_NOISE_VALUES).map(|i| -(i as f32) * 1.5e-3).collect();
    let full_obs: HVec<f32, MAX_OBS_VALUES> =
        (0..MAX_OBS_VALUES).map(|i| f32::from_bits(0x7f7f_ffff - i as u32)).collect();
    vec![
        Request::Reset { seed: 0 },
        Request::Reset { seed: u64::MAX },
        Request::Observation { k: 0, values: HVec::from_slice(&[0.0, -0.0, 1e-38, 3.5]).unwrap() },
        Request::Observation { k: u32::MAX, values: full_obs },
        Request::Noise { rows: HVec::new() },
        Request::Noise { rows: full_noise },
        Request::Stats,
        Request::Profile,
        Request::FrameBegin(largest_frame()),
        Request::FrameChunk { camera: u8::MAX, seq: u32::MAX, bytes: HVec::new() },
        Request::FrameChunk { camera: u8::MAX, seq: u32::MAX, bytes: (0..MAX_CHUNK_BYTES).map(|i| i as u8).collect() },
    ]
}

fn largest_frame() -> FrameInfo {
    FrameInfo {
        camera: u8::MAX,
        k: u32::MAX,
        width: u16::MAX,
        height: u16::MAX,
        format: u8::MAX,
        bytes: u32::MAX,
        crc: u32::MAX,
    }
}

fn responses() -> Vec<Response> {
    let config = ModelConfig::new(16, 64, 64, 4096, &[4096; 6], 4095, 4096, 4096, f32::MAX).unwrap();
    let info = BlobInfo {
        protocol_version: u16::MAX,
        format_version: u16::MAX,
        precision: u8::MAX,
        config,
        sampler: u8::MAX,
        execute: u32::MAX,
        euler_steps: u32::MAX,
        macs_per_step: u64::MAX,
        arena_words: u32::MAX,
        arena_capacity_words: u32::MAX,
        blob_bytes: u32::MAX,
        blob_crc: u32::MAX,
        frame_capacity_bytes: u32::MAX,
    };
    let full_action: HVec<f32, MAX_ACTION_VALUES> = (0..MAX_ACTION_VALUES).map(|i| i as f32).collect();
    vec![
        Response::Ready(info),
        Response::Queued { values: 512 },
        Response::Action { k: u32::MAX, values: full_action, evaluations: u32::MAX, instructions: u64::MAX },
        Response::Stats(DeviceStats { stack: StackUse { peak: 1, serving: u32::MAX, capacity: 7 }, steps: 3 }),
        Response::Error { code: ErrorCode::Runtime, detail: u32::MAX },
        Response::Error { code: ErrorCode::FrameChecksum, detail: u32::MAX },
        Response::FrameAwaiting { camera: u8::MAX, seq: u32::MAX, remaining: u32::MAX },
        Response::FrameHeld(largest_frame()),
    ]
}

#[test]
fn every_message_roundtrips_within_the_size_bounds() {
    let mut rx = FrameDecoder::new();
    for request in requests() {
        let bytes = frame(&request);
        assert!(bytes.len() <= MAX_FRAME + 1, "{request:?} is {} bytes", bytes.len());
        assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1, "only the delimiter is zero");
        let got = receive(&mut rx, &bytes);
        assert_eq!(got.len(), 1);
        let decoded: Request = decode(got[0].as_ref().unwrap()).unwrap();
        // Compare bit patterns so -0.0 and subnormals count.
        assert_eq!(format!("{decoded:?}"), format!("{request:?}"));
    }
    for response in responses() {
        let got = receive(&mut rx, &frame(&response));
        let decoded: Response = decode(got[0].as_ref().unwrap()).unwrap();
        assert_eq!(decoded, response);
    }
}

#[test]
fn every_single_byte_corruption_is_caught() {
    let request = Request::Observation { k: 5, values: (0..20).map(|i| i as f32 * 0.37 - 2.0).collect() };
    let good = frame(&request);
    let mut rx = FrameDecoder::new();
    for at in 0..good.len() - 1 {
        for mask in [0x01u8, 0x80, 0xff, 0x5a] {
            let mut bad = good.clone();
            bad[at] ^= mask;
            let got = receive(&mut rx, &bad);
            assert!(got.iter().all(Result::is_err), "byte {at} ^ {mask:#x} slipped through: {got:?}");
            // A zero injected mid-frame may leave a tail with no delimiter; flush it.
            receive(&mut rx, &[0]);
        }
    }
    // And the receiver still works afterwards.
    assert!(receive(&mut rx, &good)[0].is_ok());
}

#[test]
fn checksum_failure_reports_the_computed_crc() {
    let mut bad = frame(&Request::Reset { seed: 1 });
    bad[2] ^= 0x10;
    let got = receive(&mut FrameDecoder::new(), &bad);
    assert!(matches!(got[..], [Err(FrameError::Checksum { .. })]), "{got:?}");
}

#[test]
fn oversized_frames_are_dropped_up_to_the_delimiter() {
    let mut rx = FrameDecoder::new();
    let mut flood = vec![0x42u8; MAX_FRAME * 3];
    flood.push(0);
    let got = receive(&mut rx, &flood);
    assert_eq!(got, vec![Err(FrameError::Oversized)]);
    let got = receive(&mut rx, &frame(&Request::Stats));
    assert_eq!(decode::<Request>(got[0].as_ref().unwrap()).unwrap(), Request::Stats);
    // Exactly MAX_FRAME bytes is still accepted by the buffer (and then fails its checks).
    let mut edge = vec![0x01u8; MAX_FRAME];
    edge.push(0);
    assert!(!matches!(receive(&mut rx, &edge)[..], [Err(FrameError::Oversized)]));
}

#[test]
fn garbage_between_frames_costs_at_most_the_frame_it_touches() {
    let mut rx = FrameDecoder::new();
    let a = frame(&Request::Reset { seed: 9 });
    let b = frame(&Request::Stats);
    // Garbage ended by its own delimiter: one error, then both frames intact.
    let mut stream = vec![0x13, 0x37, 0xff, 0x00];
    stream.extend_from_slice(&a);
    stream.extend_from_slice(&[0, 0, 0]); // empty frames are ignored
    stream.extend_from_slice(&b);
    let got = receive(&mut rx, &stream);
    assert_eq!(got.len(), 3, "{got:?}");
    assert!(got[0].is_err());
    assert_eq!(decode::<Request>(got[1].as_ref().unwrap()).unwrap(), Request::Reset { seed: 9 });
    assert_eq!(decode::<Request>(got[2].as_ref().unwrap()).unwrap(), Request::Stats);
    // Garbage glued to the front of a frame spoils that frame only.
    let mut stream = vec![0x77, 0x01];
    stream.extend_from_slice(&a);
    stream.extend_from_slice(&b);
    let got = receive(&mut rx, &stream);
    assert_eq!(got.len(), 2);
    assert!(got[0].is_err());
    assert!(got[1].is_ok());
}

#[test]
fn intact_frames_with_bad_content_fail_to_decode() {
    // A valid frame around bytes that are no Request.
    let mut rx = FrameDecoder::new();
    let got = receive(&mut rx, &frame(&Response::Queued { values: 3 }));
    let payload = got[0].as_ref().unwrap();
    // Response::Queued has tag 1 = Request::Observation, whose body is then too short.
    assert_eq!(decode::<Request>(payload), Err(FrameError::Decode));
    // Unknown variant tag.
    let got = receive(&mut rx, &frame(&(99u8, 0u8)));
    assert_eq!(decode::<Request>(got[0].as_ref().unwrap()), Err(FrameError::Decode));
    // Trailing bytes after a complete message.
    let got = receive(&mut rx, &frame(&(3u8, 0xaau8)));
    assert_eq!(decode::<Request>(got[0].as_ref().unwrap()), Err(FrameError::Decode));
    // Too many values for the bounded vector: 65 observation values.
    let too_many: Vec<f32> = vec![1.0; MAX_OBS_VALUES + 1];
    let got = receive(&mut rx, &frame(&(1u8, 0u8, too_many)));
    assert_eq!(decode::<Request>(got[0].as_ref().unwrap()), Err(FrameError::Decode));
    // Shorter than a checksum.
    let got = receive(&mut rx, &[0x02, 0x05, 0x00]);
    assert_eq!(got, vec![Err(FrameError::Short)]);
}

#[test]
fn a_chunk_longer_than_the_maximum_does_not_decode() {
    // FrameChunk (tag 6), camera 0, seq 0, then 1025 bytes: one more than a chunk may hold.
    let mut payload = vec![6u8, 0, 0];
    let n = MAX_CHUNK_BYTES + 1;
    payload.extend_from_slice(&[(n as u8 & 0x7f) | 0x80, (n >> 7) as u8]);
    payload.extend(std::iter::repeat_n(0xabu8, n));
    assert_eq!(decode::<Request>(&payload), Err(FrameError::Decode));
    payload.truncate(payload.len() - 1);
    payload[3..5].copy_from_slice(&[0x80, 0x08]);
    assert!(
        matches!(decode::<Request>(&payload), Ok(Request::FrameChunk { ref bytes, .. }) if bytes.len() == MAX_CHUNK_BYTES)
    );
}

/// Every `ErrorCode`, in declaration order (a new code must be added here).
const ERROR_CODES: [ErrorCode; 26] = {
    use ErrorCode::*;
    [
        Oversized,
        Framing,
        Checksum,
        Decode,
        NoModel,
        NotReset,
        OutOfOrder,
        ObservationLength,
        NonFiniteObservation,
        NoiseShape,
        NoiseOverflow,
        NoiseExhausted,
        Runtime,
        ObservationOutOfRange,
        NoiseOutOfRange,
        NonFiniteOutput,
        FrameCamera,
        FrameFormat,
        FrameShape,
        FrameTooLarge,
        NoFrameOpen,
        FrameSequence,
        FrameChunkSize,
        FrameChecksum,
        NoFrame,
        FrameMismatch,
    ]
};

/// The device's hand-written reply encoder writes exactly postcard's bytes: every variant,
/// every error code, at zero, at the maxima and at pseudo-random values (each varint length).
#[test]
fn the_reply_encoder_writes_postcards_bytes() {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Values of every varint length: shift a random word right by a random amount.
        state >> (state % 64)
    };
    let mut all = responses();
    for (i, &code) in ERROR_CODES.iter().enumerate() {
        assert_eq!(code as usize, i, "ERROR_CODES in declaration order");
        all.push(Response::Error { code, detail: i as u32 * 977 });
    }
    all.push(Response::Profile { layers: HVec::new() });
    all.push(Response::Profile { layers: (0..sfp_core::program::MAX_LAYERS as u64).map(|i| u64::MAX - i).collect() });
    all.push(Response::Action { k: 0, values: HVec::new(), evaluations: 0, instructions: 0 });
    for _ in 0..300 {
        // Any field values (the encoder does not validate); the fields are public.
        let config = ModelConfig {
            action_dim: next() as u32,
            obs_dim: next() as u32,
            n_obs_steps: next() as u32,
            window: next() as u32,
            levels: next() as u32,
            down_dims: [next() as u32, next() as u32, next() as u32, next() as u32, next() as u32, next() as u32],
            kernel_size: next() as u32,
            n_groups: next() as u32,
            diffusion_step_embed_dim: next() as u32,
            time_embed_scale: f32::from_bits(next() as u32),
            // Not on the link: a camera policy's encoder stays in its blob.
            encoder: None,
        };
        let u = |v: u64| v as u32;
        all.push(Response::Ready(BlobInfo {
            protocol_version: next() as u16,
            format_version: next() as u16,
            precision: next() as u8,
            config,
            sampler: next() as u8,
            execute: u(next()),
            euler_steps: u(next()),
            macs_per_step: next(),
            arena_words: u(next()),
            arena_capacity_words: u(next()),
            blob_bytes: u(next()),
            blob_crc: u(next()),
            frame_capacity_bytes: u(next()),
        }));
        let n = next() as usize % (MAX_ACTION_VALUES + 1);
        all.push(Response::Action {
            k: u(next()),
            values: (0..n).map(|_| f32::from_bits(next() as u32)).collect(),
            evaluations: u(next()),
            instructions: next(),
        });
        all.push(Response::Queued { values: u(next()) });
        all.push(Response::Stats(DeviceStats {
            stack: StackUse { peak: u(next()), serving: u(next()), capacity: u(next()) },
            steps: u(next()),
        }));
        let n = next() as usize % (sfp_core::program::MAX_LAYERS + 1);
        all.push(Response::Profile { layers: (0..n).map(|_| next()).collect() });
        all.push(Response::FrameAwaiting { camera: next() as u8, seq: u(next()), remaining: u(next()) });
        all.push(Response::FrameHeld(FrameInfo {
            camera: next() as u8,
            k: u(next()),
            width: next() as u16,
            height: next() as u16,
            format: next() as u8,
            bytes: u(next()),
            crc: u(next()),
        }));
    }
    let (mut a, mut b) = ([0u8; MAX_PAYLOAD], [0u8; MAX_PAYLOAD]);
    for response in &all {
        let want = postcard::to_slice(response, &mut a).unwrap();
        let n = sfp_link::reply::encode_response(response, &mut b).unwrap();
        assert_eq!(&b[..n], &want[..], "{response:?}");
        // And into a buffer one byte short: refused, never cut.
        assert_eq!(sfp_link::reply::encode_response(response, &mut b[..n - 1]), None);
    }
    // The frame around it is write_frame's.
    let reply =
        Response::Action { k: 3, values: HVec::from_slice(&[0.5, -1.0]).unwrap(), evaluations: 1, instructions: 99 };
    let (mut s1, mut s2) = ([0u8; MAX_PAYLOAD + CRC_LEN], [0u8; MAX_PAYLOAD + CRC_LEN]);
    let (mut f1, mut f2) = (Vec::new(), Vec::new());
    write_frame(&reply, &mut s1, |x| f1.push(x)).unwrap();
    sfp_link::frame::write_response(&reply, &mut s2, |x| f2.push(x)).unwrap();
    assert_eq!(f1, f2);
}
