//! Closed-loop evaluation with small random-initialised blobs (host, the in-process device
//! loop, the CLI), the expert, the table, the pictures; and, ignored, one QEMU episode.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use sfp_core::{GaussianNoise, Model, Policy, SamplerKind};
use sfp_eval::blob::{random_task_blob, tiny_config};
use sfp_eval::picture::{strip_picture, window_picture};
use sfp_eval::record::{parse_records, EXTRA_KEYS, KEYS};
use sfp_eval::run::{eval_expert, eval_host, eval_mcu, expected_evaluations, Evaluation, McuSetup};
use sfp_eval::window::window_rows;
use sfp_export::AlignedBytes;
use sfp_harness::Device;
use sfp_tasks::TaskKind;

const WINDOW: u32 = 8;
const CHUNKED: SamplerKind = SamplerKind::Chunked { execute: 3, euler_steps: 6 };
/// Diffusion Policy's sampler: 6 DDIM steps per plan, 3 actions executed.
const DDIM: SamplerKind = SamplerKind::Ddim { execute: 3, steps: 6 };
/// Streaming Diffusion Policy's sampler: 4 actions per call, 2 chunks, 50 evaluations per call.
const STREAMING: SamplerKind = SamplerKind::Streaming { execute: 4, chunks: 2 };

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sfp-eval-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn blob(sampler: SamplerKind) -> AlignedBytes {
    let config = tiny_config(TaskKind::Reach, WINDOW).unwrap();
    AlignedBytes::new(&random_task_blob(TaskKind::Reach, &config, sampler, 7).unwrap())
}

fn host_eval(blob: &AlignedBytes, episodes: usize, seed: u64) -> Evaluation {
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    eval_host(TaskKind::Reach.make().as_mut(), &model, episodes, seed, "random").unwrap()
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sfp-eval"))
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{cmd:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// Mean over episodes of the evaluations the sampler runs in an episode of that length.
fn expected_evals_per_action(e: &Evaluation, sampler: SamplerKind) -> f64 {
    let ratios: Vec<f64> = e
        .summary
        .per_episode
        .iter()
        .map(|ep| expected_evaluations(sampler, WINDOW, ep.steps as u64) as f64 / ep.steps as f64)
        .collect();
    ratios.iter().sum::<f64>() / ratios.len() as f64
}

#[test]
fn host_record_has_every_key_and_counts_evaluations_per_sampler() {
    for sampler in [SamplerKind::Shifted, CHUNKED, DDIM, STREAMING] {
        let e = host_eval(&blob(sampler), 4, 11);
        let json = e.record.to_json();
        let mut keys: Vec<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        let mut expected: Vec<&str> = KEYS.iter().chain(&EXTRA_KEYS).copied().collect();
        expected.sort_unstable();
        assert_eq!(keys, expected);
        assert_eq!(json["task"], "reach");
        assert_eq!(json["target"], "host");
        assert_eq!(json["episodes"], 4);
        assert!(json["mcu_instructions_per_action"].is_null());
        assert!(json["host_us_per_action"].as_f64().unwrap() > 0.0);
        let rate = json["success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate));
        let ci = json["ci95"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() <= rate && rate <= ci[1].as_f64().unwrap());

        assert!(e.summary.per_episode.iter().any(|ep| ep.steps > 3), "episodes too short to tell the samplers apart");
        // Counted from Policy::evaluations_next_step: exactly the sampler's cost per episode.
        for (ep, cost) in e.summary.per_episode.iter().zip(&e.costs) {
            assert_eq!(cost.actions, ep.steps as u64);
            assert_eq!(cost.evaluations, expected_evaluations(sampler, WINDOW, cost.actions), "{sampler:?}");
        }
        let evals = e.record.evals_per_action.unwrap();
        assert!((evals - expected_evals_per_action(&e, sampler)).abs() < 1e-12);
        match sampler {
            // 1 + (W − 1)/T per episode.
            SamplerKind::Shifted => assert!(evals > 1.0 && evals <= WINDOW as f64, "{evals}"),
            // K / execute = 2, more when the last chunk is cut short.
            SamplerKind::Chunked { .. } | SamplerKind::Ddim { .. } => {
                assert!((2.0..=6.0).contains(&evals), "{evals}")
            }
            // 50 per call of 4 actions: 12.5, more when the last call is cut short.
            SamplerKind::Streaming { .. } => assert!((12.5..=50.0).contains(&evals), "{evals}"),
        }
    }
}

#[test]
fn same_seed_same_results_and_other_seeds_differ() {
    let b = blob(SamplerKind::Shifted);
    let (a, again, other) = (host_eval(&b, 3, 5), host_eval(&b, 3, 5), host_eval(&b, 3, 6));
    assert_eq!(a.summary.per_episode, again.summary.per_episode);
    let strip = |e: &Evaluation| sfp_eval::Record { host_us_per_action: None, ..e.record.clone() };
    assert_eq!(strip(&a), strip(&again));
    assert_ne!(a.summary.per_episode, other.summary.per_episode);
}

#[test]
fn the_device_loop_runs_the_same_episodes_as_the_host() {
    let dir = temp_dir("in-process");
    for sampler in [SamplerKind::Shifted, CHUNKED, DDIM, STREAMING] {
        let b = blob(sampler);
        let path = dir.join("reach.sfp");
        std::fs::write(&path, b.as_bytes()).unwrap();
        let host = host_eval(&b, 5, 21);
        for jobs in [1, 2, 3] {
            let setup = McuSetup { device: Device::InProcess, timeout: Duration::from_secs(5), jobs };
            let mcu = eval_mcu(TaskKind::Reach, &path, b.as_bytes(), &setup, (5, 21), "random").unwrap();
            // Same noise (Reset{seed} reseeds the same GaussianNoise), same f32 arithmetic; the
            // seeds split across devices come back in order.
            assert_eq!(mcu.summary.per_episode, host.summary.per_episode, "{sampler:?} jobs {jobs}");
            assert_eq!(mcu.costs.len(), 5);
            assert_eq!(mcu.record.evals_per_action, host.record.evals_per_action);
            assert_eq!(mcu.record.success_rate, host.record.success_rate);
            assert_eq!(mcu.record.target, "mcu-in-process");
            assert_eq!(mcu.record.host_us_per_action, None);
            assert_eq!(mcu.record.mcu_instructions_per_action, None, "the in-process loop measures nothing");
            assert_eq!(mcu.record.mcu_peak_instructions_per_step, None);
            // The record says where and in which precision it ran (the host record: no board).
            assert_eq!(mcu.record.board.as_deref(), Some("in-process"));
            assert_eq!(mcu.record.precision.as_deref(), Some("f32"));
            assert_eq!((host.record.board.as_deref(), host.record.precision.as_deref()), (None, Some("f32")));
        }
    }
    let setup = McuSetup { device: Device::InProcess, timeout: Duration::from_secs(5), jobs: 0 };
    let b = blob(SamplerKind::Shifted);
    let err = eval_mcu(TaskKind::Reach, &dir.join("reach.sfp"), b.as_bytes(), &setup, (2, 0), "x").unwrap_err();
    assert!(err.to_string().contains("--jobs"), "{err}");
}

#[test]
fn the_expert_solves_reach() {
    let e = eval_expert(TaskKind::Reach, 10, 0).unwrap();
    assert!(e.record.success_rate >= 0.9, "{}", e.summary);
    assert_eq!(e.record.policy, "expert");
    assert_eq!(e.record.evals_per_action, None);
}

#[test]
fn window_rows_start_at_the_executed_action() {
    for sampler in [SamplerKind::Shifted, CHUNKED, DDIM, STREAMING] {
        let b = blob(sampler);
        let model = Model::from_blob(b.as_bytes()).unwrap();
        let mut arena = vec![0.0f32; model.arena_len()];
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        for episode in 0..2u64 {
            policy.reset();
            let mut noise = GaussianNoise::new(episode);
            let mut task = TaskKind::Reach.make();
            let mut obs = task.reset(episode);
            for step in 0..20 {
                let mut a = [0.0f32; 2];
                policy.step(&obs, &mut noise, &mut a).unwrap();
                let rows = window_rows(&policy, &model);
                // The row executed now is the first row drawn.
                assert_eq!(rows[0], a.to_vec());
                let expected_rows = match sampler {
                    SamplerKind::Shifted => WINDOW as usize,
                    SamplerKind::Chunked { execute, .. }
                    | SamplerKind::Ddim { execute, .. }
                    | SamplerKind::Streaming { execute, .. } => WINDOW as usize - step % execute as usize,
                };
                assert_eq!(rows.len(), expected_rows);
                if task.done() {
                    break;
                }
                obs = task.step(&a).unwrap().observation;
            }
        }
    }
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.len() > 1000, "{} is {} bytes", path.display(), bytes.len());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn pictures_are_written() {
    let dir = temp_dir("pictures");
    for sampler in [SamplerKind::Shifted, CHUNKED, DDIM, STREAMING] {
        let b = blob(sampler);
        let model = Model::from_blob(b.as_bytes()).unwrap();
        let out = dir.join(format!("window-{}.png", sampler.to_code().0));
        let info = window_picture(TaskKind::Reach, &model, 2, None, 4, 300, &out).unwrap();
        assert!(!info.drawn_steps.is_empty() && info.drawn_steps.len() <= 4);
        assert_png(&out);
    }
    let b = blob(SamplerKind::Shifted);
    let model = Model::from_blob(b.as_bytes()).unwrap();
    let out = dir.join("strip-policy.png");
    let info = strip_picture(TaskKind::Reach, Some(&model), 2, 4, 120, &out).unwrap();
    assert_eq!(info.frame_steps[0], 0);
    assert_eq!(*info.frame_steps.last().unwrap(), info.episode_steps);
    assert_png(&out);
    let out = dir.join("strip-expert.png");
    let info = strip_picture(TaskKind::Reach, None, 2, 6, 120, &out).unwrap();
    assert!(info.success && info.frame_steps.len() == 6);
    assert_png(&out);
    assert!(strip_picture(TaskKind::Reach, None, 2, 3, 120, &out).is_err(), "a strip has 4 to 6 frames");
}

#[test]
fn cli_run_json_table_and_pictures() {
    let dir = temp_dir("cli");
    let blob = dir.join("reach-random.sfp");
    let json = dir.join("results.json");
    let _ = std::fs::remove_file(&json);
    run_ok(bin().args(["random-blob", "--task", "reach", "--tiny", "-o"]).arg(&blob));
    let row = run_ok(
        bin().args(["run", "--task", "reach", "-n", "2", "--seed", "4", "--blob"]).arg(&blob).arg("--json").arg(&json),
    );
    assert!(row.contains("| reach | reach-random | host | 2 |"), "{row}");
    run_ok(bin().args(["run", "--task", "reach", "--policy", "expert", "-n", "3", "--json"]).arg(&json));
    // Rerunning a (task, label, target) replaces its record.
    let args = [
        "run",
        "--task",
        "reach",
        "-n",
        "2",
        "--seed",
        "4",
        "--label",
        "random",
        "--target",
        "mcu",
        "--device",
        "in-process",
    ];
    run_ok(bin().args(args).arg("--blob").arg(&blob).arg("--json").arg(&json));
    run_ok(bin().args(args).arg("--blob").arg(&blob).arg("--json").arg(&json));
    let records = parse_records(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let keys: Vec<_> = records.iter().map(|r| (r.policy.as_str(), r.target.as_str())).collect();
    assert_eq!(keys, [("reach-random", "host"), ("expert", "host"), ("random", "mcu-in-process")]);
    assert_eq!(records[0].success_rate, records[2].success_rate);
    assert_eq!(records[0].mean_score, records[2].mean_score);

    let table = dir.join("table.md");
    let printed = run_ok(bin().arg("table").arg(&json).arg(&json).arg("-o").arg(&table));
    assert_eq!(printed, std::fs::read_to_string(&table).unwrap());
    let lines: Vec<&str> = printed.lines().collect();
    assert_eq!(lines.len(), 2 + 6, "{printed}");
    assert!(lines[0].starts_with("| task | policy | target |") && lines[0].contains("MCU instructions/action"));
    assert!(lines[3].starts_with("| reach | expert | host | 3 | 1.000 ["), "{}", lines[3]);

    let png = dir.join("window.png");
    run_ok(
        bin()
            .args(["picture", "window", "--task", "reach", "--seed", "1", "--steps", "0,2", "--blob"])
            .arg(&blob)
            .arg("-o")
            .arg(&png),
    );
    assert_png(&png);
    let png = dir.join("strip.png");
    run_ok(bin().args(["picture", "strip", "--task", "reach", "--policy", "expert", "--seed", "1", "-o"]).arg(&png));
    assert_png(&png);

    // Mistakes are refused with a message and exit status 2, not a panic.
    let out = bin().args(["run", "--task", "pusht", "--blob"]).arg(&blob).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("observation values"));
    let out = bin().args(["run", "--task", "reach", "--policy", "expert", "--target", "mcu"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}

/// One reach episode through the firmware in QEMU. Needs `qemu-system-arm` and the firmware
/// ELF built (`firmware-sim/run-golden` or `sfp-eval/ci-smoke.sh` builds it; `$SFP_FIRMWARE`
/// overrides the path), so it is ignored by default; `sfp-eval/ci-smoke.sh` runs the same
/// check from the command line for CI.
#[test]
#[ignore = "needs qemu-system-arm and the firmware ELF; run sfp-eval/ci-smoke.sh"]
fn one_qemu_episode_matches_the_host() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let firmware = std::env::var_os("SFP_FIRMWARE")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("firmware-sim/target/mps2-an386/thumbv7em-none-eabihf/release/mps2-an386"));
    let qemu = std::env::var_os("SFP_QEMU").map_or_else(|| PathBuf::from("qemu-system-arm"), PathBuf::from);
    let dir = temp_dir("qemu");
    let b = blob(SamplerKind::Shifted);
    let path = dir.join("reach.sfp");
    std::fs::write(&path, b.as_bytes()).unwrap();
    let setup = McuSetup { device: Device::Qemu { qemu, firmware }, timeout: Duration::from_secs(120), jobs: 2 };
    let mcu = eval_mcu(TaskKind::Reach, &path, b.as_bytes(), &setup, (2, 0), "random").unwrap();
    let host = host_eval(&b, 2, 0);
    assert_eq!(mcu.summary.per_episode, host.summary.per_episode);
    assert_eq!(mcu.record.target, "mcu");
    let mean = mcu.record.mcu_instructions_per_action.unwrap();
    // The warm-up step holds W evaluations; every later step one.
    assert!(mcu.record.mcu_peak_instructions_per_step.unwrap() < mean, "{:?}", mcu.record);
    assert_eq!(mcu.record.evals_per_action, host.record.evals_per_action);
}
