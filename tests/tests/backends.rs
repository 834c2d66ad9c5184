//! Every kernel backend runs the whole network of every fixture, in every format, to the same
//! outputs as the scalar reference backend: equal f32 values (the fast f32 kernels add the
//! same products in the same order) and bit-equal results for the integer formats.

use sfp_core::backend::{CortexMDsp, CortexMHelium, Kernels, Portable, Reference};
use sfp_core::blob::Precision;
use sfp_core::exec::{NoObserver, Time};
use sfp_core::window::RingView;
use sfp_core::Model;
use sfp_export::quantize::{quantize_bundle, Calibration};
use sfp_export::{AlignedBytes, Bundle};
use sfp_tests::fixture_dirs;

/// `net.velocity` of every schedule-vector item of `net`, evaluated with backend `K`.
fn velocities<K: Kernels>(model: &Model<'_>, net: &sfp_export::golden::NetInputs) -> Vec<f32> {
    velocities_by(model, net, |sample, time, gc, scratch, velocity| {
        model.evaluate_with::<K>(sample, time, gc, scratch, velocity, &mut NoObserver)
    })
}

/// `velocities` through [`Model::evaluate`] (the model picks its backend).
fn evaluated(model: &Model<'_>, net: &sfp_export::golden::NetInputs) -> Vec<f32> {
    velocities_by(model, net, |sample, time, gc, scratch, velocity| {
        model.evaluate(sample, time.vector, time.index, gc, scratch, velocity)
    })
}

/// `net.velocity` of every schedule-vector item of `net`, each evaluation by `evaluate`.
fn velocities_by(
    model: &Model<'_>,
    net: &sfp_export::golden::NetInputs,
    evaluate: impl Fn(RingView<'_>, Time<'_>, &[f32], &mut [f32], &mut [f32]) -> Result<(), sfp_core::Error>,
) -> Vec<f32> {
    let cfg = model.config();
    let (wd, w, hc) = (cfg.window_len(), cfg.window as usize, cfg.global_cond_dim() as usize);
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut out = Vec::new();
    let mut velocity = vec![0.0; wd];
    for i in 0..net.batch {
        let t = &net.timestep[i * w..(i + 1) * w];
        let Ok(index) = model.schedule_index(t) else { continue };
        let sample = RingView::contiguous(&net.sample[i * wd..(i + 1) * wd], cfg.action_dim as usize);
        let gc = &net.global_cond[i * hc..(i + 1) * hc];
        let time = Time::new(t, Some(index));
        evaluate(sample, time, gc, &mut scratch, &mut velocity).unwrap();
        out.extend_from_slice(&velocity);
    }
    out
}

#[test]
fn every_backend_computes_what_the_reference_computes() {
    for dir in fixture_dirs() {
        let bundle = Bundle::load(&dir).unwrap();
        let f32_model_blob = bundle.f32_blob().unwrap();
        let f32_model = f32_model_blob.model().unwrap();
        let calib = Calibration::from_file(&f32_model, &dir.join("calib.safetensors")).unwrap();
        let io = sfp_export::read_file(&dir.join("io.safetensors")).unwrap();
        let golden = sfp_export::GoldenFile::parse(&io, &bundle.config).unwrap();
        let net = golden.net.as_ref().unwrap();
        let mut blobs = vec![(Precision::F32, sfp_export::convert_f32(&bundle).unwrap())];
        for precision in [Precision::Int8x16, Precision::Int8x8] {
            blobs.push((precision, quantize_bundle(&bundle, &calib, precision).unwrap()));
        }
        for (precision, blob) in blobs {
            let blob = AlignedBytes::new(&blob);
            let model = Model::from_blob(blob.as_bytes()).unwrap();
            let reference = velocities::<Reference>(&model, net);
            assert!(!reference.is_empty(), "{}: no schedule-vector items", dir.display());
            assert!(reference.iter().all(|v| v.is_finite()));
            // `==` on f32: the fast kernels may give +0.0 where the reference has -0.0. On the
            // host the DSP backend runs its portable twin (the firmware golden runs check the
            // assembly).
            let backends = [
                ("portable", velocities::<Portable>(&model, net)),
                ("cortex-m-dsp", velocities::<CortexMDsp>(&model, net)),
                ("cortex-m-helium", velocities::<CortexMHelium>(&model, net)),
                // AVX2 where this CPU has it, else the portable kernels again.
                #[cfg(target_arch = "x86_64")]
                ("x86-avx2", velocities::<sfp_core::backend::X86Avx2>(&model, net)),
            ];
            for (name, got) in backends {
                assert!(reference == got, "{} {}: the {name} backend differs", dir.display(), precision.name());
            }
            // The same model repacked for the host's fastest kernels (Blocked8 weights on
            // x86-64): bit-identical too, through `evaluate`'s own choice of backend and
            // through the packed backend named.
            let mut words = vec![0.0; model.packed_words()];
            let packed = model.packed(&mut words).unwrap();
            let got = velocities::<sfp_core::backend::PackedKernels>(&packed, net);
            assert!(reference == got, "{} {}: the packed model differs", dir.display(), precision.name());
            assert!(
                reference == evaluated(&packed, net),
                "{} {}: packed `evaluate` differs",
                dir.display(),
                precision.name()
            );
        }
    }
}

/// A packed f32 model refuses the plain kernels by name, and a plain one the packed kernels
/// (on a target whose packed kernels read another layout).
#[test]
fn a_model_runs_only_on_kernels_of_its_weight_layout() {
    use sfp_core::backend::{PackedKernels, WeightLayout};
    let dir = &fixture_dirs()[0];
    let bundle = Bundle::load(dir).unwrap();
    let blob = AlignedBytes::new(&sfp_export::convert_f32(&bundle).unwrap());
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    let mut words = vec![0.0; model.packed_words()];
    let packed = model.packed(&mut words).unwrap();
    assert_eq!(model.weight_layout(), WeightLayout::Torch);
    assert_eq!(packed.weight_layout(), PackedKernels::WEIGHT_LAYOUT);
    let cfg = model.config();
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut velocity = vec![0.0; cfg.window_len()];
    let sample_values = vec![0.1; cfg.window_len()];
    let d = cfg.action_dim as usize;
    let t = vec![0.5; cfg.window as usize];
    let gc = vec![0.0; cfg.global_cond_dim() as usize];
    let time = Time::new(&t, None);
    let run = |m: &Model<'_>, plain: bool, scratch: &mut [f32], velocity: &mut [f32]| {
        if plain {
            m.evaluate_with::<Reference>(
                RingView::contiguous(&sample_values, d),
                time,
                &gc,
                scratch,
                velocity,
                &mut NoObserver,
            )
        } else {
            let sample = RingView::contiguous(&sample_values, d);
            m.evaluate_with::<PackedKernels>(sample, time, &gc, scratch, velocity, &mut NoObserver)
        }
    };
    run(&model, true, &mut scratch, &mut velocity).unwrap();
    if PackedKernels::WEIGHT_LAYOUT != WeightLayout::Torch {
        let err = run(&packed, true, &mut scratch, &mut velocity).unwrap_err();
        assert_eq!(err, sfp_core::Error::WeightLayout { model: WeightLayout::Blocked8, kernels: WeightLayout::Torch });
        assert!(err.to_string().contains("Blocked8"));
        let err = run(&model, false, &mut scratch, &mut velocity).unwrap_err();
        assert_eq!(err, sfp_core::Error::WeightLayout { model: WeightLayout::Torch, kernels: WeightLayout::Blocked8 });
    }
    run(&packed, false, &mut scratch, &mut velocity).unwrap();
    // Too little memory for the copy is an error, not a panic.
    let mut short = vec![0.0; model.packed_words() - 1];
    assert!(matches!(model.packed(&mut short), Err(sfp_core::Error::ArenaTooSmall { .. })));
}

/// An evaluation marked as a repeat of the one before ([`Time::repeated`], as the policy's
/// steady state runs) gives, bit for bit, what a fresh evaluation on clean scratch gives:
/// with another sample and observation, for every fixture, f32 and int8x16, plain and packed.
#[test]
fn a_repeated_time_row_evaluates_as_a_fresh_one() {
    use sfp_core::backend::{DefaultKernels, PackedKernels};
    for dir in fixture_dirs() {
        let bundle = Bundle::load(&dir).unwrap();
        let f32_blob = bundle.f32_blob().unwrap();
        let calib = Calibration::from_file(&f32_blob.model().unwrap(), &dir.join("calib.safetensors")).unwrap();
        let io = sfp_export::read_file(&dir.join("io.safetensors")).unwrap();
        let golden = sfp_export::GoldenFile::parse(&io, &bundle.config).unwrap();
        let net = golden.net.as_ref().unwrap();
        let blobs =
            [sfp_export::convert_f32(&bundle).unwrap(), quantize_bundle(&bundle, &calib, Precision::Int8x16).unwrap()];
        for blob in blobs {
            let blob = AlignedBytes::new(&blob);
            let plain = Model::from_blob(blob.as_bytes()).unwrap();
            repeats_evaluate_as_fresh::<DefaultKernels>(&plain, net, &dir);
            let mut words = vec![0.0; plain.packed_words()];
            repeats_evaluate_as_fresh::<PackedKernels>(&plain.packed(&mut words).unwrap(), net, &dir);
        }
    }
}

/// Each pair of consecutive schedule-vector items `a`, `b` of `net`: `b`'s sample and
/// observation at `a`'s time, evaluated as a repeat after `a`, and fresh.
fn repeats_evaluate_as_fresh<K: Kernels>(
    model: &Model<'_>,
    net: &sfp_export::golden::NetInputs,
    dir: &std::path::Path,
) {
    let cfg = model.config();
    let (wd, w, hc) = (cfg.window_len(), cfg.window as usize, cfg.global_cond_dim() as usize);
    let item = |i: usize| {
        let sample = RingView::contiguous(&net.sample[i * wd..(i + 1) * wd], cfg.action_dim as usize);
        (sample, &net.timestep[i * w..(i + 1) * w], &net.global_cond[i * hc..(i + 1) * hc])
    };
    let scheduled: Vec<usize> = (0..net.batch).filter(|&i| model.schedule_index(item(i).1).is_ok()).collect();
    assert!(scheduled.len() >= 2, "{}: too few schedule-vector items", dir.display());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (&a, &b) in scheduled.iter().zip(scheduled.iter().skip(1)) {
        let ((sample_a, t, gc_a), (sample_b, _, gc_b)) = (item(a), item(b));
        let time = Time::new(t, Some(model.schedule_index(t).unwrap()));
        let run = |sample, time, gc, scratch: &mut [f32]| {
            let mut velocity = vec![0.0; wd];
            model.evaluate_with::<K>(sample, time, gc, scratch, &mut velocity, &mut NoObserver).unwrap();
            velocity
        };
        let mut scratch = vec![0.0; model.scratch_len()];
        let first = run(sample_a, time, gc_a, &mut scratch);
        let repeated = run(sample_b, time.repeated(), gc_b, &mut scratch);
        let fresh = run(sample_b, time, gc_b, &mut vec![0.0; model.scratch_len()]);
        assert_ne!(bits(&first), bits(&fresh), "{}: items {a} and {b} give the same velocity", dir.display());
        assert_eq!(bits(&repeated), bits(&fresh), "{}: items {a}, {b}", dir.display());
    }
}
