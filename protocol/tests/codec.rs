//! The tokio codec keeps partial frames across reads and reports damaged frames as items, so
//! the stream stays open (the failure mode of `tokio_serial::SerialFramed`).

use futures::StreamExt;
use lad_protocol::codec::FrameCodec;
use lad_protocol::frame::FrameBuf;
use lad_protocol::*;
use tokio::io::AsyncWriteExt;
use tokio_util::codec::FramedRead;

#[tokio::test]
async fn partial_and_corrupt_frames_do_not_end_the_stream() {
    let (mut tx, rx) = tokio::io::duplex(64);
    let mut frames = FramedRead::new(rx, FrameCodec::<Request>::new());
    let a = Request {
        seq: 1,
        command: Command::Move {
            left: 45,
            right: 0,
            speed: 360,
        },
    };
    let b = Request {
        seq: 2,
        command: Command::Stop,
    };
    let fa = FrameBuf::new(&a).unwrap();
    let mut bad = FrameBuf::new(&b).unwrap().as_bytes().to_vec();
    bad[2] ^= 0x80;
    let fb = FrameBuf::new(&b).unwrap();
    tokio::spawn(async move {
        // One frame across two writes (and so two reads), then a corrupt one, then a good one.
        let (x, y) = fa.as_bytes().split_at(3);
        tx.write_all(x).await.unwrap();
        tx.flush().await.unwrap();
        tokio::task::yield_now().await;
        tx.write_all(y).await.unwrap();
        tx.write_all(&bad).await.unwrap();
        tx.write_all(fb.as_bytes()).await.unwrap();
    });
    assert_eq!(frames.next().await.unwrap().unwrap(), Ok(a));
    assert!(matches!(
        frames.next().await.unwrap().unwrap(),
        Err(FrameError::Crc { .. })
    ));
    assert_eq!(frames.next().await.unwrap().unwrap(), Ok(b));
    assert!(
        frames.next().await.is_none(),
        "stream ends only when the writer closes"
    );
}
