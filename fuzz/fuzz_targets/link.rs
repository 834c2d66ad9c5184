//! The device's serial server: any byte stream into `sfp_link::Server` over a tiny policy.
//! Every frame gets exactly one reply that decodes, and every action in a reply is finite.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use sfp_export::AlignedBytes;
use sfp_link::frame::{decode, FrameDecoder};
use sfp_link::protocol::Response;
use sfp_link::{Handler, Server, Unmeasured};

/// The tiny policy, loaded once (a device loads its blob once at boot).
fn loaded() -> &'static sfp_link::LoadedModel<'static> {
    static BLOB: OnceLock<AlignedBytes> = OnceLock::new();
    static LOADED: OnceLock<sfp_link::LoadedModel<'static>> = OnceLock::new();
    let blob = BLOB.get_or_init(|| {
        let bundle = sfp_fuzz::tiny_bundle(sfp_core::SamplerKind::Shifted, 3);
        AlignedBytes::new(&sfp_export::convert_f32(&bundle).expect("the tiny bundle converts"))
    });
    LOADED.get_or_init(|| sfp_link::load(blob.as_bytes(), ARENA).expect("the tiny blob loads"))
}

const ARENA: usize = 4096;

fuzz_target!(|data: &[u8]| {
    let mut arena = vec![0.0f32; ARENA];
    let mut server = Server::new(Handler::new(Ok(loaded()), &mut arena, Unmeasured));
    let mut wire = Vec::new();
    let mut replies = 0usize;
    for &b in data {
        if server.on_byte(b, |x| wire.push(x)) {
            replies += 1;
        }
    }
    let mut rx = FrameDecoder::new();
    let mut decoded = 0usize;
    for b in wire {
        if let Some(frame) = rx.push(b) {
            let response: Response = decode(frame.expect("the device's frames are intact")).expect("replies decode");
            if let Response::Action { values, .. } = &response {
                assert!(values.iter().all(|v| v.is_finite()), "non-finite action {values:?}");
            }
            decoded += 1;
        }
    }
    assert_eq!(decoded, replies, "one decodable frame per reply");
});
