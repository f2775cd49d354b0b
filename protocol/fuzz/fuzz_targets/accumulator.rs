//! Arbitrary bytes, cut into arbitrary chunks, through the frame accumulator and both message
//! decoders. Nothing may panic; every decoded frame must re-encode to a frame that decodes to
//! the same message.
#![no_main]

use lad_protocol::frame::{encode_frame, Accumulator, Feed};
use lad_protocol::{Reply, Request, MAX_FRAME};
use libfuzzer_sys::fuzz_target;

fn check<T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + core::fmt::Debug>(data: &[u8], chunk: usize) {
    let mut acc = Accumulator::new();
    for piece in data.chunks(chunk) {
        let mut rest = piece;
        loop {
            match acc.feed::<T>(rest) {
                Feed::Consumed => break,
                Feed::Frame { msg, remaining } => {
                    let mut buf = [0u8; MAX_FRAME];
                    let n = encode_frame(&msg, &mut buf).expect("a decoded message re-encodes");
                    let mut again = Accumulator::new();
                    match again.feed::<T>(&buf[..n]) {
                        Feed::Frame { msg: m2, .. } => assert_eq!(m2, msg),
                        _ => panic!("re-encoded frame does not decode"),
                    }
                    rest = remaining;
                }
                Feed::Corrupt { remaining, .. } | Feed::Overflow { remaining } => rest = remaining,
            }
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let chunk = usize::from(data.first().copied().unwrap_or(1)).max(1);
    check::<Request>(data, chunk);
    check::<Reply>(data, chunk);
});
