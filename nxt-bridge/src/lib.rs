//! LEGO NXT direct commands (LCP) and the bridge that presents a brick as a lad protocol device.
//!
//! This crate drives a stock LEGO MINDSTORMS NXT (no custom firmware) with LEGO's direct
//! commands. Layers, all sans-IO so far:
//!
//! - [`lcp`]: every direct/system command the bridge needs as a type implementing
//!   [`lcp::LcpCommand`], one generic request encoder and one generic reply check
//!   ([`lcp::encode_request`], [`lcp::decode_reply`]), typed status errors
//!   ([`lcp::ErrorStatus`]).
//! - [`lcp::framing`]: the Bluetooth/rfcomm 2-byte length prefix, with a push-fed decoder.
//! - [`emulator`]: an emulated brick that answers request telegrams as a real one would, with
//!   a motor model per port, for CI without hardware.
//!
//! Nothing here panics on any input: decoders return errors, the emulator answers with the
//! status byte a brick would send.
//!
//! # Why no replies for motion
//!
//! A reply-requested telegram over Bluetooth costs tens of milliseconds. The bridge therefore
//! sends SETOUTPUTSTATE without a reply (type 0x80) as a tacho-limited, speed-regulated move the
//! brick runs itself, and reads RotationCount with GETOUTPUTSTATE only when it needs the
//! encoders. For example, the telegram from the field
//! `0C 00 80 04 01 32 05 01 00 20 00 00 00 00` is, after the length prefix `0C 00`:
//!
//! ```
//! use nxt_bridge::lcp::{self, commands::SetOutputState, *};
//!
//! let run_b = SetOutputState {
//!     port: OutputPort::B,
//!     power: 50,
//!     mode: OutputMode::MOTORON | OutputMode::REGULATED,
//!     regulation: RegulationMode::Speed,
//!     turn_ratio: 0,
//!     run_state: RunState::Running,
//!     tacho_limit: 0, // forever
//! };
//! let telegram = lcp::encode_request(&run_b, ReplyMode::None)?;
//! let mut framed = Vec::new();
//! lcp::framing::encode_frame(&telegram, &mut framed)?;
//! assert_eq!(framed, [0x0C, 0x00, 0x80, 0x04, 0x01, 0x32, 0x05, 0x01, 0x00, 0x20, 0, 0, 0, 0]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod emulator;
pub mod lcp;
