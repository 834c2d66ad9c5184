//! A device that misbehaves makes the harness fail with a message, never hang.

use std::time::{Duration, Instant};

use sfp_harness::transport::{ByteReader, Silence};
use sfp_harness::{Client, Transport};
use sfp_link::protocol::Request;

/// A device that answers every request with the given bytes.
struct Scripted(Vec<u8>, std::collections::VecDeque<u8>);

impl Transport for Scripted {
    fn send(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        if bytes != [0] {
            self.1.extend(self.0.iter().copied());
        }
        Ok(())
    }
    fn recv(&mut self, _deadline: Instant) -> anyhow::Result<u8> {
        self.1.pop_front().ok_or_else(|| anyhow::anyhow!("silent"))
    }
}

#[test]
fn corrupted_or_missing_replies_are_errors() {
    let mut client =
        Client::new(Scripted(vec![0x02, 0x11, 0x00], Default::default()), Duration::from_millis(50)).unwrap();
    let e = client.request(&Request::Stats).unwrap_err();
    assert!(format!("{e:#}").contains("corrupted reply"), "{e:#}");
    let mut client = Client::new(Scripted(vec![], Default::default()), Duration::from_millis(50)).unwrap();
    assert!(client.reset(0).is_err());
}

#[test]
fn a_silent_stream_times_out_and_a_closed_one_is_reported() {
    let (quiet, _keep_open) = std::os::unix::net::UnixStream::pair().unwrap();
    let mut reader = ByteReader::spawn(quiet);
    let start = Instant::now();
    assert_eq!(reader.next(Instant::now() + Duration::from_millis(50)), Err(Silence::Timeout));
    assert!(start.elapsed() < Duration::from_secs(5));
    let mut closed = ByteReader::spawn(std::io::empty());
    assert_eq!(closed.next(Instant::now() + Duration::from_secs(5)), Err(Silence::Closed));
    let mut some = ByteReader::spawn(&b"ab"[..]);
    assert_eq!(some.next(Instant::now() + Duration::from_secs(5)), Ok(b'a'));
}

#[test]
fn link_check_passes_on_the_in_process_device() {
    let bundle = sfp_export::Bundle::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/small_w8_k5"),
    )
    .unwrap();
    let path = std::env::temp_dir().join(format!("sfp-harness-link-check-{}.sfp", std::process::id()));
    std::fs::write(&path, sfp_export::convert_f32(&bundle).unwrap()).unwrap();
    let log = sfp_harness::link_check::link_check_run(&sfp_harness::Device::InProcess, &path, Duration::from_secs(5));
    std::fs::remove_file(&path).ok();
    let log = log.unwrap();
    assert!(log.iter().any(|l| l.contains("Oversized")));
    assert!(log.iter().any(|l| l.contains("NoModel, Checksum")));
}
