//! Every fixture written by the PyTorch reference, converted and evaluated by the Rust
//! runtime, must reproduce PyTorch's outputs (issue tolerances: network `1e-4·(1+max|ref|)`,
//! rollout `1e-3` of the action range).

use sfp_export::golden::{eval_network, eval_rollout};
use sfp_tests::{fixture_dirs, max_abs, max_abs_diff, Fixture};

#[test]
fn there_are_fixtures_of_several_shapes() {
    assert!(fixture_dirs().len() >= 3, "expected at least three fixtures in tests/fixtures");
}

#[test]
fn network_matches_pytorch_on_every_fixture() {
    for dir in fixture_dirs() {
        let f = Fixture::load(&dir);
        let model = f.model();
        let net = f.golden.net.as_ref().expect("fixture has net.* inputs");
        let reference = f.golden.net_velocity.as_ref().expect("fixture has net.velocity");
        let ours = eval_network(&model, net).unwrap();
        let diff = max_abs_diff(&ours, reference);
        let tol = 1e-4 * (1.0 + max_abs(reference));
        println!("{}: net.velocity max |diff| {diff:.3e} (tolerance {tol:.3e})", f.name);
        assert!(diff <= tol, "{}: net.velocity differs by {diff} > {tol}", f.name);
    }
}

#[test]
fn rollout_matches_pytorch_on_every_fixture() {
    for dir in fixture_dirs() {
        let f = Fixture::load(&dir);
        let model = f.model();
        let roll = f.golden.roll.as_ref().expect("fixture has roll.* inputs");
        let reference = f.golden.roll_action.as_ref().expect("fixture has roll.action");
        let ours = eval_rollout(&model, roll).unwrap();
        let d = model.config().action_dim as usize;
        let mut worst = 0.0f32;
        for (k, (a, r)) in ours.chunks_exact(d).zip(reference.chunks_exact(d)).enumerate() {
            for dim in 0..d {
                let range = model.normalizer().action_range(dim);
                let rel = (a[dim] - r[dim]).abs() / range;
                worst = worst.max(rel);
                assert!(rel <= 1e-3, "{}: step {k} dim {dim}: {} vs {} ({rel:.2e} of range)", f.name, a[dim], r[dim]);
            }
        }
        println!("{}: roll.action max |diff| {worst:.3e} of the action range", f.name);
    }
}
