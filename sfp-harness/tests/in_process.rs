//! The device loop, driven in-process over the byte protocol exactly as the firmware is over
//! its UART, reproduces the host library's rollout bit for bit on every fixture.

use std::path::PathBuf;
use std::time::Duration;

use sfp_core::Model;
use sfp_export::golden::eval_rollout;
use sfp_export::{convert_f32, AlignedBytes, Bundle, GoldenFile};
use sfp_harness::in_process::InProcess;
use sfp_harness::{drive_rollout, golden_run, Client, Device, GoldenOptions};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures").join(name)
}

fn blob_of(name: &str) -> AlignedBytes {
    AlignedBytes::new(&convert_f32(&Bundle::load(&fixture(name)).unwrap()).unwrap())
}

#[test]
fn in_process_device_matches_the_library_rollout_bit_for_bit() {
    for name in ["small_w8_k5", "deep_h1", "single_level_w5_k7", "default"] {
        let blob = blob_of(name);
        let model = Model::from_blob(blob.as_bytes()).unwrap();
        let io = std::fs::read(fixture(name).join("io.safetensors")).unwrap();
        let file = GoldenFile::parse(&io, model.config()).unwrap();
        let roll = file.roll.as_ref().unwrap();
        let host = eval_rollout(&model, roll).unwrap();

        let loaded = sfp_link::load(blob.as_bytes(), model.arena_len());
        let mut arena = vec![0.0f32; model.arena_len()];
        let transport = InProcess::new(loaded.as_ref().map_err(|f| *f), &mut arena);
        let mut client = Client::new(transport, Duration::from_secs(5)).unwrap();
        let rollout = drive_rollout(&mut client, model.config(), roll).unwrap();

        assert_eq!(rollout.steps.len(), roll.steps);
        assert_eq!(rollout.steps[0].evaluations, model.config().window, "{name}: warm-up runs W evaluations");
        assert!(rollout.steps[1..].iter().all(|s| s.evaluations == 1));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&rollout.actions()), bits(&host), "{name}");
        assert_eq!(rollout.stats.steps as usize, roll.steps);
    }
}

#[test]
fn golden_run_in_process_writes_the_eval_format_and_a_passing_report() {
    let dir = std::env::temp_dir().join(format!("sfp-harness-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let blob_path = dir.join("small.sfp");
    std::fs::write(&blob_path, blob_of("small_w8_k5").as_bytes()).unwrap();
    let options = GoldenOptions {
        blob: blob_path,
        io: fixture("small_w8_k5").join("io.safetensors"),
        device: Device::InProcess,
        timeout: Duration::from_secs(5),
    };
    let run = golden_run(&options).unwrap();
    assert!(run.vs_host.passes);
    assert_eq!(run.vs_host.max_abs_diff, 0.0);
    // Against PyTorch's float32 reference: within the fixture's float noise.
    assert!(run.vs_reference.unwrap().max_abs_diff < 1e-5);
    let report = &run.report.0;
    assert_eq!(report["max_abs_diff_vs_host"], 0.0);
    assert_eq!(report["macs_per_step"], 267_520);
    assert!(report["instructions_per_step"].is_null(), "the in-process loop measures no instructions");

    // The output file is what `sfp-export eval` writes for the same inputs.
    let blob = AlignedBytes::read(&options.blob).unwrap();
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    let file = GoldenFile::parse(&std::fs::read(&options.io).unwrap(), model.config()).unwrap();
    let only_roll = GoldenFile { net: None, net_velocity: None, ..file };
    let expected = sfp_export::eval_golden(&model, &only_roll).unwrap().to_safetensors(model.config()).unwrap();
    assert_eq!(run.output_file().unwrap(), expected);
    std::fs::remove_dir_all(&dir).ok();
}

/// `Client::send_frame` over the in-process device: a 96 x 96 RGB888 camera image (27 648
/// bytes, 27 chunks) and a gray one for the step due, held as sent, the episode's actions
/// those of a device that never saw a frame (the policy does not read frames yet), and a frame
/// beyond the frame buffer refused naming its room.
#[test]
fn frames_sent_over_the_in_process_link_are_held_and_leave_the_actions_alone() {
    use sfp_harness::device::IN_PROCESS_FRAME_BYTES;
    use sfp_link::camera::FrameShape;
    use sfp_link::protocol::PixelFormat;

    let blob = blob_of("small_w8_k5");
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    let obs = sfp_harness::link_check::good_observation(&model);
    let run = |frames: bool| {
        let path = std::path::Path::new("unused.sfp");
        sfp_harness::with_device(&Device::InProcess, path, blob.as_bytes(), Duration::from_secs(5), |client| {
            let info = client.reset(7)?;
            assert_eq!(info.frame_capacity_bytes as usize, IN_PROCESS_FRAME_BYTES);
            let mut actions = Vec::new();
            for k in 0..4u32 {
                if frames {
                    let rgb = FrameShape { width: 96, height: 96, format: PixelFormat::Rgb888 };
                    let pixels: Vec<u8> = (0..rgb.bytes() as u32).map(|i| (i * 7 + k) as u8).collect();
                    let held = client.send_frame(0, k, rgb, &pixels)?;
                    assert_eq!((held.camera, held.k, held.bytes), (0, k, 27_648));
                    let gray = FrameShape { width: 96, height: 96, format: PixelFormat::Gray8 };
                    client.send_frame_in_chunks(1, k, gray, &vec![k as u8; 9216], 500)?;
                }
                actions.push(client.observe(k, &obs)?.action);
            }
            if frames {
                let big = FrameShape { width: 1024, height: 1024, format: PixelFormat::Rgb888 };
                let e = client.send_frame(2, 4, big, &vec![0; big.bytes() as usize]).unwrap_err();
                let room = IN_PROCESS_FRAME_BYTES - 27_648 - 9216;
                assert!(format!("{e:#}").contains(&format!("has {room} bytes for it")), "{e:#}");
            }
            Ok(actions)
        })
        .unwrap()
        .0
    };
    assert_eq!(run(true), run(false));
}
