//! Every shell script of the repository answers `--help` with its own usage (its header), exit 0,
//! without building or running anything.

use std::path::Path;
use std::process::Command;

#[test]
fn every_script_answers_help_with_its_own_usage() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut scripts: Vec<String> = [
        "firmware-sim/build-firmware",
        "firmware-sim/flash",
        "firmware-sim/run-golden",
        "firmware-sim/profile/run",
        "scripts/thumb-cargo",
    ]
    .map(String::from)
    .to_vec();
    for dir in ["scripts", "firmware-sim", "benches", "sfp-eval"] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let name = entry.unwrap().file_name().into_string().unwrap();
            if name.ends_with(".sh") {
                scripts.push(format!("{dir}/{name}"));
            }
        }
    }
    assert!(scripts.len() >= 18, "{scripts:?}");
    for script in &scripts {
        for flag in ["--help", "-h"] {
            let out = Command::new("bash").arg(root.join(script)).arg(flag).output().unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert_eq!(out.status.code(), Some(0), "{script} {flag}: {}", String::from_utf8_lossy(&out.stderr));
            // The usage names the script itself, and is the header: no comment marks, no cargo help.
            assert!(text.contains(script.as_str()), "{script} {flag} does not show its usage:\n{text}");
            assert!(!text.lines().any(|l| l.starts_with('#')) && !text.contains("cargo-build"), "{script}:\n{text}");
        }
    }
}
