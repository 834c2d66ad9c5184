//! The bundled policies (`policies/*`, `policies/window-ablation/*`): each loads, fits its task
//! (an arm task's bundle: the arm's 7-d action; its observation is checked by Python's tests),
//! carries the sampler its name says, exports to f32 and int8 (calibrated on its own
//! `calib.safetensors`), and the int8 blob's first action of the first results episode stays
//! close to the f32 one.

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use sfp_core::{GaussianNoise, Model, Policy, SamplerKind};
use sfp_eval::blob::check_shapes;
use sfp_export::quantize::{quantize_bundle, Calibration};
use sfp_export::{convert_f32, AlignedBytes, Bundle};
use sfp_tasks::TaskKind;

/// Every bundle under `policies/`: its directories with a `config.json`, and those one level
/// down in a group directory (`policies/window-ablation/`).
fn bundled() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../policies");
    let subdirs = |dir: &Path| -> Vec<PathBuf> {
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_dir()).collect()
    };
    let mut dirs = Vec::new();
    for dir in subdirs(&root) {
        if dir.join("config.json").is_file() {
            dirs.push(dir);
        } else {
            dirs.extend(subdirs(&dir).into_iter().filter(|d| d.join("config.json").is_file()));
        }
    }
    dirs.sort();
    dirs
}

fn int8_blob(bundle: &Bundle, dir: &Path) -> Vec<u8> {
    if bundle.config.encoder.is_some() {
        // A camera policy calibrates on its frames, along its own sampler path (`convert --calib`).
        let calib = dir.join("calib.safetensors");
        return sfp_export::convert_bundle(dir, sfp_core::blob::Precision::Int8x16, Some(&calib)).unwrap().blob;
    }
    let blob_bytes = bundle.f32_blob().unwrap();
    let model = blob_bytes.model().unwrap();
    let calibration = Calibration::from_file(&model, &dir.join("calib.safetensors")).unwrap();
    quantize_bundle(bundle, &calibration, sfp_core::blob::Precision::Int8x16).unwrap()
}

/// The arm tasks (robosuite, `training/sfp_train/arm`): simulated in Python, not by sfp-tasks.
const ARM_TASKS: [&str; 4] = ["lift", "stack", "square", "pickplacecan"];

/// What a bundle's `TASK` names: an sfp-tasks task, or an arm task (whose first observation
/// here is the middle of its demonstrations: normalised 0, unnormalised by the model).
#[derive(Clone, Copy)]
enum Task {
    Sim(TaskKind),
    Arm,
}

impl Task {
    fn start(self, model: &Model<'_>, seed: u64) -> Vec<f32> {
        match self {
            Task::Sim(kind) => kind.make().reset(seed),
            Task::Arm => {
                let zero = vec![0.0; model.config().obs_dim as usize];
                let mut obs = zero.clone();
                model.normalizer().unnormalize_obs(&zero, &mut obs);
                obs
            }
        }
    }

    /// Each action dimension's range: the task's, or the arm controller's [-1, 1].
    fn action_bounds(self, action_dim: usize) -> (Vec<f32>, Vec<f32>) {
        match self {
            Task::Sim(kind) => kind.make().action_bounds(),
            Task::Arm => (vec![-1.0; action_dim], vec![1.0; action_dim]),
        }
    }
}

/// The first action from `seed`'s start (the warm-up included; a camera task's first frame).
fn first_action(model: &Model<'_>, task: Task, seed: u64) -> Vec<f32> {
    let mut arena = vec![0.0f32; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena).unwrap();
    let mut action = vec![0.0; model.config().action_dim as usize];
    let mut noise = GaussianNoise::new(seed);
    match task {
        Task::Sim(kind) if kind.make().camera().is_some() => {
            let mut sim = kind.make();
            let obs = sim.reset(seed);
            policy.step_frame(&sim.frame().unwrap().pixels, &obs, &mut noise, &mut action).unwrap();
        }
        _ => policy.step(&task.start(model, seed), &mut noise, &mut action).unwrap(),
    }
    action
}

#[test]
fn every_bundled_policy_exports_and_its_int8_blob_follows_the_f32_one() {
    let dirs = bundled();
    assert!(dirs.iter().any(|d| d.ends_with("default")), "{dirs:?}");
    assert!(dirs.iter().any(|d| d.ends_with("window-ablation/pusht-w32")), "{dirs:?}");
    for dir in dirs {
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let task = std::fs::read_to_string(dir.join("TASK")).unwrap();
        let task = match TaskKind::from_str(task.trim(), true) {
            Ok(kind) => Task::Sim(kind),
            Err(_) if ARM_TASKS.contains(&task.trim()) => Task::Arm,
            Err(e) => panic!("{name}: TASK: {e}"),
        };
        let bundle = Bundle::load(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let f32_bytes = AlignedBytes::new(&convert_f32(&bundle).unwrap());
        let int8_bytes = AlignedBytes::new(&int8_blob(&bundle, &dir));
        let (f32_model, int8_model) =
            (Model::from_blob(f32_bytes.as_bytes()).unwrap(), Model::from_blob(int8_bytes.as_bytes()).unwrap());
        if let Task::Sim(kind) = task {
            check_shapes(&f32_model, kind).unwrap();
        } else {
            assert_eq!(f32_model.config().action_dim, 7, "{name}: the arm's OSC_POSE + gripper action");
        }
        // The name's suffix says the method: -chunked (FMP), -dp (DDIM), -sdp (streaming), else SFP.
        let suffix = name.rsplit('-').next().unwrap_or_default();
        let expected = match suffix {
            "chunked" => "chunked",
            "dp" => "ddim",
            "sdp" => "streaming",
            _ => "shifted",
        };
        let sampler = match f32_model.sampler() {
            SamplerKind::Shifted => "shifted",
            SamplerKind::Chunked { .. } => "chunked",
            SamplerKind::Ddim { .. } => "ddim",
            SamplerKind::Streaming { .. } => "streaming",
        };
        assert_eq!(sampler, expected, "{name}: sampler {:?}", f32_model.sampler());
        assert_eq!(int8_model.sampler(), f32_model.sampler(), "{name}");
        // Every bundled policy's int8 blob runs on every board, W = 32 included (the arena is
        // the RAM each board's memory.x leaves; `sfp-export inspect` prints the same verdict),
        // a camera policy on every board built with camera support (not netduinoplus2).
        let summary = sfp_export::BlobSummary::new(int8_bytes.as_bytes()).unwrap();
        let camera = f32_model.config().encoder.is_some();
        for board in &sfp_export::boards::BOARDS {
            match sfp_export::boards::verdict(board, &summary) {
                Err(why) if camera && !board.runs_camera => assert!(why.contains("camera"), "{name}: {why}"),
                Err(why) => panic!("{name} int8x16 does not fit {}: {why}", board.name),
                Ok(()) => assert!(!camera || board.runs_camera, "{name} on {}", board.name),
            }
        }

        let (lo, hi) = task.action_bounds(f32_model.config().action_dim as usize);
        let (a, q) = (first_action(&f32_model, task, 1000), first_action(&int8_model, task, 1000));
        for (i, ((a, q), (lo, hi))) in a.iter().zip(&q).zip(lo.iter().zip(&hi)).enumerate() {
            let rel = (a - q).abs() / (hi - lo);
            assert!(rel <= 0.02, "{name}: action[{i}] f32 {a} int8 {q}: {:.2} % of the range", 100.0 * rel);
        }
    }
}
