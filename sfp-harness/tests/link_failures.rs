//! A device that misbehaves makes the harness fail with a message, never hang.

use std::time::{Duration, Instant};

use sfp_harness::transport::{ByteReader, Silence};
use sfp_harness::{Client, Transport};
use sfp_link::protocol::Request;

/// A device that answers every request (the client's sync probe included) with the given
/// bytes.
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
    // A device that never answers fails the connection itself, with a message.
    let e = Client::new(Scripted(vec![], Default::default()), Duration::from_millis(50)).err().unwrap();
    assert!(format!("{e:#}").contains("silent"), "{e:#}");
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

/// A device that is deaf to the first `deaf` sends (still booting) and answers every later one
/// with `Queued { values: n }`, `n` counting its replies. If `holds`, the sends it was deaf
/// to were held (as QEMU holds input for a CMSDK UART not yet enabled) and are all answered
/// at the first send after boot; otherwise they are lost (as the STM32 USART loses them).
struct LateBooting {
    deaf: usize,
    holds: bool,
    held: usize,
    replies: u32,
    queue: std::collections::VecDeque<u8>,
}

impl LateBooting {
    fn new(deaf: usize, holds: bool) -> Self {
        Self { deaf, holds, held: 0, replies: 0, queue: Default::default() }
    }
}

impl Transport for LateBooting {
    fn send(&mut self, _bytes: &[u8]) -> anyhow::Result<()> {
        if self.deaf > 0 {
            self.deaf -= 1;
            self.held += usize::from(self.holds);
            return Ok(());
        }
        for _ in 0..=std::mem::take(&mut self.held) {
            self.replies += 1;
            let mut scratch = [0u8; sfp_link::protocol::MAX_PAYLOAD + sfp_link::frame::CRC_LEN];
            let reply = sfp_link::protocol::Response::Queued { values: self.replies };
            sfp_link::frame::write_frame(&reply, &mut scratch, |b| self.queue.push_back(b)).unwrap();
        }
        Ok(())
    }
    fn recv(&mut self, deadline: Instant) -> anyhow::Result<u8> {
        match self.queue.pop_front() {
            Some(b) => Ok(b),
            None => {
                std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                Err(anyhow::Error::new(sfp_harness::transport::TimedOut))
            }
        }
    }
}

#[test]
fn a_device_that_boots_late_is_probed_again_and_the_replies_stay_in_step() {
    for holds in [false, true] {
        let mut client = Client::new(LateBooting::new(2, holds), Duration::from_secs(5)).unwrap();
        // Three probes went out; one (lost sends) or three (held sends) were answered, and the
        // next request's reply is its own, not a stale answer to a probe.
        let expected = if holds { 4 } else { 2 };
        match client.request(&Request::Stats).unwrap() {
            sfp_link::protocol::Response::Queued { values } => assert_eq!(values, expected, "holds {holds}"),
            other => panic!("{other:?}"),
        }
    }
}
