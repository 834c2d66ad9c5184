//! Standard output for the command-line tools: a reader that stopped early (`sfp-eval … |
//! head -1`) ends the output, it is not an error, and never a panic (`println!` panics when
//! the pipe is closed, since Rust ignores SIGPIPE).

use std::io::Write;

/// Writes `text` to stdout; a closed pipe is not an error.
pub fn print(text: &str) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

/// `println!` through [`print()`], for functions returning a `Result` with `From<io::Error>`.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::stdout::print(&format!("{}\n", format_args!($($arg)*)))?
    };
}

#[cfg(test)]
mod tests {
    use std::io::Read;
    use std::process::{Command, Stdio};

    /// The real case: a child process whose stdout reader has gone away.
    #[test]
    fn a_closed_pipe_is_not_an_error() {
        if let Ok(lines) = std::env::var("SFP_STDOUT_TEST_CHILD") {
            for i in 0..lines.parse::<usize>().unwrap() {
                super::print(&format!("line {i} of a long report\n")).expect("print");
            }
            // Straight out: the test harness's own summary would meet the closed pipe too.
            std::process::exit(0);
        }
        let exe = std::env::current_exe().unwrap();
        let mut child = Command::new(exe)
            .args(["--exact", "stdout::tests::a_closed_pipe_is_not_an_error", "--nocapture", "--test-threads=1"])
            .env("SFP_STDOUT_TEST_CHILD", "200000")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut first = [0u8; 64];
        child.stdout.take().unwrap().read_exact(&mut first).unwrap();
        // The reader is dropped here: the child's next writes meet a closed pipe.
        let status = child.wait().unwrap();
        let mut stderr = String::new();
        child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
        assert!(status.success(), "child failed: {status}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
}
