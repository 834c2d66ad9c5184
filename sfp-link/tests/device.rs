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
    let inputs = RollInputs { steps, obs: (0..steps).flat_map(|k| obs(k).to_vec()).collect(), noise: noise.clone() };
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
    let inputs = RollInputs { steps, obs: (0..steps).flat_map(|k| obs(k).to_vec()).collect(), noise: noise.clone() };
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
