//! The device loop over a real (synthetic) model: sequencing, injected noise, bad input, and
//! bit-equality with the library rollout.

use heapless::Vec as HVec;
use sfp_core::ModelConfig;
use sfp_export::golden::{eval_rollout, RollInputs};
use sfp_export::synthetic::random_bundle;
use sfp_export::{convert_f32, AlignedBytes};
use sfp_link::frame::{decode, write_frame, FrameDecoder, CRC_LEN, MAX_FRAME};
use sfp_link::partition::{blob_in_partition, load};
use sfp_link::protocol::*;
use sfp_link::{Handler, Server, Unmeasured};

const ARENA: usize = 4096;

fn config() -> ModelConfig {
    ModelConfig::new(2, 3, 2, 4, &[8, 16], 3, 4, 8, 10.0).unwrap()
}

fn blob() -> AlignedBytes {
    AlignedBytes::new(&convert_f32(&random_bundle(&config(), 11)).unwrap())
}

fn obs(k: usize) -> HVec<f32, MAX_OBS_VALUES> {
    (0..3).map(|i| ((k * 3 + i) as f32 * 0.31).sin()).collect()
}

fn noise_stream(steps: usize) -> Vec<f32> {
    (0..(4 + steps - 1) * 2).map(|i| ((i as f32) * 1.7).cos()).collect()
}

fn action(r: Response) -> (u32, Vec<f32>, u32) {
    match r {
        Response::Action { k, values, evaluations, .. } => (k, values.to_vec(), evaluations),
        other => panic!("expected an action, got {other:?}"),
    }
}

fn err(r: Response) -> (ErrorCode, u32) {
    match r {
        Response::Error { code, detail } => (code, detail),
        other => panic!("expected an error, got {other:?}"),
    }
}

fn rows(values: &[f32]) -> Request {
    Request::Noise { rows: HVec::from_slice(values).unwrap() }
}

#[test]
fn injected_rollout_is_bit_identical_to_the_library_and_survives_bad_requests() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let steps = 10;
    let noise = noise_stream(steps);
    let inputs = RollInputs {
        steps,
        obs: (0..steps).flat_map(|k| obs(k).to_vec()).collect(),
        noise: noise.clone(),
        frames: Vec::new(),
    };
    let reference = eval_rollout(&loaded.model, &inputs).unwrap();

    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    assert_eq!(err(h.handle(&Request::Observation { k: 0, values: obs(0) })).0, ErrorCode::NotReset);
    assert_eq!(err(h.handle(&rows(&[1.0, 2.0]))).0, ErrorCode::NotReset);
    match h.handle(&Request::Reset { seed: 3 }) {
        Response::Ready(info) => {
            assert_eq!(info.config, config());
            assert_eq!(info.arena_words as usize, loaded.model.arena_len());
            assert_eq!(info.macs_per_step, loaded.model.macs());
            assert_eq!(info.blob_bytes as usize, blob.as_bytes().len());
        }
        other => panic!("{other:?}"),
    }
    let mut fed = 0;
    for k in 0..steps {
        let need = if k == 0 { 8 } else { 2 };
        // Stepping before the noise arrives fails without consuming anything (after the
        // first Noise request; before it the PRNG would be used).
        if k > 0 {
            assert_eq!(
                err(h.handle(&Request::Observation { k: k as u32, values: obs(k) })),
                (ErrorCode::NoiseExhausted, 2)
            );
        }
        assert_eq!(err(h.handle(&rows(&noise[fed..fed + 1]))), (ErrorCode::NoiseShape, 2));
        assert!(
            matches!(h.handle(&rows(&noise[fed..fed + need])), Response::Queued { values } if values as usize == need)
        );
        fed += need;
        // Out of order, wrong length, non-finite: refused, state untouched.
        assert_eq!(
            err(h.handle(&Request::Observation { k: k as u32 + 1, values: obs(k) })),
            (ErrorCode::OutOfOrder, k as u32)
        );
        let short: HVec<f32, MAX_OBS_VALUES> = obs(k).iter().take(2).copied().collect();
        assert_eq!(
            err(h.handle(&Request::Observation { k: k as u32, values: short })),
            (ErrorCode::ObservationLength, 3)
        );
        let mut nan = obs(k);
        nan[1] = f32::NAN;
        assert_eq!(
            err(h.handle(&Request::Observation { k: k as u32, values: nan })),
            (ErrorCode::NonFiniteObservation, 1)
        );
        let (got_k, values, evaluations) = action(h.handle(&Request::Observation { k: k as u32, values: obs(k) }));
        assert_eq!((got_k, evaluations), (k as u32, if k == 0 { 4 } else { 1 }));
        let want = &reference[k * 2..k * 2 + 2];
        assert_eq!(
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "step {k}"
        );
    }
    match h.handle(&Request::Stats) {
        Response::Stats(s) => assert_eq!(s.steps, steps as u32),
        other => panic!("{other:?}"),
    }
}

#[test]
fn noise_queue_overflow_is_refused_whole() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    h.handle(&Request::Reset { seed: 0 });
    let chunk = vec![0.5f32; MAX_NOISE_VALUES];
    assert!(matches!(h.handle(&rows(&chunk)), Response::Queued { values: 256 }));
    assert!(matches!(h.handle(&rows(&chunk)), Response::Queued { values: 512 }));
    assert_eq!(err(h.handle(&rows(&[1.0, 2.0]))), (ErrorCode::NoiseOverflow, 0));
    // A reset empties the queue and returns to the PRNG.
    h.handle(&Request::Reset { seed: 0 });
    assert_eq!(action(h.handle(&Request::Observation { k: 0, values: obs(0) })).0, 0);
}

#[test]
fn prng_episodes_are_reproducible_per_seed() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    let mut run = |seed| {
        h.handle(&Request::Reset { seed });
        (0..5).map(|k| action(h.handle(&Request::Observation { k, values: obs(k as usize) })).1).collect::<Vec<_>>()
    };
    let (a, b, c) = (run(1), run(2), run(1));
    assert_eq!(a, c);
    assert_ne!(a, b);
}

#[test]
fn a_bad_partition_is_reported_to_every_request() {
    let blob = blob();
    let mut bytes = blob.as_bytes().to_vec();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    let corrupted = AlignedBytes::new(&bytes);
    let fault = load(corrupted.as_bytes(), ARENA).unwrap_err();
    assert_eq!(fault, ModelFault::Checksum);
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Err(fault), &mut arena, Unmeasured);
    for request in [Request::Reset { seed: 0 }, Request::Observation { k: 0, values: obs(0) }, rows(&[0.0, 0.0])] {
        assert_eq!(err(h.handle(&request)), (ErrorCode::NoModel, ModelFault::Checksum as u32));
    }
    assert!(matches!(h.handle(&Request::Stats), Response::Stats(_)));
    assert_eq!(ModelFault::from_code(ModelFault::Checksum as u32), Some(ModelFault::Checksum));
}

#[test]
fn partition_bounds() {
    let blob = blob();
    let n = blob.as_bytes().len();
    // A blob followed by erased flash loads; the blob is cut to its stated length.
    let mut padded = blob.as_bytes().to_vec();
    padded.resize(n + 4096, 0xff);
    let padded = AlignedBytes::new(&padded);
    assert_eq!(blob_in_partition(padded.as_bytes()).unwrap().len(), n);
    assert!(load(padded.as_bytes(), ARENA).is_ok());
    // Erased, too short, or a length past the partition end.
    assert_eq!(blob_in_partition(&[0xff; 64]).unwrap_err(), ModelFault::BadMagic);
    assert_eq!(blob_in_partition(&blob.as_bytes()[..10]).unwrap_err(), ModelFault::Length);
    assert_eq!(blob_in_partition(&blob.as_bytes()[..n - 1]).unwrap_err(), ModelFault::Length);
    let mut huge = blob.as_bytes()[..64].to_vec();
    huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_eq!(blob_in_partition(&huge).unwrap_err(), ModelFault::Length);
    // Too little working memory.
    assert_eq!(load(blob.as_bytes(), 16).unwrap_err(), ModelFault::ArenaTooSmall);
}

/// Sends bytes to the server, returning every reply frame it wrote.
fn exchange(server: &mut Server<'_, '_, Unmeasured>, bytes: &[u8]) -> Vec<Response> {
    let mut out = Vec::new();
    for &b in bytes {
        server.on_byte(b, |x| out.push(x));
    }
    let mut rx = FrameDecoder::new();
    out.iter().filter_map(|&b| rx.push(b).map(|f| decode::<Response>(f.unwrap()).unwrap())).collect()
}

fn frame(request: &Request) -> Vec<u8> {
    let mut out = Vec::new();
    write_frame(request, &mut [0u8; MAX_PAYLOAD + CRC_LEN], |b| out.push(b)).unwrap();
    out
}

#[test]
fn the_byte_loop_answers_every_frame_and_keeps_serving() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut server = Server::new(Handler::new(Ok(&loaded), &mut arena, Unmeasured));
    assert!(matches!(exchange(&mut server, &frame(&Request::Reset { seed: 1 }))[..], [Response::Ready(_)]));
    // Garbage, an oversized flood, a corrupted frame: one error each, nothing else.
    let replies = exchange(&mut server, &[0x55, 0xaa, 0x00]);
    assert!(
        matches!(replies[..], [Response::Error { code: ErrorCode::Framing | ErrorCode::Checksum, .. }]),
        "{replies:?}"
    );
    let mut flood = vec![0x11u8; MAX_FRAME * 2];
    flood.push(0);
    assert_eq!(
        exchange(&mut server, &flood),
        vec![Response::Error { code: ErrorCode::Oversized, detail: MAX_FRAME as u32 }]
    );
    let mut bad = frame(&Request::Observation { k: 0, values: obs(0) });
    bad[3] ^= 0x40;
    assert!(matches!(exchange(&mut server, &bad)[..], [Response::Error { code: ErrorCode::Checksum, .. }]));
    // Then the episode continues as if nothing had happened.
    let replies = exchange(&mut server, &frame(&Request::Observation { k: 0, values: obs(0) }));
    assert!(matches!(replies[..], [Response::Action { k: 0, evaluations: 4, .. }]), "{replies:?}");
    let replies = exchange(&mut server, &frame(&Request::Observation { k: 2, values: obs(2) }));
    assert_eq!(replies, vec![Response::Error { code: ErrorCode::OutOfOrder, detail: 1 }]);
}

#[test]
fn chunked_sampler_draws_noise_only_at_replans_and_matches_the_library() {
    let mut bundle = random_bundle(&config(), 5);
    bundle.sampler = sfp_core::SamplerKind::Chunked { execute: 3, euler_steps: 2 };
    let blob = AlignedBytes::new(&convert_f32(&bundle).unwrap());
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    assert_eq!((loaded.info.sampler, loaded.info.execute, loaded.info.euler_steps), (1, 3, 2));
    let steps: usize = 7;
    let replans = steps.div_ceil(3);
    let noise: Vec<f32> = (0..replans * 8).map(|i| ((i as f32) * 0.9).sin()).collect();
    let inputs = RollInputs {
        steps,
        obs: (0..steps).flat_map(|k| obs(k).to_vec()).collect(),
        noise: noise.clone(),
        frames: Vec::new(),
    };
    let reference = eval_rollout(&loaded.model, &inputs).unwrap();

    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    h.handle(&Request::Reset { seed: 0 });
    let sampler = loaded.info.sampler_kind().unwrap();
    let mut at = 0;
    for k in 0..steps {
        let n = noise_values_for_step(&config(), sampler, k as u32);
        assert_eq!(n, if k % 3 == 0 { 8 } else { 0 });
        if n > 0 {
            h.handle(&rows(&noise[at..at + n]));
            at += n;
        }
        let (_, values, evaluations) = action(h.handle(&Request::Observation { k: k as u32, values: obs(k) }));
        assert_eq!(evaluations, if k % 3 == 0 { 2 } else { 0 });
        assert_eq!(values, reference[k * 2..k * 2 + 2].to_vec(), "step {k}");
    }
}

#[test]
fn bad_inputs_are_refused_with_their_own_codes_and_the_episode_goes_on() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    let observe = |k: u32, values: HVec<f32, MAX_OBS_VALUES>| Request::Observation { k, values };
    assert!(matches!(h.handle(&Request::Reset { seed: 1 }), Response::Ready(_)));
    // An injected NaN in the warm-up window: refused with its index, nothing taken.
    let mut warm = noise_stream(1);
    warm[5] = f32::NAN;
    h.handle(&rows(&warm));
    assert_eq!(err(h.handle(&observe(0, obs(0)))), (ErrorCode::NoiseOutOfRange, 5));
    // A huge finite observation on the PRNG: refused, and the same k is taken next.
    assert!(matches!(h.handle(&Request::Reset { seed: 1 }), Response::Ready(_)));
    let huge: HVec<f32, MAX_OBS_VALUES> = (0..3).map(|_| f32::MAX).collect();
    assert_eq!(err(h.handle(&observe(0, huge))), (ErrorCode::ObservationOutOfRange, 0));
    let (k, values, evaluations) = action(h.handle(&observe(0, obs(0))));
    assert_eq!((k, evaluations), (0, 4));
    assert!(values.iter().all(|v| v.is_finite()));
}

/// The queue's length as the device reports it (an empty `Noise` frame adds nothing).
fn queued(h: &mut Handler<'_, '_, Unmeasured>) -> u32 {
    match h.handle(&rows(&[])) {
        Response::Queued { values } => values,
        other => panic!("expected Queued, got {other:?}"),
    }
}

/// Every refusal leaves the whole device state as it was: a twin device that never saw the
/// refused request answers the rest of the episode identically, bit for bit (window, history,
/// queue, step counter and expected `k` all feed those answers).
#[test]
fn every_refusal_leaves_the_whole_device_state_as_before() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let noise = noise_stream(6);
    let mut nan = obs(2);
    nan[1] = f32::NAN;
    let huge: HVec<f32, MAX_OBS_VALUES> = (0..3).map(|_| 1e30).collect();
    let short: HVec<f32, MAX_OBS_VALUES> = obs(2).iter().take(2).copied().collect();
    let full = vec![0.5f32; NOISE_QUEUE_VALUES];
    // (the refused request, its code) at step 2, before step 2's noise was sent or after.
    let cases: Vec<(Request, ErrorCode, bool)> = vec![
        (Request::Observation { k: 2, values: obs(2) }, ErrorCode::NoiseExhausted, false),
        (Request::Observation { k: 3, values: obs(2) }, ErrorCode::OutOfOrder, true),
        (Request::Observation { k: 2, values: short }, ErrorCode::ObservationLength, true),
        (Request::Observation { k: 2, values: nan }, ErrorCode::NonFiniteObservation, true),
        (Request::Observation { k: 2, values: huge }, ErrorCode::ObservationOutOfRange, true),
        (rows(&[0.1]), ErrorCode::NoiseShape, true),
        (Request::Noise { rows: HVec::from_slice(&full[..MAX_NOISE_VALUES]).unwrap() }, ErrorCode::NoiseOverflow, true),
    ];
    for (refused, code, after_noise) in cases {
        let (mut arena_a, mut arena_b) = (vec![0.0; ARENA], vec![0.0; ARENA]);
        let mut a = Handler::new(Ok(&loaded), &mut arena_a, Unmeasured);
        let mut b = Handler::new(Ok(&loaded), &mut arena_b, Unmeasured);
        let mut fed = 0;
        for k in 0..6usize {
            let need = if k == 0 { 8 } else { 2 };
            // (request, whether the twin gets it too)
            let mut requests = vec![];
            if k == 0 {
                requests.push((Request::Reset { seed: 9 }, true));
            }
            if k == 2 && !after_noise {
                requests.push((refused.clone(), false));
            }
            requests.push((rows(&noise[fed..fed + need]), true));
            fed += need;
            if k == 2 && after_noise {
                if code == ErrorCode::NoiseOverflow {
                    // Fill the queue to less than one frame from full, so the next overflows.
                    let pad = (NOISE_QUEUE_VALUES - need - MAX_NOISE_VALUES) / 2 * 2 + 2;
                    requests.push((rows(&full[..pad]), true));
                }
                requests.push((refused.clone(), false));
            }
            requests.push((Request::Observation { k: k as u32, values: obs(k) }, true));
            for (r, both) in &requests {
                let got = a.handle(r);
                if *both {
                    let want = b.handle(r);
                    assert_eq!(format!("{got:?}"), format!("{want:?}"), "{code:?}: step {k}, {r:?}");
                } else {
                    assert_eq!(err(got).0, code, "step {k}");
                }
            }
            assert_eq!(queued(&mut a), queued(&mut b), "{code:?}: step {k}");
            assert_eq!(format!("{:?}", a.handle(&Request::Stats)), format!("{:?}", b.handle(&Request::Stats)));
        }
    }
}

/// A bad injected value is refused before anything is popped: the queue keeps every value
/// (the retry meets the same value), the step is not taken, and `k` stays; for the shifted
/// sampler's warm-up and steady steps, and for the streaming sampler, whose call draws its
/// noise value by value while it runs (a bad value deep in the call).
#[test]
fn a_bad_noise_value_is_refused_without_consuming_the_queue() {
    let shifted = blob();
    let mut bundle = random_bundle(&config(), 11);
    bundle.sampler = sfp_core::SamplerKind::Streaming { execute: 2, chunks: 2 };
    let streaming = AlignedBytes::new(&convert_f32(&bundle).unwrap());
    for (blob, bad_step) in [(&shifted, 0usize), (&shifted, 2), (&streaming, 0), (&streaming, 2)] {
        let loaded = load(blob.as_bytes(), ARENA).unwrap();
        let sampler = loaded.info.sampler_kind().unwrap();
        let mut arena = vec![0.0; ARENA];
        let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
        h.handle(&Request::Reset { seed: 1 });
        for k in 0..=bad_step {
            let need = noise_values_for_step(&config(), sampler, k as u32);
            let mut values: Vec<f32> = (0..need).map(|i| ((i as f32) * 0.7).sin()).collect();
            if k == bad_step {
                // The last value the step needs: for the streaming call, the final z.
                values[need - 1] = f32::NAN;
            }
            for chunk in values.chunks(MAX_NOISE_VALUES) {
                assert!(matches!(h.handle(&rows(chunk)), Response::Queued { .. }));
            }
            let observe = Request::Observation { k: k as u32, values: obs(k) };
            if k < bad_step {
                action(h.handle(&observe));
                continue;
            }
            for _ in 0..2 {
                assert_eq!(err(h.handle(&observe)), (ErrorCode::NoiseOutOfRange, need as u32 - 1), "{sampler:?}");
                assert_eq!(queued(&mut h), need as u32, "{sampler:?} step {k}: nothing popped");
            }
            let later = Request::Observation { k: k as u32 + 1, values: obs(k) };
            assert_eq!(err(h.handle(&later)), (ErrorCode::OutOfOrder, k as u32));
        }
    }
}

/// The documented order of an observation's checks (docs/protocol.md, "Which check comes
/// first"): the step's injected noise before the observation's values, so a host that sends a
/// bad observation before its noise hears `NoiseExhausted`, and one with a bad noise value
/// hears `NoiseOutOfRange`, whatever the observation holds.
#[test]
fn noise_is_checked_before_the_observations_values() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    h.handle(&Request::Reset { seed: 2 });
    h.handle(&rows(&noise_stream(1)));
    action(h.handle(&Request::Observation { k: 0, values: obs(0) }));
    let mut nan = obs(1);
    nan[0] = f32::NAN;
    let short: HVec<f32, MAX_OBS_VALUES> = obs(1).iter().take(2).copied().collect();
    assert_eq!(err(h.handle(&Request::Observation { k: 1, values: nan.clone() })), (ErrorCode::NoiseExhausted, 2));
    // The length is checked before the noise.
    assert_eq!(err(h.handle(&Request::Observation { k: 1, values: short })), (ErrorCode::ObservationLength, 3));
    h.handle(&rows(&[f32::NAN, 0.5]));
    assert_eq!(err(h.handle(&Request::Observation { k: 1, values: nan })), (ErrorCode::NoiseOutOfRange, 0));
}

/// The device follows the blob's observation limit as the host library does: a value just
/// inside it acts, one just beyond it (and within the old ±1e4) is refused with its index, and
/// the episode goes on.
#[test]
fn the_device_refuses_observations_beyond_the_blobs_limit() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let normalizer = loaded.model.normalizer();
    let limit = normalizer.obs_limit();
    assert_eq!(limit, sfp_core::normalizer::DEFAULT_OBS_LIMIT);
    let raw = |v: [f32; 3]| -> HVec<f32, MAX_OBS_VALUES> {
        let mut out = [0.0; 3];
        normalizer.unnormalize_obs(&v, &mut out);
        HVec::from_slice(&out).unwrap()
    };
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    h.handle(&Request::Reset { seed: 4 });
    action(h.handle(&Request::Observation { k: 0, values: raw([0.98 * limit, -0.98 * limit, 0.0]) }));
    let beyond = raw([0.0, 0.5, -1.05 * limit]);
    assert_eq!(err(h.handle(&Request::Observation { k: 1, values: beyond })), (ErrorCode::ObservationOutOfRange, 2));
    action(h.handle(&Request::Observation { k: 1, values: raw([0.1, 0.2, 0.3]) }));
}

// ---- camera frames ----

use sfp_link::camera::{frame_chunks, frame_info, CameraError, CameraSource, FrameShape};

fn pixels(len: usize, seed: u32) -> Vec<u8> {
    (0..len as u32)
        .map(|i| (i.wrapping_mul(2_654_435_761).wrapping_add(seed.wrapping_mul(40_503)) >> 11) as u8)
        .collect()
}

fn chunk(camera: u8, seq: u32, bytes: &[u8]) -> Request {
    Request::FrameChunk { camera, seq, bytes: HVec::from_slice(bytes).unwrap() }
}

const GRAY: fn(u16, u16) -> FrameShape = |width, height| FrameShape { width, height, format: PixelFormat::Gray8 };

/// Sends a whole frame in `size`-byte chunks; returns the reply to the last chunk.
fn send_frame(
    h: &mut Handler<'_, '_, Unmeasured>,
    camera: u8,
    k: u32,
    shape: FrameShape,
    bytes: &[u8],
    size: usize,
) -> Response {
    let info = frame_info(camera, k, shape, bytes);
    assert!(matches!(h.handle(&Request::FrameBegin(info)), Response::FrameAwaiting { seq: 0, .. }));
    let mut last = None;
    for c in frame_chunks(camera, bytes, size) {
        last = Some(h.handle(&c));
    }
    last.unwrap()
}

#[test]
fn a_frame_in_chunks_is_assembled_checked_and_held_per_camera() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    let capacity = (ARENA - loaded.model.arena_len()) * 4;
    let info = match h.handle(&Request::Reset { seed: 1 }) {
        Response::Ready(info) => info,
        other => panic!("{other:?}"),
    };
    assert_eq!(info.frame_capacity_bytes as usize, capacity);
    assert_eq!(info.protocol_version, 5);

    // A 40 x 30 RGB888 frame (3600 bytes) in chunks of 1000: FrameAwaiting names each next
    // chunk and what is left; the last one's reply is the frame held.
    let rgb = FrameShape { width: 40, height: 30, format: PixelFormat::Rgb888 };
    let a = pixels(3600, 1);
    let header = frame_info(2, 0, rgb, &a);
    assert_eq!(h.handle(&Request::FrameBegin(header)), Response::FrameAwaiting { camera: 2, seq: 0, remaining: 3600 });
    for (seq, c) in frame_chunks(2, &a, 1000).enumerate() {
        let reply = h.handle(&c);
        if seq < 3 {
            assert_eq!(
                reply,
                Response::FrameAwaiting { camera: 2, seq: seq as u32 + 1, remaining: 2600 - 1000 * seq as u32 }
            );
        } else {
            assert_eq!(reply, Response::FrameHeld(header));
        }
    }
    let (held, bytes) = h.frames().unwrap().held(2).unwrap();
    assert_eq!((held, bytes), (header, &a[..]));

    // A second camera beside it; both are held.
    let b = pixels(64 * 48, 2);
    let gray = GRAY(64, 48);
    assert!(matches!(send_frame(&mut h, 0, 0, gray, &b, MAX_CHUNK_BYTES), Response::FrameHeld(_)));
    assert_eq!(h.frames().unwrap().held(2).unwrap().1, &a[..]);
    assert_eq!(h.frames().unwrap().held(0).unwrap().1, &b[..]);

    // The link-fed camera hands the held frame out for its step only.
    let mut camera = h.camera(2).unwrap();
    assert_eq!(camera.shape(), Some(rgb));
    let frame = camera.capture(0).unwrap();
    assert_eq!((frame.camera, frame.k, frame.shape, frame.pixels), (2, 0, rgb, &a[..]));
    assert_eq!(camera.capture(1), Err(CameraError::Stale { held_k: 0 }));
    assert_eq!(h.camera(3).unwrap().capture(0), Err(CameraError::NoFrame));

    // Frames do not touch the episode: step 0 acts, and the next frame must be for k = 1.
    action(h.handle(&Request::Observation { k: 0, values: obs(0) }));
    let next = frame_info(2, 0, rgb, &a);
    assert_eq!(err(h.handle(&Request::FrameBegin(next))), (ErrorCode::OutOfOrder, 1));

    // A new frame of camera 2 replaces its old one (released at FrameBegin), and camera 0's
    // frame, packed after it, moves down intact.
    let c = pixels(3600, 3);
    assert!(matches!(send_frame(&mut h, 2, 1, rgb, &c, 700), Response::FrameHeld(i) if i.k == 1));
    assert_eq!(h.frames().unwrap().held(0).unwrap().1, &b[..]);
    assert_eq!(h.frames().unwrap().held(2).unwrap().1, &c[..]);
    assert_eq!(h.camera(2).unwrap().capture(1).unwrap().pixels, &c[..]);

    // A frame of an odd length: the next one still starts on a word boundary.
    let odd = pixels(3, 9);
    assert!(matches!(send_frame(&mut h, 1, 1, GRAY(3, 1), &odd, 2), Response::FrameHeld(_)));
    assert!(matches!(send_frame(&mut h, 3, 1, GRAY(5, 1), &pixels(5, 10), 5), Response::FrameHeld(_)));
    for camera in [0, 1, 2, 3] {
        let (_, bytes) = h.frames().unwrap().held(camera).unwrap();
        assert_eq!(bytes.as_ptr() as usize % 4, 0, "camera {camera}'s frame is word-aligned");
    }
    assert_eq!(h.frames().unwrap().held(1).unwrap().1, &odd[..]);

    // Reset drops every frame.
    h.handle(&Request::Reset { seed: 1 });
    assert!(h.frames().unwrap().held(0).is_none() && h.frames().unwrap().held(2).is_none());
}

#[test]
fn bad_frames_and_chunks_get_their_own_codes() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    let capacity = ((ARENA - loaded.model.arena_len()) * 4) as u32;
    let shape = GRAY(4, 4);
    let px = pixels(16, 4);
    let good = frame_info(0, 0, shape, &px);
    assert_eq!(err(h.handle(&Request::FrameBegin(good))), (ErrorCode::NotReset, 0));
    assert_eq!(err(h.handle(&chunk(0, 0, &px))), (ErrorCode::NotReset, 0));
    h.handle(&Request::Reset { seed: 0 });
    let begin = |info: FrameInfo| Request::FrameBegin(info);
    for (bad, want) in [
        (FrameInfo { k: 3, ..good }, (ErrorCode::OutOfOrder, 0)),
        (FrameInfo { camera: 4, ..good }, (ErrorCode::FrameCamera, MAX_CAMERAS as u32)),
        (FrameInfo { format: 3, ..good }, (ErrorCode::FrameFormat, 3)),
        (FrameInfo { bytes: 48, ..good }, (ErrorCode::FrameShape, 16)),
        (FrameInfo { format: PixelFormat::Rgb565 as u8, ..good }, (ErrorCode::FrameShape, 32)),
        (FrameInfo { width: 0, bytes: 0, ..good }, (ErrorCode::FrameShape, 0)),
        (FrameInfo { width: 1000, height: 1000, bytes: 1_000_000, ..good }, (ErrorCode::FrameTooLarge, capacity)),
    ] {
        assert_eq!(err(h.handle(&begin(bad))), want, "{bad:?}");
    }
    assert_eq!(err(h.handle(&chunk(0, 0, &px))), (ErrorCode::NoFrameOpen, 0));
    assert!(matches!(h.handle(&begin(good)), Response::FrameAwaiting { .. }));
    assert_eq!(err(h.handle(&chunk(1, 0, &px[..8]))), (ErrorCode::FrameCamera, 0));
    assert_eq!(err(h.handle(&chunk(0, 1, &px[..8]))), (ErrorCode::FrameSequence, 0));
    assert_eq!(err(h.handle(&chunk(0, 0, &[]))), (ErrorCode::FrameChunkSize, 16));
    assert_eq!(err(h.handle(&chunk(0, 0, &[0; 17]))), (ErrorCode::FrameChunkSize, 16));
    assert!(matches!(h.handle(&chunk(0, 0, &px[..8])), Response::FrameAwaiting { seq: 1, remaining: 8, .. }));
    assert_eq!(err(h.handle(&chunk(0, 0, &px[..8]))), (ErrorCode::FrameSequence, 1));
    assert_eq!(err(h.handle(&chunk(0, 2, &px[8..]))), (ErrorCode::FrameSequence, 1));
    assert_eq!(err(h.handle(&chunk(0, 1, &px[8..]).clone_with_extra())), (ErrorCode::FrameChunkSize, 8));
    // A bad last chunk: the CRC computed over what arrived, and the frame still open at chunk 1.
    let mut wrong = px.clone();
    wrong[15] ^= 0x80;
    let computed = sfp_core::blob::CRC.checksum(&wrong);
    assert_eq!(err(h.handle(&chunk(0, 1, &wrong[8..]))), (ErrorCode::FrameChecksum, computed));
    assert_eq!(h.frames().unwrap().open().map(|(_, seq, left)| (seq, left)), Some((1, 8)));
    assert!(h.frames().unwrap().held(0).is_none());
    assert_eq!(h.handle(&chunk(0, 1, &px[8..])), Response::FrameHeld(good));
    assert_eq!(err(h.handle(&chunk(0, 2, &px[..1]))), (ErrorCode::NoFrameOpen, 0));

    // The room a frame has is the buffer less the other cameras' frames, not its own.
    let big = capacity as usize - 16;
    let wide = GRAY(big as u16 / 4, 4);
    let fill = pixels(wide.bytes() as usize, 5);
    assert!(matches!(send_frame(&mut h, 1, 0, wide, &fill, MAX_CHUNK_BYTES), Response::FrameHeld(_)));
    let left = capacity - 16 - wide.bytes() as u32;
    let too_big = frame_info(2, 0, GRAY(4, 8), &pixels(32, 6));
    assert_eq!(err(h.handle(&begin(too_big))), (ErrorCode::FrameTooLarge, left));
    // Camera 1 again, as large: fits in place of its own frame.
    assert!(matches!(send_frame(&mut h, 1, 0, wide, &fill, MAX_CHUNK_BYTES), Response::FrameHeld(_)));
    assert_eq!(h.frames().unwrap().held(0).unwrap().1, &px[..]);
}

trait WithExtra {
    fn clone_with_extra(&self) -> Request;
}

impl WithExtra for Request {
    /// The chunk with one byte more.
    fn clone_with_extra(&self) -> Request {
        match self {
            Request::FrameChunk { camera, seq, bytes } => {
                let mut bytes = bytes.clone();
                bytes.push(0).unwrap();
                Request::FrameChunk { camera: *camera, seq: *seq, bytes }
            }
            other => other.clone(),
        }
    }
}

/// Everything of the device state that answers show, compared between twins: the rest of the
/// episode's replies (actions bit for bit), the queue, the step counter, and the frames held
/// and open.
fn assert_twins(a: &mut Handler<'_, '_, Unmeasured>, b: &mut Handler<'_, '_, Unmeasured>, what: &str) {
    assert_eq!(queued(a), queued(b), "{what}");
    assert_eq!(format!("{:?}", a.handle(&Request::Stats)), format!("{:?}", b.handle(&Request::Stats)), "{what}");
    let (fa, fb) = (a.frames().unwrap(), b.frames().unwrap());
    assert_eq!(fa.open(), fb.open(), "{what}: open frame");
    for camera in 0..MAX_CAMERAS as u8 {
        assert_eq!(fa.held(camera), fb.held(camera), "{what}: camera {camera}");
    }
}

/// A refused frame header or chunk leaves the whole device as it was, policy and frames: a
/// twin that never saw it answers every later request the same, bit for bit.
#[test]
fn every_refused_frame_request_leaves_the_whole_device_state_as_before() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let noise = noise_stream(5);
    let shape = FrameShape { width: 20, height: 20, format: PixelFormat::Rgb565 };
    let px = pixels(800, 7);
    let mut wrong_last = px.clone();
    wrong_last[799] ^= 1;
    let huge = FrameInfo { width: 2000, height: 2000, bytes: 4_000_000, ..frame_info(0, 2, GRAY(1, 1), &[0]) };
    // (refused requests, sent at step 2 after chunk 0 of camera 1's frame, with their codes)
    let cases: Vec<(Request, ErrorCode)> = vec![
        (Request::FrameBegin(frame_info(1, 3, shape, &px)), ErrorCode::OutOfOrder),
        (Request::FrameBegin(frame_info(9, 2, shape, &px)), ErrorCode::FrameCamera),
        (Request::FrameBegin(FrameInfo { format: 200, ..frame_info(1, 2, shape, &px) }), ErrorCode::FrameFormat),
        (Request::FrameBegin(FrameInfo { height: 21, ..frame_info(1, 2, shape, &px) }), ErrorCode::FrameShape),
        (Request::FrameBegin(huge), ErrorCode::FrameTooLarge),
        (chunk(2, 1, &px[300..600]), ErrorCode::FrameCamera),
        (chunk(1, 0, &px[..300]), ErrorCode::FrameSequence),
        (chunk(1, 2, &px[600..]), ErrorCode::FrameSequence),
        (chunk(1, 1, &[]), ErrorCode::FrameChunkSize),
        (chunk(1, 1, &pixels(501, 1)), ErrorCode::FrameChunkSize),
        (chunk(1, 1, &wrong_last[300..]), ErrorCode::FrameChecksum),
    ];
    for (refused, code) in cases {
        let (mut arena_a, mut arena_b) = (vec![0.0; ARENA], vec![0.0; ARENA]);
        let mut a = Handler::new(Ok(&loaded), &mut arena_a, Unmeasured);
        let mut b = Handler::new(Ok(&loaded), &mut arena_b, Unmeasured);
        let mut fed = 0;
        for k in 0..5usize {
            let need = if k == 0 { 8 } else { 2 };
            let mut requests = vec![];
            if k == 0 {
                requests.push((Request::Reset { seed: 9 }, true));
            }
            requests.push((rows(&noise[fed..fed + need]), true));
            fed += need;
            // Every step: camera 0's frame; at step 2 camera 1's too, with the refusal after its
            // first chunk (for the checksum case, in place of the last chunk).
            let frame0 = pixels(64, k as u32);
            requests.push((Request::FrameBegin(frame_info(0, k as u32, GRAY(8, 8), &frame0)), true));
            requests.push((chunk(0, 0, &frame0), true));
            if k == 2 {
                requests.push((Request::FrameBegin(frame_info(1, 2, shape, &px)), true));
                requests.push((chunk(1, 0, &px[..300]), true));
                requests.push((refused.clone(), false));
                if code == ErrorCode::FrameChecksum {
                    requests.push((chunk(1, 1, &px[300..]), true));
                } else {
                    requests.push((chunk(1, 1, &px[300..600]), true));
                    requests.push((chunk(1, 2, &px[600..]), true));
                }
            }
            requests.push((Request::Observation { k: k as u32, values: obs(k) }, true));
            for (r, both) in &requests {
                let got = a.handle(r);
                if *both {
                    let want = b.handle(r);
                    assert_eq!(format!("{got:?}"), format!("{want:?}"), "{code:?}: step {k}, {r:?}");
                } else {
                    assert_eq!(err(got).0, code, "{code:?}: step {k}, {r:?}");
                }
            }
            assert_twins(&mut a, &mut b, &format!("{code:?}: step {k}"));
        }
        assert_eq!(a.frames().unwrap().held(1).map(|(_, p)| p.to_vec()), Some(px.clone()), "{code:?}");
    }
}

/// Random frame traffic — headers and chunks with random cameras, steps, shapes, formats,
/// sequence numbers, sizes and bytes, valid ones among them, interleaved with the episode's
/// own steps — never panics, and every refusal leaves the device as it was: a twin that gets
/// only the requests the first one accepted gives the same replies, holds the same frames and
/// takes the same actions, bit for bit.
#[test]
fn random_frame_traffic_never_panics_and_refusals_change_nothing() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let capacity = (ARENA - loaded.model.arena_len()) * 4;
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move |n: u64| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state % n.max(1)
    };
    let mut held = 0;
    for episode in 0..40u64 {
        let (mut arena_a, mut arena_b) = (vec![0.0; ARENA], vec![0.0; ARENA]);
        let mut a = Handler::new(Ok(&loaded), &mut arena_a, Unmeasured);
        let mut b = Handler::new(Ok(&loaded), &mut arena_b, Unmeasured);
        let (mut accepted, mut refused) = (0, 0);
        let mut send = |a: &mut Handler<'_, '_, Unmeasured>, b: &mut Handler<'_, '_, Unmeasured>, r: &Request| {
            let got = a.handle(r);
            if matches!(got, Response::Error { .. }) {
                refused += 1;
            } else {
                accepted += 1;
                assert_eq!(format!("{got:?}"), format!("{:?}", b.handle(r)), "episode {episode}: {r:?}");
            }
            got
        };
        send(&mut a, &mut b, &Request::Reset { seed: episode });
        // A frame being sent well, to aim the random chunks at: (camera, bytes, next seq, at).
        let mut current: Option<(u8, Vec<u8>, u32, usize)> = None;
        let mut k = 0u32;
        for _ in 0..300 {
            let request = match next(10) {
                // A step (the frames follow the episode's k).
                0 => {
                    let r = Request::Observation { k, values: obs(k as usize) };
                    k += 1;
                    r
                }
                // A header: sometimes good (then its chunks are aimed at), often not.
                1..=3 => {
                    let format = if next(8) == 0 { next(256) as u8 } else { next(3) as u8 };
                    let bpp = PixelFormat::from_code(format).map_or(1, |f| f.bytes_per_pixel()) as u64;
                    let (w, h) = (next(70) as u16, next(70) as u16);
                    let mut bytes = w as u64 * h as u64 * bpp;
                    if next(6) == 0 {
                        bytes = next(capacity as u64 * 2);
                    }
                    let camera = if next(10) == 0 { next(256) as u8 } else { next(MAX_CAMERAS as u64) as u8 };
                    let step = if next(10) == 0 { next(5) as u32 } else { k };
                    let pixels = pixels(bytes.min(20_000) as usize, next(1000) as u32);
                    let mut info =
                        FrameInfo { camera, k: step, width: w, height: h, format, bytes: bytes as u32, crc: 0 };
                    info.crc = if next(10) == 0 {
                        next(u32::MAX as u64) as u32
                    } else {
                        sfp_core::blob::CRC.checksum(&pixels)
                    };
                    current = Some((camera, pixels, 0, 0));
                    Request::FrameBegin(info)
                }
                // A chunk: usually the current frame's next, often wrong in one way.
                _ => {
                    let (camera, pixels, seq, at) = current.clone().unwrap_or((0, vec![1; 64], 0, 0));
                    let left = pixels.len().saturating_sub(at);
                    let mut len = (1 + next(MAX_CHUNK_BYTES as u64) as usize).min(left.max(1));
                    let mut c = (camera, seq);
                    match next(8) {
                        0 => c.0 = next(MAX_CAMERAS as u64 + 1) as u8,
                        1 => c.1 = seq.wrapping_add(next(3) as u32).wrapping_sub(1),
                        2 => len = next(MAX_CHUNK_BYTES as u64 + 1) as usize,
                        _ => {}
                    }
                    let mut bytes: Vec<u8> = pixels.get(at..).unwrap_or(&[]).iter().copied().take(len).collect();
                    bytes.resize(len, 0x5a);
                    if next(12) == 0 && !bytes.is_empty() {
                        bytes[0] ^= 0x10;
                    }
                    if let Some(cur) = current.as_mut() {
                        if (c.0, c.1) == (cur.0, cur.2) {
                            // Assume taken; a refusal keeps the device where it was, and the
                            // next aimed chunk then simply misses (the twin check still holds).
                            cur.2 += 1;
                            cur.3 += len;
                        }
                    }
                    Request::FrameChunk { camera: c.0, seq: c.1, bytes: HVec::from_slice(&bytes).unwrap() }
                }
            };
            // (Observations on the PRNG with in-range values: every step is taken, so `k`
            // stays the device's.)
            if let Response::FrameHeld(_) = send(&mut a, &mut b, &request) {
                held += 1;
            }
        }
        assert_twins(&mut a, &mut b, &format!("episode {episode}"));
        // And the rest of the episode is the same on both.
        for _ in 0..3 {
            let r = Request::Observation { k, values: obs(k as usize) };
            assert_eq!(format!("{:?}", a.handle(&r)), format!("{:?}", b.handle(&r)));
            k += 1;
        }
        assert!(accepted > 20 && refused > 20, "episode {episode}: {accepted} accepted, {refused} refused");
    }
    assert!(held > 40, "only {held} frames completed: the traffic should complete some");
}

/// A camera policy on the device (protocol version 4): each observation takes the frame held
/// for its step, the actions are the library's `step_frame` rollout bit for bit, and an
/// observation without its frame, or with a frame of another shape, is refused by name and
/// leaves the episode where it was.
#[cfg(feature = "camera")]
#[test]
fn a_camera_policy_steps_on_the_held_frame_and_refuses_a_missing_or_wrong_one() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/encoder/mono48x64_crop45x61");
    let blob = AlignedBytes::new(
        &sfp_export::convert_bundle(&dir, sfp_core::blob::Precision::Int8x16, Some(&dir.join("calib.safetensors")))
            .unwrap()
            .blob,
    );
    let arena_words = 1 << 18;
    let loaded = load(blob.as_bytes(), arena_words).unwrap();
    let encoder = loaded.model.config().encoder.unwrap();
    let (steps, s, d) = (6, encoder.state_dim as usize, 3);
    let frames: Vec<Vec<u8>> = (0..steps).map(|k| pixels(encoder.frame_len(), k as u32)).collect();
    let state = |k: usize| -> HVec<f32, MAX_OBS_VALUES> { (0..s).map(|i| ((k * s + i) as f32 * 0.37).sin()).collect() };
    let noise: Vec<f32> = (0..(8 + steps - 1) * d).map(|i| ((i as f32) * 1.3).cos()).collect();
    let inputs = RollInputs {
        steps,
        obs: (0..steps).flat_map(|k| state(k).to_vec()).collect(),
        noise: noise.clone(),
        frames: frames.concat(),
    };
    let reference = eval_rollout(&loaded.model, &inputs).unwrap();

    let mut arena = vec![0.0; arena_words];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    assert!(matches!(h.handle(&Request::Reset { seed: 0 }), Response::Ready(_)));
    assert!(matches!(h.handle(&rows(&noise)), Response::Queued { .. }));
    let shape = GRAY(encoder.width as u16, encoder.height as u16);
    for k in 0..steps {
        let observe = Request::Observation { k: k as u32, values: state(k) };
        if k == 2 {
            // No frame for step 2 yet (step 1's is held): refused, nothing consumed.
            assert_eq!(err(h.handle(&observe)), (ErrorCode::NoFrame, 2));
            // A frame of another width: refused by the policy's frame size.
            let wrong = GRAY(encoder.width as u16 - 1, encoder.height as u16);
            let bytes = pixels(wrong.bytes() as usize, 9);
            assert!(matches!(send_frame(&mut h, 0, 2, wrong, &bytes, MAX_CHUNK_BYTES), Response::FrameHeld(_)));
            assert_eq!(err(h.handle(&observe)), (ErrorCode::FrameMismatch, encoder.frame_len() as u32));
        }
        assert!(matches!(send_frame(&mut h, 0, k as u32, shape, &frames[k], MAX_CHUNK_BYTES), Response::FrameHeld(_)));
        let (got_k, values, _) = action(h.handle(&observe));
        assert_eq!(got_k, k as u32);
        let want = &reference[k * d..(k + 1) * d];
        assert_eq!(
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "step {k}"
        );
    }
}

/// A device with a camera of its own: `capture` copies `frame` (or reports nothing when it is
/// empty), as the firmware's semihosting camera reads its file.
#[cfg(feature = "camera")]
struct OwnCamera {
    frame: Vec<u8>,
}

#[cfg(feature = "camera")]
impl sfp_link::Platform for OwnCamera {
    fn instructions(&mut self) -> u64 {
        0
    }
    fn stack(&mut self) -> sfp_link::protocol::StackUse {
        sfp_link::protocol::StackUse::default()
    }
    fn capture(&mut self, _camera: u8, frame: &mut [u8]) -> bool {
        if self.frame.len() != frame.len() {
            return false;
        }
        frame.copy_from_slice(&self.frame);
        true
    }
}

#[cfg(feature = "camera")]
#[test]
fn a_captured_frame_is_checked_and_held_as_a_sent_one() {
    let blob = blob();
    let loaded = load(blob.as_bytes(), ARENA).unwrap();
    let rgb = FrameShape { width: 40, height: 30, format: PixelFormat::Rgb888 };
    let a = pixels(3600, 4);

    // Without a camera of its own the device says so, and holds nothing.
    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, Unmeasured);
    let info = frame_info(1, 0, rgb, &a);
    assert_eq!(err(h.handle(&Request::FrameCapture(info))), (ErrorCode::NotReset, 0));
    h.handle(&Request::Reset { seed: 1 });
    assert_eq!(err(h.handle(&Request::FrameCapture(info))), (ErrorCode::NoCameraSource, 1));
    assert!(h.frames().unwrap().held(1).is_none() && h.frames().unwrap().open().is_none());
    drop(h);

    let mut arena = vec![0.0; ARENA];
    let mut h = Handler::new(Ok(&loaded), &mut arena, OwnCamera { frame: a.clone() });
    h.handle(&Request::Reset { seed: 1 });
    // The frame the camera delivers, held for its step as a frame sent in chunks is.
    assert_eq!(h.handle(&Request::FrameCapture(info)), Response::FrameHeld(info));
    assert_eq!(h.frames().unwrap().held(1).unwrap(), (info, &a[..]));
    assert_eq!(h.camera(1).unwrap().capture(0).unwrap().pixels, &a[..]);
    // Another frame than the host expects (its CRC): refused with the CRC computed, the
    // camera's old frame released and nothing open.
    let b = pixels(3600, 5);
    let wrong = frame_info(1, 0, rgb, &b);
    assert_eq!(err(h.handle(&Request::FrameCapture(wrong))), (ErrorCode::FrameChecksum, info.crc));
    assert!(h.frames().unwrap().held(1).is_none() && h.frames().unwrap().open().is_none());
    // The header is checked first: a wrong step, shape or camera changes nothing.
    assert_eq!(err(h.handle(&Request::FrameCapture(frame_info(1, 3, rgb, &a)))), (ErrorCode::OutOfOrder, 0));
    let bad_shape = FrameInfo { bytes: 3599, ..info };
    assert_eq!(err(h.handle(&Request::FrameCapture(bad_shape))), (ErrorCode::FrameShape, 3600));
    assert_eq!(h.handle(&Request::FrameCapture(info)), Response::FrameHeld(info));
}
