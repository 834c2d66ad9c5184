//! Camera policies (docs/encoder.md) against PyTorch: the observation encoder's features and a
//! whole camera rollout (frames encoded once per step into the history) of the
//! `tests/fixtures/encoder/*` bundles, at the state policies' f32 tolerances (network
//! `1e-4·(1+max|ref|)`, rollout `1e-3` of the action range), on every kernel backend the host
//! has; and the typed errors of a camera policy's bad inputs.

use safetensors::{Dtype, SafeTensors};
use sfp_core::backend::{Kernels, Portable, Reference};
use sfp_core::blob::Precision;
use sfp_core::exec::NoObserver;
use sfp_core::{Buffer, Error, GaussianNoise, Model, Policy, StreamNoise};
use sfp_export::{AlignedBytes, Bundle};

const FIXTURES: [&str; 2] = ["rgb96_crop84", "mono48x64_crop45x61"];

/// A bad step tried on a running policy.
type BadStep<'c> = &'c dyn Fn(&mut Policy<'_, '_>, &mut GaussianNoise) -> Result<(), Error>;

struct Golden {
    blob: AlignedBytes,
    io: Vec<u8>,
}

impl Golden {
    fn load(name: &str) -> Self {
        let dir = sfp_tests::fixtures_dir().join("encoder").join(name);
        let bundle = Bundle::load(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let blob = sfp_export::convert_f32(&bundle).unwrap_or_else(|e| panic!("{name}: {e}"));
        let io = std::fs::read(dir.join("io.safetensors")).expect("io.safetensors");
        Self { blob: AlignedBytes::new(&blob), io }
    }

    fn model(&self) -> Model<'_> {
        Model::from_blob(self.blob.as_bytes()).expect("the camera blob loads")
    }

    fn tensor(&self, name: &str) -> (Vec<usize>, Vec<u8>, Dtype) {
        let st = SafeTensors::deserialize(&self.io).expect("io.safetensors parses");
        let view = st.tensor(name).unwrap_or_else(|_| panic!("io.safetensors has {name}"));
        (view.shape().to_vec(), view.data().to_vec(), view.dtype())
    }

    fn bytes(&self, name: &str) -> (Vec<usize>, Vec<u8>) {
        let (shape, data, dtype) = self.tensor(name);
        assert_eq!(dtype, Dtype::U8, "{name} is u8");
        (shape, data)
    }

    fn floats(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let (shape, data, dtype) = self.tensor(name);
        assert_eq!(dtype, Dtype::F32, "{name} is f32");
        (shape, data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
    }
}

/// The largest feature error over the fixture's frames, checked against the tolerance.
fn encoder_matches_with<K: Kernels>(name: &str, g: &Golden) -> f32 {
    let model = g.model();
    let encoder = model.config().encoder.expect("a camera policy");
    let (shape, frames) = g.bytes("enc.frames");
    let (_, want) = g.floats("enc.features");
    assert_eq!(shape[1..], [encoder.height as usize, encoder.width as usize, encoder.channels as usize]);
    let f = encoder.features as usize;
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut features = vec![0.0; f];
    let mut worst = 0.0f32;
    for (b, frame) in frames.chunks_exact(encoder.frame_len()).enumerate() {
        model.encode_with::<K>(frame, &mut scratch, &mut features, &mut NoObserver).unwrap();
        let reference = &want[b * f..][..f];
        let diff = sfp_tests::max_abs_diff(&features, reference);
        let tol = 1e-4 * (1.0 + sfp_tests::max_abs(reference));
        assert!(diff <= tol, "{name} frame {b} ({}): features differ by {diff} > {tol}", core::any::type_name::<K>());
        worst = worst.max(diff);
    }
    worst
}

/// The encoder's features for uniform-noise frames, on the reference kernels, the portable
/// ones and the host's default backend.
#[test]
fn encoder_features_match_pytorch() {
    for name in FIXTURES {
        let g = Golden::load(name);
        let worst = [
            encoder_matches_with::<Reference>(name, &g),
            encoder_matches_with::<Portable>(name, &g),
            encoder_matches_with::<sfp_core::backend::DefaultKernels>(name, &g),
        ];
        println!(
            "{name}: encoder features max |diff| {:.2e} / {:.2e} / {:.2e} (reference, portable, default backend)",
            worst[0], worst[1], worst[2]
        );
    }
}

/// A camera rollout: `step_frame` over `roll.frames` and `roll.obs` with the noise stream of
/// `roll.noise` gives PyTorch's `roll.action` (the frames encoded once each, the history of
/// features carried by the ring buffer).
#[test]
fn camera_rollout_matches_pytorch() {
    for name in FIXTURES {
        let g = Golden::load(name);
        let model = g.model();
        let cfg = *model.config();
        let encoder = cfg.encoder.unwrap();
        let (_, frames) = g.bytes("roll.frames");
        let (shape, states) = g.floats("roll.obs");
        let (_, noise) = g.floats("roll.noise");
        let (_, want) = g.floats("roll.action");
        let (steps, s, d) = (shape[0], encoder.state_dim as usize, cfg.action_dim as usize);
        let mut arena = vec![0.0; model.arena_len()];
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let mut stream = StreamNoise::new(&noise);
        let mut action = vec![0.0; d];
        let mut worst = 0.0f32;
        for k in 0..steps {
            let frame = &frames[k * encoder.frame_len()..][..encoder.frame_len()];
            policy.step_frame(frame, &states[k * s..][..s], &mut stream, &mut action).unwrap();
            for (dim, (&a, &r)) in action.iter().zip(&want[k * d..][..d]).enumerate() {
                let rel = (a - r).abs() / model.normalizer().action_range(dim);
                worst = worst.max(rel);
                assert!(rel <= 1e-3, "{name} step {k} dim {dim}: {a} vs {r} ({rel:.2e} of range)");
            }
        }
        println!("{name}: roll.action max |diff| {worst:.3e} of the action range over {steps} steps");
    }
}

/// A camera policy refuses a state-only step, a short frame and a bad state by name, and a
/// refused step leaves the policy where it was (the next good step acts as if it never came).
#[test]
fn bad_camera_observations_are_typed_errors_that_change_nothing() {
    let g = Golden::load("mono48x64_crop45x61");
    let model = g.model();
    let encoder = model.config().encoder.unwrap();
    let (_, frames) = g.bytes("roll.frames");
    let frame = &frames[..encoder.frame_len()];
    let state = vec![0.0f32; encoder.state_dim as usize];
    let run = |bad: BadStep<'_>| {
        let mut arena = vec![0.0; model.arena_len()];
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let mut noise = GaussianNoise::new(7);
        let mut action = vec![0.0; model.config().action_dim as usize];
        let mut actions = Vec::new();
        for step in 0..4 {
            if step == 2 {
                let err = bad(&mut policy, &mut noise);
                assert!(err.is_err());
            }
            policy.step_frame(frame, &state, &mut noise, &mut action).unwrap();
            actions.extend(action.iter().map(|v| v.to_bits()));
        }
        actions
    };
    let clean = run(&|_, _| Err(Error::NonFiniteOutput));
    let expect = |e: Result<(), Error>, want: Error| {
        assert_eq!(e, Err(want));
        e
    };
    let cases: [(&str, BadStep<'_>); 4] = [
        ("a state vector alone", &|p, n| {
            expect(p.step(&state, n, &mut [0.0; 3]), Error::ObservationKind { needs_frame: true })
        }),
        ("a short frame", &|p, n| {
            let want = Error::BufferLength { buffer: Buffer::Frame, expected: encoder.frame_len() as u32, found: 10 };
            expect(p.step_frame(&frame[..10], &state, n, &mut [0.0; 3]), want)
        }),
        ("a NaN state", &|p, n| {
            let nan = [0.0, f32::NAN, 0.0];
            expect(p.step_frame(frame, &nan, n, &mut [0.0; 3]), Error::NonFiniteObservation { index: 1 })
        }),
        ("a short state", &|p, n| {
            let want = Error::BufferLength { buffer: Buffer::Observation, expected: 3, found: 2 };
            expect(p.step_frame(frame, &state[..2], n, &mut [0.0; 3]), want)
        }),
    ];
    for (what, bad) in cases {
        assert_eq!(run(bad), clean, "after {what}");
    }
    // A state policy takes no frames.
    let fixture = sfp_tests::Fixture::load(&sfp_tests::fixtures_dir().join("default"));
    let state_model = fixture.model();
    let mut arena = vec![0.0; state_model.arena_len()];
    let mut policy = Policy::new(&state_model, &mut arena).unwrap();
    let obs = vec![0.0; 20];
    let got = policy.step_frame(frame, &obs, &mut GaussianNoise::new(1), &mut [0.0; 2]);
    assert_eq!(got, Err(Error::ObservationKind { needs_frame: false }));
}

/// A camera policy's f32 blob is format version 3 while a state policy's stays version 2,
/// byte for byte the format it was; an int8 export without calibration frames is refused by
/// name.
#[test]
fn camera_blobs_are_version_3_and_int8_needs_calibration_frames() {
    let dir = sfp_tests::fixtures_dir().join("encoder").join("rgb96_crop84");
    match sfp_export::convert_bundle(&dir, Precision::Int8x16, None) {
        Err(e) => assert!(e.to_string().contains("calib.frames"), "{e}"),
        Ok(_) => panic!("an int8 camera blob was calibrated without frames"),
    }
    // The state fixture's calibration file has no frames.
    let wrong = sfp_tests::fixtures_dir().join("default").join("calib.safetensors");
    match sfp_export::convert_bundle(&dir, Precision::Int8x16, Some(&wrong)) {
        Err(e) => assert!(e.to_string().contains("calib.frames"), "{e}"),
        Ok(_) => panic!("calibrated on a file without frames"),
    }
    let g = Golden::load("rgb96_crop84");
    let blob = sfp_core::blob::Blob::parse(g.blob.as_bytes()).unwrap();
    assert_eq!(blob.version(), sfp_core::blob::FORMAT_VERSION);
    assert_eq!(blob.config().encoder, g.model().config().encoder);
    let state = sfp_tests::Fixture::load(&sfp_tests::fixtures_dir().join("default"));
    assert_eq!(sfp_core::blob::Blob::parse(state.blob.as_bytes()).unwrap().version(), sfp_core::blob::STATE_VERSION);
}

/// sqrt(mean((a-b)²)) / sqrt(mean(b²)): the state policies' network metric.
fn relative_rmse(ours: &[f32], reference: &[f32]) -> f32 {
    let err: f64 = ours.iter().zip(reference).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
    let norm: f64 = reference.iter().map(|b| (*b as f64).powi(2)).sum();
    (err / norm).sqrt() as f32
}

/// The RMSE of `ours` against `reference` (rows of `width`), relative to the spread of the
/// reference across rows: sqrt(Σ (a − b)²) / sqrt(Σ (b − mean_b)²), the mean taken per
/// column over rows. A random-init encoder's features are mostly its Linear's bias (the same
/// for every frame), so against their RMS ([`relative_rmse`]) the error looks smaller than it
/// is; the frame-to-frame signal is the stricter yardstick.
fn signal_rmse(ours: &[f32], reference: &[f32], width: usize) -> f32 {
    let rows = reference.len() / width;
    let mean: Vec<f64> =
        (0..width).map(|c| (0..rows).map(|r| reference[r * width + c] as f64).sum::<f64>() / rows as f64).collect();
    let err: f64 = ours.iter().zip(reference).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
    let spread: f64 = reference.iter().enumerate().map(|(i, b)| (*b as f64 - mean[i % width]).powi(2)).sum();
    (err / spread).sqrt() as f32
}

/// The features of every golden frame through an int8 blob with kernels `K`, as bits.
fn int8_features<K: Kernels>(model: &Model<'_>, frames: &[u8]) -> Vec<f32> {
    let encoder = model.config().encoder.unwrap();
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut out = Vec::new();
    for frame in frames.chunks_exact(encoder.frame_len()) {
        let mut features = vec![0.0; encoder.features as usize];
        model.encode_with::<K>(frame, &mut scratch, &mut features, &mut NoObserver).unwrap();
        out.extend(features);
    }
    out
}

/// Camera policies quantised (int8 weights, int16 or int8 activations; calibrated on the
/// fixture's `calib.frames` along the sampler's path): the encoder's features within 3 %
/// relative RMSE of PyTorch, the same bits on every backend, and the rollout's actions close
/// to PyTorch's.
#[test]
fn int8_camera_policies_stay_close_to_pytorch_and_agree_across_backends() {
    for name in FIXTURES {
        let dir = sfp_tests::fixtures_dir().join("encoder").join(name);
        let g = Golden::load(name);
        let (_, frames) = g.bytes("enc.frames");
        let (_, want) = g.floats("enc.features");
        // The bar (3 % relative RMSE) on both; int16 activations also hold it against
        // the frame-to-frame signal, int8 activations (ReLU outputs on a symmetric scale use
        // half of it) do not (docs/encoder.md).
        for (precision, signal_bound) in [(Precision::Int8x16, Some(0.03)), (Precision::Int8x8, None)] {
            let converted = sfp_export::convert_bundle(&dir, precision, Some(&dir.join("calib.safetensors")))
                .unwrap_or_else(|e| panic!("{name} {precision:?}: {e}"));
            let blob = AlignedBytes::new(&converted.blob);
            let model = Model::from_blob(blob.as_bytes()).unwrap();
            let ours = int8_features::<Reference>(&model, &frames);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&int8_features::<Portable>(&model, &frames)), bits(&ours), "{name} {precision:?} portable");
            let default = int8_features::<sfp_core::backend::DefaultKernels>(&model, &frames);
            assert_eq!(bits(&default), bits(&ours), "{name} {precision:?} default backend");
            let rmse = relative_rmse(&ours, &want);
            let signal = signal_rmse(&ours, &want, model.config().encoder.unwrap().features as usize);
            // The rollout through the int8 blob against PyTorch's f32 actions.
            let (_, roll) = g.bytes("roll.frames");
            let (shape, states) = g.floats("roll.obs");
            let (_, noise) = g.floats("roll.noise");
            let (_, actions) = g.floats("roll.action");
            let encoder = model.config().encoder.unwrap();
            let (s, d) = (encoder.state_dim as usize, model.config().action_dim as usize);
            let mut arena = vec![0.0; model.arena_len()];
            let mut policy = Policy::new(&model, &mut arena).unwrap();
            let mut stream = StreamNoise::new(&noise);
            let mut action = vec![0.0; d];
            let mut worst = 0.0f32;
            for k in 0..shape[0] {
                let frame = &roll[k * encoder.frame_len()..][..encoder.frame_len()];
                policy.step_frame(frame, &states[k * s..][..s], &mut stream, &mut action).unwrap();
                for (dim, (&a, &r)) in action.iter().zip(&actions[k * d..][..d]).enumerate() {
                    worst = worst.max((a - r).abs() / model.normalizer().action_range(dim));
                }
            }
            println!(
                "{name} {precision:?}: features rel. RMSE {:.3} % (of the frame-to-frame signal {:.2} %), \
                 rollout max action error {:.3} % of range ({} blob bytes)",
                100.0 * rmse,
                100.0 * signal,
                100.0 * worst,
                converted.blob.len()
            );
            assert!(rmse <= 0.03, "{name} {precision:?}: features relative RMSE {rmse} > 3 %");
            if let Some(bound) = signal_bound {
                assert!(signal <= bound, "{name} {precision:?}: features RMSE {signal} of the signal > {bound}");
            }
            assert!(worst < 0.1, "{name} {precision:?}: rollout action error {worst} of range");
        }
    }
}
