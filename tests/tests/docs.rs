//! The documents' claims about sfp-core's files, checked against the tree: `docs/architecture.md`
//! names every file of `sfp-core/src`, and `unsafe` code is where `sfp-core/src/lib.rs`,
//! `docs/architecture.md` and `docs/reliability.md` say it is (the instruction-set trees of
//! `backend/`, the files architecture.md lists).

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every `.rs` file under `dir`, as paths relative to `base` with `/` separators, sorted.
fn rust_files(base: &Path, dir: &Path, out: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(base, &path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let relative = path.strip_prefix(base).unwrap();
            out.push(relative.components().map(|c| c.as_os_str().to_str().unwrap()).collect::<Vec<_>>().join("/"));
        }
    }
    out.sort();
}

fn core_files() -> Vec<String> {
    let src = root().join("sfp-core/src");
    let mut files = Vec::new();
    rust_files(&src, &src, &mut files);
    files
}

#[test]
fn architecture_md_names_every_file_of_sfp_core() {
    let doc = std::fs::read_to_string(root().join("docs/architecture.md")).unwrap();
    let unnamed: Vec<String> = core_files().into_iter().filter(|f| !doc.contains(&format!("`{f}`"))).collect();
    assert!(unnamed.is_empty(), "docs/architecture.md names no `{unnamed:?}` (sfp-core/src paths, in backticks)");
}

/// Whether a line of Rust has `unsafe` code (a block, function, impl or trait), not a word in a
/// comment or string.
fn has_unsafe_code(line: &str) -> bool {
    let code = line.split("//").next().unwrap_or("");
    let code = code.trim_start();
    if code.starts_with('*') {
        return false;
    }
    ["unsafe {", "unsafe fn", "unsafe impl", "unsafe trait", "unsafe extern"].iter().any(|k| code.contains(k))
}

#[test]
fn unsafe_code_is_only_in_the_instruction_set_trees() {
    let src = root().join("sfp-core/src");
    let with_unsafe: Vec<String> = core_files()
        .into_iter()
        .filter(|f| std::fs::read_to_string(src.join(f)).unwrap().lines().any(has_unsafe_code))
        .collect();
    // An instruction-set tree: a directory of backend/ other than the references and the
    // portable kernels (`lib.rs`'s comment).
    let in_isa_tree = |f: &String| {
        let parts: Vec<&str> = f.split('/').collect();
        parts.len() == 3 && parts[0] == "backend" && !matches!(parts[1], "reference" | "portable")
    };
    let outside: Vec<&String> = with_unsafe.iter().filter(|f| !in_isa_tree(f)).collect();
    assert!(outside.is_empty(), "unsafe code outside the instruction-set trees: {outside:?}");
    // The files architecture.md lists, in its paragraph on `unsafe`.
    let doc = std::fs::read_to_string(root().join("docs/architecture.md")).unwrap();
    let paragraph =
        doc.split("\n\n").find(|p| p.starts_with("`unsafe` is in these files only")).expect("the paragraph");
    let mut listed: Vec<String> = paragraph
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|w| w.ends_with(".rs") && !w.contains(' '))
        .map(String::from)
        .collect();
    listed.retain(|f| f.starts_with("backend/"));
    listed.sort();
    assert_eq!(with_unsafe, listed, "docs/architecture.md lists the files with unsafe code");
}
