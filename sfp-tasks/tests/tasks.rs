//! Integration tests: determinism, coverage, physics sanity, experts, demo files, evaluation.

use sfp_tasks::demos::Demos;
use sfp_tasks::geom::{t_coverage, Pose};
use sfp_tasks::pushbox::{PushBox, PushBoxExpert};
use sfp_tasks::pusht::{PushT, PushTExpert, GOAL};
use sfp_tasks::reach::{Reach, ReachExpert, Side};
use sfp_tasks::rng::Rng;
use sfp_tasks::{
    evaluate, evaluate_fn, run_expert_episode, ClosedLoopPolicy, EvalError, Expert, Task, TaskError, TaskKind,
};

fn bits(v: &[Vec<f32>]) -> Vec<Vec<u32>> {
    v.iter().map(|r| r.iter().map(|x| x.to_bits()).collect()).collect()
}

/// Rolls out seeded pseudo-random actions; returns every observation.
fn random_rollout(task: &mut dyn Task, seed: u64, steps: usize) -> Vec<Vec<f32>> {
    let mut rng = Rng::new(seed, 99);
    let (lo, hi) = task.action_bounds();
    let mut out = vec![task.reset(seed)];
    for _ in 0..steps {
        if task.done() {
            break;
        }
        let a: Vec<f32> = lo.iter().zip(&hi).map(|(&l, &h)| rng.range(l as f64, h as f64) as f32).collect();
        out.push(task.step(&a).unwrap().observation);
    }
    out
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    for kind in [TaskKind::Reach, TaskKind::Pusht, TaskKind::Pushbox] {
        let a = random_rollout(kind.make().as_mut(), 17, 40);
        let b = random_rollout(kind.make().as_mut(), 17, 40);
        assert_eq!(bits(&a), bits(&b), "{kind:?}");
        // Reusing one task object gives the same episode as a fresh one.
        let mut task = kind.make();
        random_rollout(task.as_mut(), 3, 10);
        assert_eq!(bits(&random_rollout(task.as_mut(), 17, 40)), bits(&a), "{kind:?} after reuse");
        let c = random_rollout(kind.make().as_mut(), 18, 40);
        assert_ne!(bits(&a[..1]), bits(&c[..1]), "{kind:?}: seeds 17 and 18 start alike");
    }
    // The planning expert (which steps copies of the world) is deterministic too.
    let expert_rollout = || {
        let (mut task, mut expert) = (PushT::new(), PushTExpert::new());
        let mut obs = vec![task.reset(4)];
        expert.reset(&task, 4);
        for _ in 0..12 {
            let a = expert.act(&task);
            obs.push(task.step(&a).unwrap().observation);
            obs.push(a);
        }
        obs
    };
    assert_eq!(bits(&expert_rollout()), bits(&expert_rollout()));
}

#[test]
fn cloned_world_replays_identically() {
    let mut task = PushT::from_state([256.0, 250.0], Pose::new(256.0, 300.0, 0.0));
    let copy = task.sim().clone();
    let mut copy = copy;
    for k in 0..20 {
        let t = [256.0, 250.0 + 4.0 * k as f32];
        task.step(&t).unwrap();
        copy.control_step(t);
    }
    assert_eq!(task.block_pose(), copy.block_pose());
    assert_eq!(task.agent(), copy.agent_pos());
}

#[test]
fn coverage_is_one_at_the_goal_and_zero_far_away() {
    let mut at_goal = PushT::from_state([40.0, 40.0], GOAL);
    assert!(at_goal.coverage() > 0.999_999, "{}", at_goal.coverage());
    let step = at_goal.step(&[40.0, 40.0]).unwrap();
    assert!(step.done && at_goal.success());
    assert_eq!(step.reward, 1.0);
    assert_eq!(at_goal.score(), 1.0);
    assert!(t_coverage(&Pose::new(100.0, 100.0, 0.0), &GOAL) < 1e-12);
    let far = PushT::from_state([400.0, 400.0], Pose::new(100.0, 420.0, 1.0));
    assert!(far.coverage() < 1e-12 && !far.success());
    // Half a bar-height off along the goal's own axis loses part of the area.
    let shifted = Pose::new(GOAL.x + 10.0, GOAL.y, GOAL.theta);
    let c = t_coverage(&shifted, &GOAL);
    assert!(c > 0.7 && c < 0.95, "{c}");
}

#[test]
fn pushes_translate_and_rotate_as_expected_and_the_block_stops() {
    // Upright T with its bar's lower edge at y = 300; push up through the centre of gravity.
    let start = Pose::new(256.0, 300.0, 0.0);
    let mut task = PushT::from_state([256.0, 280.0], start);
    for k in 1..=10 {
        task.step(&[256.0, 280.0 + 5.0 * k as f32]).unwrap();
    }
    let p = task.block_pose();
    assert!(p.y - start.y > 15.0, "moved {}", p.y - start.y);
    assert!((p.x - start.x).abs() < 1.0 && p.theta.abs() < 0.01, "{p:?}");
    // The agent never sinks into the block by more than a pixel.
    assert!(p.y - task.agent()[1] > 14.0, "agent {:?} block {p:?}", task.agent());
    // Withdraw: the block stays put (zero damping means no coasting).
    task.step(&[256.0, 200.0]).unwrap();
    let still = task.block_pose();
    for _ in 0..5 {
        task.step(&[256.0, 200.0]).unwrap();
    }
    assert_eq!(task.block_pose(), still);
    // Push up 50 px right of the centre: counter-clockwise rotation.
    let mut task = PushT::from_state([306.0, 280.0], start);
    for k in 1..=10 {
        task.step(&[306.0, 280.0 + 5.0 * k as f32]).unwrap();
    }
    assert!(task.block_pose().theta > 0.05, "{:?}", task.block_pose());
}

/// Push-T's contacts are frictionless (diffusion_policy's `pusht_env`, see `pusht.rs`): an oblique push on the bar's flat
/// lower face moves the block along the face's normal only, however far the agent slides along
/// it; with friction the agent would drag the block sideways.
#[test]
fn pusht_contacts_push_only_along_the_normal() {
    let start = Pose::new(256.0, 300.0, 0.0);
    let mut task = PushT::from_state([256.0, 282.0], start);
    // Up and to the right at 45°: the agent slides 30 px along the face while it pushes.
    for k in 1..=6 {
        task.step(&[256.0 + 5.0 * k as f32, 282.0 + 5.0 * k as f32]).unwrap();
    }
    let p = task.block_pose();
    assert!(p.y - start.y > 5.0, "pushed {p:?}");
    assert!(task.agent()[0] - 256.0 > 20.0, "agent slid {:?}", task.agent());
    // The contact moved right of the centre of gravity, so the block turns a little; its centre
    // of gravity must not follow the agent sideways.
    let com = p.apply([0.0, 45.0]);
    assert!((com[0] - 256.0).abs() < 3.0, "dragged sideways: {com:?} {p:?}");
}

/// pusht_env's evaluation resets the block legacy-style: origin first, then a turn about the
/// centre of gravity, which therefore ends 45 px above the drawn position whatever the angle.
#[test]
fn pusht_reset_turns_the_block_about_its_centre_of_gravity() {
    for theta in [0.0, 1.0, -2.5, std::f64::consts::PI] {
        let pose = sfp_tasks::pusht::legacy_reset_pose(120.0, 300.0, theta);
        let com = pose.apply([0.0, 45.0]);
        assert!((com[0] - 120.0).abs() < 1e-9 && (com[1] - 345.0).abs() < 1e-9, "{theta}: {com:?}");
        assert_eq!(pose.theta, theta);
    }
}

/// The block meets pusht_env's walls at their inner faces (segments at 5 with radius 2, so 7):
/// a block placed 2 px into the left wall is pushed out to 7, where a face at 5 would leave it.
#[test]
fn pusht_block_meets_the_wall_faces() {
    let mut task = PushT::from_state([400.0, 400.0], Pose::new(65.0, 250.0, 0.0));
    for _ in 0..5 {
        task.step(&[400.0, 400.0]).unwrap();
    }
    let pose = task.block_pose();
    let left = sfp_tasks::geom::T_OUTLINE.iter().map(|&p| pose.apply(p)[0]).fold(f64::INFINITY, f64::min);
    assert!((6.5..8.0).contains(&left), "leftmost corner at {left}");
}

#[test]
fn task_errors() {
    let mut task = Reach::new();
    assert_eq!(task.step(&[0.0, 0.0]), Err(TaskError::EpisodeOver), "before reset");
    task.reset(1);
    assert_eq!(task.step(&[0.0]), Err(TaskError::ActionDim { expected: 2, got: 1 }));
    assert_eq!(task.step(&[0.0, f32::NAN]), Err(TaskError::NonFiniteAction { index: 1 }));
    let mut pusht = PushT::new();
    pusht.reset(1);
    assert!(pusht.step(&[1.0, 2.0, 3.0]).is_err());
    let snap = pusht.snapshot();
    assert_eq!(snap.shapes.len(), 4);
    assert_eq!(snap.max, [512.0, 512.0]);
}

#[test]
fn reach_expert_is_bimodal_and_succeeds() {
    let mut task = Reach::new();
    let mut expert = ReachExpert::new();
    let mut sides = [0usize; 2];
    for seed in 0..20 {
        let ep = run_expert_episode(&mut task, &mut expert, seed);
        assert!(ep.success, "seed {seed}");
        // Where the path crosses the obstacle's height tells the side it took.
        let crossing = ep.observations.iter().find(|o| o[1] > 0.0).expect("crosses y = 0");
        let side = if crossing[0] > 0.0 { Side::Right } else { Side::Left };
        assert_eq!(side, expert.side(), "seed {seed}");
        assert!(crossing[0].abs() > 0.34, "seed {seed} passes at x = {}", crossing[0]);
        sides[(side == Side::Right) as usize] += 1;
    }
    assert!(sides[0] >= 5 && sides[1] >= 5, "sides {sides:?}");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "about 30 s per episode unoptimised; CI tests with --release")]
fn pusht_expert_succeeds_on_most_seeds() {
    let mut task = PushT::new();
    let mut expert = PushTExpert::new();
    let wins = (100..110).filter(|&s| run_expert_episode(&mut task, &mut expert, s).success).count();
    assert!(wins >= 8, "{wins}/10");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow unoptimised; CI tests with --release")]
fn pushbox_expert_succeeds_on_most_seeds() {
    let mut task = PushBox::new();
    let mut expert = PushBoxExpert::new();
    let wins = (100..110).filter(|&s| run_expert_episode(&mut task, &mut expert, s).success).count();
    assert!(wins >= 8, "{wins}/10");
}

/// An episode that starts solved is over before its first step and would write an empty
/// demonstration (pushbox seeds 154 and 167 did before reset redrew such starts).
#[test]
fn no_task_starts_solved() {
    let tasks: [Box<dyn Task>; 3] = [Box::new(Reach::new()), Box::new(PushT::new()), Box::new(PushBox::new())];
    for mut task in tasks {
        for seed in 0..400 {
            task.reset(seed);
            assert!(!task.done(), "{} seed {seed} starts done", task.name());
        }
    }
}

#[test]
fn demo_file_round_trip_through_the_cli() {
    let dir = std::env::temp_dir().join(format!("sfp-tasks-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("reach.safetensors");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sfp-tasks"))
        .args(["demos", "--task", "reach", "-n", "6", "--seed", "40", "-o"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let demos = Demos::from_bytes(&std::fs::read(&path).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!((demos.task.as_str(), demos.obs_dim, demos.action_dim), ("reach", 4, 2));
    assert_eq!(demos.episode_ends.len(), 6);
    assert_eq!(*demos.episode_ends.last().unwrap() as usize, demos.len());
    assert_eq!(demos.action.len(), demos.len() * 2);
    // Each episode is the expert's episode of seed 40 + i, row for row.
    let mut start = 0usize;
    for (i, &end) in demos.episode_ends.iter().enumerate() {
        let ep = run_expert_episode(&mut Reach::new(), &mut ReachExpert::new(), 40 + i as u64);
        let end = end as usize;
        assert_eq!(end - start, ep.actions.len());
        assert_eq!(&demos.obs[start * 4..end * 4], ep.observations.concat().as_slice());
        assert_eq!(&demos.action[start * 2..end * 2], ep.actions.concat().as_slice());
        start = end;
    }
    // In-memory round trip, and rejection of an inconsistent file.
    let bytes = demos.to_bytes().unwrap();
    assert_eq!(Demos::from_bytes(&bytes).unwrap(), demos);
    let mut bad = demos.clone();
    bad.episode_ends.pop();
    assert!(Demos::from_bytes(&bad.to_bytes().unwrap()).is_err());
}

/// A reach policy that sees only observations: the expert's waypoints on a side fixed per
/// episode from the seed.
struct ObsReach {
    side: f32,
    stage: usize,
}

impl ClosedLoopPolicy for ObsReach {
    fn reset(&mut self, seed: u64) {
        self.side = if seed % 2 == 0 { 1.0 } else { -1.0 };
        self.stage = 0;
    }
    fn act(&mut self, obs: &[f32], _frame: Option<&sfp_tasks::Frame>) -> Result<Vec<f32>, String> {
        let wps = [[0.55 * self.side, -0.3], [0.55 * self.side, 0.3], [obs[2], obs[3]]];
        while self.stage < 2 && (obs[0] - wps[self.stage][0]).hypot(obs[1] - wps[self.stage][1]) < 0.1 {
            self.stage += 1;
        }
        Ok(wps[self.stage].to_vec())
    }
}

#[test]
fn evaluate_runs_policies_closed_loop() {
    let mut task = Reach::new();
    let summary = evaluate(&mut task, &mut ObsReach { side: 1.0, stage: 0 }, 12, 5).unwrap();
    assert_eq!(summary.success_rate, 1.0);
    assert_eq!(summary.mean_score, 1.0);
    assert!(summary.ci95.0 > 0.7 && summary.ci95.1 == 1.0);
    assert_eq!(summary.per_episode.iter().map(|e| e.seed).collect::<Vec<_>>(), (5..17).collect::<Vec<_>>());
    // Heading straight for the goal hits the obstacle every time.
    let mut straight = |obs: &[f32]| -> Result<Vec<f32>, String> { Ok(vec![obs[2], obs[3]]) };
    let summary = evaluate_fn(&mut task, &mut straight, 8, 0).unwrap();
    assert_eq!(summary.success_rate, 0.0);
    assert!(summary.mean_score < 0.5);
    assert!(summary.to_string().starts_with("reach: success 0/8"));
    // Errors surface with their episode.
    let mut failing = |_: &[f32]| -> Result<Vec<f32>, String> { Err("no model".into()) };
    assert!(matches!(evaluate_fn(&mut task, &mut failing, 2, 0), Err(EvalError::Policy { episode: 0, step: 0, .. })));
    let mut wrong = |_: &[f32]| -> Result<Vec<f32>, &str> { Ok(vec![0.0; 3]) };
    assert!(matches!(evaluate_fn(&mut task, &mut wrong, 2, 0), Err(EvalError::Task { episode: 0, .. })));
}

#[test]
fn experts_emit_in_bounds_actions_of_the_right_width() {
    let mut task = PushT::new();
    let mut expert = PushTExpert::new();
    task.reset(9);
    expert.reset(&task, 9);
    for _ in 0..8 {
        let a = expert.act(&task);
        assert_eq!(a.len(), 2);
        assert!(a.iter().all(|x| x.is_finite()));
        task.step(&a).unwrap();
    }
}

/// A reader that stops early (`sfp-tasks … | head -1`) ends the output: exit 0, no panic.
#[test]
fn the_cli_stops_quietly_when_its_reader_does() {
    use std::io::Read;
    use std::process::{Command, Stdio};
    // About 140 KB of lines, more than a pipe holds, so the writes meet the closed pipe.
    let mut child = Command::new(env!("CARGO_BIN_EXE_sfp-tasks"))
        .args(["expert-eval", "--task", "reach", "--episodes", "3000", "--verbose", "--jobs", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sfp-tasks");
    let mut first = [0u8; 32];
    child.stdout.take().expect("stdout").read_exact(&mut first).expect("first bytes");
    let status = child.wait().expect("wait");
    let mut stderr = String::new();
    child.stderr.take().expect("stderr").read_to_string(&mut stderr).expect("stderr");
    assert!(status.success(), "{status}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// `demos -n 0` is a usage error (exit 2, nothing written): a file of no episodes is one the
/// trainer refuses, so the writer refuses to make it.
#[test]
fn demos_of_zero_episodes_is_a_usage_error() {
    let path = std::env::temp_dir().join(format!("sfp-tasks-zero-{}.safetensors", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sfp-tasks"))
        .args(["demos", "--task", "reach", "-n", "0", "-o"])
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--episodes"), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!path.exists());
}

/// `pusht-image` is `pusht` seen through its camera: the same episode for the same actions,
/// the agent's position as the state, and after every reset and step the frame
/// `camera::pusht_frame` draws of the state underneath.
#[test]
fn pusht_image_is_pusht_through_its_camera() {
    use sfp_tasks::camera::pusht_frame;
    use sfp_tasks::pusht_image::PushTImage;
    let mut seen = PushTImage::new();
    let mut plain = PushT::new();
    assert_eq!((seen.obs_dim(), seen.camera(), plain.camera()), (2, Some([96, 96, 3]), None));
    assert!(plain.frame().is_none());
    let mut obs = seen.reset(21);
    let mut full = plain.reset(21);
    let mut rng = Rng::new(5, 1);
    for step in 0..30 {
        assert_eq!(obs, full[18..20].to_vec(), "step {step}: the state is the agent's position");
        let frame = seen.frame().unwrap();
        assert_eq!((frame.height, frame.width, frame.channels, frame.pixels.len()), (96, 96, 3, 96 * 96 * 3));
        assert_eq!(frame, pusht_frame(&plain.block_pose(), plain.agent(), &GOAL), "step {step}");
        let a = [rng.range(100.0, 400.0) as f32, rng.range(100.0, 400.0) as f32];
        obs = seen.step(&a).unwrap().observation;
        full = plain.step(&a).unwrap().observation;
        assert_eq!(seen.score(), plain.score());
    }
}

/// Image demonstrations carry one frame per step, the frame the expert saw with that
/// observation, through the file and back.
#[test]
fn image_demos_hold_the_frame_of_every_step() {
    let episodes: Vec<_> = (0..2).map(|i| TaskKind::PushtImage.expert_episode(60 + i)).collect();
    let task = TaskKind::PushtImage.make();
    let demos = Demos::from_episodes(task.name(), 2, 2, task.camera(), &episodes);
    let frames = demos.frames.as_ref().unwrap();
    assert_eq!(frames.shape, [96, 96, 3]);
    assert_eq!(frames.pixels.len(), demos.len() * 96 * 96 * 3);
    // Replaying the first episode's actions shows the same frames.
    let mut replay = TaskKind::PushtImage.make();
    replay.reset(60);
    for (t, a) in episodes[0].actions.iter().enumerate() {
        let at = t * 96 * 96 * 3;
        assert_eq!(replay.frame().unwrap().pixels, &frames.pixels[at..at + 96 * 96 * 3], "step {t}");
        replay.step(a).unwrap();
    }
    let back = Demos::from_bytes(&demos.to_bytes().unwrap()).unwrap();
    assert_eq!(back, demos);
    // A frames tensor that does not hold one frame per step is refused.
    let mut short = demos.clone();
    short.frames.as_mut().unwrap().pixels.truncate(96 * 96 * 3 * (demos.len() - 1));
    assert!(short.to_bytes().is_err() || Demos::from_bytes(&short.to_bytes().unwrap()).is_err());
}
