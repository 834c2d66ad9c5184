//! `docs/protocol.md`'s worked examples are the real encoding: each `example` block there is
//! decoded with this crate's framing and compared with the message it is said to be, and the
//! message is encoded again and compared with the bytes. A change to the wire format that the
//! document does not follow fails here.

use sfp_link::frame::{decode, write_frame, FrameDecoder, CRC_LEN};
use sfp_link::protocol::{ErrorCode, FrameInfo, Request, Response, MAX_PAYLOAD};

/// The worked frame: 4 × 4 gray pixels `00 10 20 … f0`, camera 0, step 0.
fn frame_pixels() -> Vec<u8> {
    (0..16u8).map(|i| i * 16).collect()
}

fn frame_header() -> FrameInfo {
    let crc = sfp_core::blob::CRC.checksum(&frame_pixels());
    FrameInfo { camera: 0, k: 0, width: 4, height: 4, format: 0, bytes: 16, crc }
}

/// The examples, by name, as the document lists them.
fn requests() -> Vec<(&'static str, Request)> {
    let px = frame_pixels();
    let chunk = |seq: u32, bytes: &[u8]| Request::FrameChunk {
        camera: 0,
        seq,
        bytes: heapless::Vec::from_slice(bytes).unwrap(),
    };
    vec![
        ("reset", Request::Reset { seed: 1000 }),
        ("observation", Request::Observation { k: 1, values: heapless::Vec::from_slice(&[0.5, -2.0]).unwrap() }),
        ("stats", Request::Stats),
        ("frame-begin", Request::FrameBegin(frame_header())),
        ("frame-chunk-0", chunk(0, &px[..8])),
        ("frame-chunk-1", chunk(1, &px[8..])),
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
        ("frame-awaiting-0", Response::FrameAwaiting { camera: 0, seq: 0, remaining: 16 }),
        ("frame-awaiting-1", Response::FrameAwaiting { camera: 0, seq: 1, remaining: 8 }),
        ("frame-held", Response::FrameHeld(frame_header())),
    ]
}

/// The worked frame exchange is what the device answers: the three requests, in order, to a
/// handler just reset, get the three documented replies.
#[test]
fn the_documented_frame_exchange_is_the_devices() {
    let bundle = sfp_export::synthetic::random_bundle(
        &sfp_core::ModelConfig::new(2, 3, 1, 4, &[8, 8], 3, 4, 4, 10.0).unwrap(),
        1,
    );
    let blob = sfp_export::AlignedBytes::new(&sfp_export::convert_f32(&bundle).unwrap());
    let loaded = sfp_link::load(blob.as_bytes(), 4096).unwrap();
    let mut arena = vec![0.0; 4096];
    let mut h = sfp_link::Handler::new(Ok(&loaded), &mut arena, sfp_link::Unmeasured);
    h.handle(&Request::Reset { seed: 0 });
    let requests = requests();
    let responses = responses();
    let find = |name: &str| responses.iter().find(|(n, _)| *n == name).unwrap().1.clone();
    for (request, reply) in
        [("frame-begin", "frame-awaiting-0"), ("frame-chunk-0", "frame-awaiting-1"), ("frame-chunk-1", "frame-held")]
    {
        let r = &requests.iter().find(|(n, _)| *n == request).unwrap().1;
        assert_eq!(h.handle(r), find(reply), "{request}");
    }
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
