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

fn fixture(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures").join(name)
}

fn run(cmd: &mut Command) -> (Option<i32>, String) {
    let out = cmd.output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.code(), text)
}

/// The fixture bundle with one FiLM weight tensor scaled by 1.05: the same policy, slightly wrong.
fn perturbed_bundle(dir: &std::path::Path) -> std::path::PathBuf {
    let src = fixture("default");
    let target = dir.join("perturbed");
    std::fs::create_dir_all(&target).unwrap();
    std::fs::copy(src.join("config.json"), target.join("config.json")).unwrap();
    let bytes = std::fs::read(src.join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    for (name, view) in st.tensors() {
        let mut values: Vec<f32> =
            view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        if name == "model.mid_modules.0.cond_encoder.1.weight" {
            values.iter_mut().for_each(|v| *v *= 1.05);
        }
        tensors.push((name, view.shape().to_vec(), values));
    }
    let refs: Vec<(&str, Vec<usize>, &[f32])> =
        tensors.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice())).collect();
    std::fs::write(target.join("model.safetensors"), sfp_export::serialize_f32(&refs).unwrap()).unwrap();
    target
}

/// `eval` prints the error against the golden file's reference outputs and exits 0 within the
/// tolerance, 1 beyond it (a perturbed blob, or a tolerance of 0 for an int8 blob); `compare`
/// measures an int8 blob against the f32 one on the same inputs.
#[test]
fn eval_and_compare_judge_the_error() {
    let dir = std::env::temp_dir().join(format!("sfp-export-eval-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let io = fixture("default").join("io.safetensors");
    let (f32_blob, int8_blob, bad_blob) = (dir.join("f32.sfp"), dir.join("int8.sfp"), dir.join("bad.sfp"));
    let convert = |bundle: &std::path::Path, out: &std::path::Path, quantize: bool| {
        let mut cmd = sfp_export();
        cmd.arg("convert").arg(bundle).arg("-o").arg(out);
        if quantize {
            cmd.args(["--quantize", "int8", "--calib"]).arg(bundle.join("calib.safetensors"));
        }
        let (code, text) = run(&mut cmd);
        assert_eq!(code, Some(0), "{text}");
    };
    convert(&fixture("default"), &f32_blob, false);
    convert(&fixture("default"), &int8_blob, true);
    convert(&perturbed_bundle(&dir), &bad_blob, false);

    let (code, text) = run(sfp_export().arg("eval").arg(&f32_blob).arg("--io").arg(&io));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("net.velocity: max |error|") && text.contains("roll.action: max |error|"), "{text}");
    assert!(text.contains("of the action range") && text.contains("RMSE") && text.contains("pass"), "{text}");

    let (code, text) = run(sfp_export().arg("eval").arg(&bad_blob).arg("--io").arg(&io));
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("FAIL"), "{text}");

    // The int8 blob passes its own default but not a tolerance of 0; outputs are written either way.
    let out = dir.join("out.safetensors");
    let (code, text) = run(sfp_export().arg("eval").arg(&int8_blob).arg("--io").arg(&io));
    assert_eq!(code, Some(0), "{text}");
    let (code, text) =
        run(sfp_export().arg("eval").arg(&int8_blob).arg("--io").arg(&io).args(["--tolerance", "0", "-o"]).arg(&out));
    assert_eq!(code, Some(1), "{text}");
    assert!(out.exists());
    let (code, text) = run(sfp_export().arg("eval").arg(&int8_blob).arg("--io").arg(&io).args(["--tolerance", "-1"]));
    assert_eq!(code, Some(2), "{text}");

    let (code, text) = run(sfp_export().arg("compare").arg(&f32_blob).arg(&int8_blob).arg("--io").arg(&io));
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("against") && text.contains("Int8x16 default"), "{text}");
    let (code, text) = run(sfp_export().arg("compare").arg(&f32_blob).arg(&bad_blob).arg("--io").arg(&io));
    assert_eq!(code, Some(1), "{text}");
    // Two different policies are refused as bad input.
    let other = dir.join("other.sfp");
    convert(&fixture("deep_h1"), &other, false);
    let (code, text) = run(sfp_export().arg("compare").arg(&f32_blob).arg(&other).arg("--io").arg(&io));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("not the same policy"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Error messages name what is at fault once: a missing file's OS error is not repeated, a
/// calibration file of another policy's shape names --calib, an unknown config key is named.
#[test]
fn error_messages_name_the_fault_once() {
    let dir = std::env::temp_dir().join(format!("sfp-export-msg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (code, text) = run(sfp_export().args(["inspect"]).arg(dir.join("missing.sfp")));
    assert_eq!(code, Some(2), "{text}");
    assert_eq!(text.matches("os error 2").count(), 1, "{text}");

    let (code, text) = run(sfp_export()
        .arg("convert")
        .arg(fixture("default"))
        .arg("-o")
        .arg(dir.join("q.sfp"))
        .args(["--quantize", "int8", "--calib"])
        .arg(fixture("deep_h1").join("calib.safetensors")));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.starts_with("error: --calib ") && text.contains("net.sample has shape"), "{text}");

    let typo = dir.join("typo");
    std::fs::create_dir_all(&typo).unwrap();
    let config = std::fs::read_to_string(fixture("default").join("config.json")).unwrap();
    let config = config.replacen('{', "{\"samplr\": \"chunked\", ", 1);
    std::fs::write(typo.join("config.json"), config).unwrap();
    std::fs::copy(fixture("default").join("model.safetensors"), typo.join("model.safetensors")).unwrap();
    let (code, text) = run(sfp_export().arg("convert").arg(&typo).arg("-o").arg(dir.join("t.sfp")));
    assert_eq!(code, Some(2), "{text}");
    assert!(text.contains("field `samplr` is unknown"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}
