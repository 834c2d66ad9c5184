//! `docs/protocol.md`'s worked examples are the real encoding: each `example` block there is
//! decoded with this crate's framing and compared with the message it is said to be, and the
//! message is encoded again and compared with the bytes. A change to the wire format that the
//! document does not follow fails here.

use sfp_link::frame::{decode, write_frame, FrameDecoder, CRC_LEN};
use sfp_link::protocol::{ErrorCode, Request, Response, MAX_PAYLOAD};

/// The examples, by name, as the document lists them.
fn requests() -> Vec<(&'static str, Request)> {
    vec![
        ("reset", Request::Reset { seed: 1000 }),
        ("observation", Request::Observation { k: 1, values: heapless::Vec::from_slice(&[0.5, -2.0]).unwrap() }),
        ("stats", Request::Stats),
    ]
}

fn responses() -> Vec<(&'static str, Response)> {
    vec![
        (
            "action",
            Response::Action {
                k: 1,
                values: heapless::Vec::from_slice(&[0.25, -1.5]).unwrap(),
                evaluations: 1,
                instructions: 4_377_160,
            },
        ),
        ("error", Response::Error { code: ErrorCode::OutOfOrder, detail: 2 }),
    ]
}

fn frame<T: serde::Serialize>(message: &T) -> Vec<u8> {
    let mut scratch = [0u8; MAX_PAYLOAD + CRC_LEN];
    let mut out = Vec::new();
    write_frame(message, &mut scratch, |b| out.push(b)).unwrap();
    out
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ")
}

/// The `frame:` line of the document's example `name` (the block after `<!-- example: name -->`).
fn documented(doc: &str, name: &str) -> Vec<u8> {
    let marker = format!("<!-- example: {name} -->");
    let at = doc.find(&marker).unwrap_or_else(|| panic!("docs/protocol.md has no example {name}"));
    let line = doc[at..].lines().find_map(|l| l.trim().strip_prefix("frame:")).expect("a frame: line");
    line.split_whitespace().map(|h| u8::from_str_radix(h, 16).expect("hex bytes")).collect()
}

fn payload(bytes: &[u8]) -> Vec<u8> {
    let mut rx = FrameDecoder::new();
    let mut found = None;
    for &b in bytes {
        if let Some(f) = rx.push(b) {
            found = Some(f.expect("an intact frame").to_vec());
        }
    }
    found.expect("a whole frame")
}

#[test]
fn the_documented_examples_are_the_real_encoding() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md")).unwrap();
    for (name, message) in requests() {
        let bytes = documented(&doc, name);
        assert_eq!(hex(&bytes), hex(&frame(&message)), "example {name}");
        assert_eq!(decode::<Request>(&payload(&bytes)).unwrap(), message, "example {name}");
    }
    for (name, message) in responses() {
        let bytes = documented(&doc, name);
        assert_eq!(hex(&bytes), hex(&frame(&message)), "example {name}");
        assert_eq!(decode::<Response>(&payload(&bytes)).unwrap(), message, "example {name}");
    }
}

/// Prints the examples' bytes (`cargo test -p sfp-link --test protocol_doc -- --ignored
/// --nocapture`), to write the document from.
#[test]
#[ignore]
fn print_examples() {
    for (name, m) in requests() {
        let f = frame(&m);
        let p = payload(&f);
        println!("{name}: payload {} | frame {}", hex(&p), hex(&f));
    }
    for (name, m) in responses() {
        let f = frame(&m);
        let p = payload(&f);
        println!("{name}: payload {} | frame {}", hex(&p), hex(&f));
    }
}

/// The document names every sampler code the runtime decodes (it listed 0 and 1 while 2 DDIM
/// and 3 streaming existed), and says an `Observation` carries `obs_dim` values, not the
/// whole history.
#[test]
fn the_document_names_every_sampler_code_and_the_observation_length() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md")).unwrap();
    let sampler = doc.split("`sampler: u8` (").nth(1).and_then(|s| s.split(')').next()).unwrap();
    for (code, kind) in [
        (0, sfp_core::SamplerKind::Shifted),
        (1, sfp_core::SamplerKind::Chunked { execute: 4, euler_steps: 2 }),
        (2, sfp_core::SamplerKind::Ddim { execute: 4, steps: 2 }),
        (3, sfp_core::SamplerKind::streaming(8, 4)),
    ] {
        assert_eq!(kind.to_code().0, code);
        let named = ["shifted", "chunked", "DDIM", "streaming"][code as usize];
        assert!(sampler.contains(&format!("{code} {named}")), "protocol.md's sampler codes: {sampler}");
    }
    assert!(sfp_core::SamplerKind::from_code(4, 0, 0).is_err(), "a fifth code needs the document too");
    assert!(doc.contains("`O = obs_dim` values"), "the Observation row must say obs_dim values");
    assert!(!doc.contains("n_obs_steps · obs_dim"));
}
