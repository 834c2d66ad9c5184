//! The CLI's exit statuses: 0 on success, 2 with one `error:` line (and its causes) on bad input.

use std::process::Command;

fn sfp_export() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sfp-export"))
}

#[test]
fn bad_input_exits_2_with_the_cause() {
    let dir = std::env::temp_dir().join(format!("sfp-export-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();

    let out = sfp_export()
        .args(["convert"])
        .arg(dir.join("no-such-bundle"))
        .args(["-o"])
        .arg(dir.join("x.sfp"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).starts_with("error: "));

    let truncated = dir.join("truncated.sfp");
    std::fs::write(&truncated, b"SFP").unwrap();
    let out = sfp_export().arg("inspect").arg(&truncated).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));

    // Usage errors are clap's, also 2.
    let out = sfp_export().arg("no-such-command").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}
