//! A `tokio_util` codec for std users (feature `tokio`).
//!
//! Unlike `tokio_serial::SerialFramed`, which drops a partial frame at every read boundary, this
//! keeps partial frames across reads, and a damaged frame comes out as an `Err` *item*
//! (`Ok(Some(Err(e)))`), so a `Framed` stream stays open and the next frame is still read.

use bytes::{Buf, BytesMut};
use serde::{de::DeserializeOwned, Serialize};
use tokio_util::codec::{Decoder, Encoder};

use crate::frame::{encode_frame, Accumulator, Feed, FrameError, MAX_FRAME};

/// Frames `Out` messages and decodes `In` messages.
#[derive(Debug, Default)]
pub struct FrameCodec<In> {
    acc: Accumulator,
    _in: core::marker::PhantomData<fn() -> In>,
}

impl<In> FrameCodec<In> {
    /// A fresh codec.
    pub fn new() -> Self {
        FrameCodec {
            acc: Accumulator::new(),
            _in: core::marker::PhantomData,
        }
    }
}

impl<In: DeserializeOwned> Decoder for FrameCodec<In> {
    type Item = Result<In, FrameError>;
    type Error = std::io::Error;

    fn decode(&mut self, src: &mut BytesMut) -> Result<Option<Self::Item>, Self::Error> {
        let before = src.len();
        let (item, left) = match self.acc.feed::<In>(src) {
            Feed::Consumed => (None, 0),
            Feed::Frame { msg, remaining } => (Some(Ok(msg)), remaining.len()),
            Feed::Corrupt { error, remaining } => (Some(Err(error)), remaining.len()),
            Feed::Overflow { remaining } => (Some(Err(FrameError::Overflow)), remaining.len()),
        };
        src.advance(before - left);
        Ok(item)
    }
}

impl<In, Out: Serialize> Encoder<Out> for FrameCodec<In> {
    type Error = std::io::Error;

    fn encode(&mut self, item: Out, dst: &mut BytesMut) -> Result<(), Self::Error> {
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_frame(&item, &mut buf).map_err(|_| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "message too large for a frame",
            )
        })?;
        dst.extend_from_slice(&buf[..n]);
        Ok(())
    }
}
