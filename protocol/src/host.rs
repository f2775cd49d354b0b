//! The host side of the protocol as a sans-IO state machine.
//!
//! [`HostLink`] numbers requests, frames them, decides when to retransmit, matches replies to
//! requests and counts what went wrong. It does no I/O and reads no clock: the driver passes
//! `now` (µs, any monotonic origin) in, writes what [`poll_transmit`](HostLink::poll_transmit)
//! gives out, feeds received bytes to [`handle_input`](HostLink::handle_input) and sleeps until
//! [`next_deadline`](HostLink::next_deadline). The tokio driver in `client` is one such driver;
//! the conformance suite and the tests are others.

use heapless::Deque;

use crate::frame::{Accumulator, Feed, FrameBuf, FrameError, DELIMITER, MAX_FRAME};
use crate::message::{Command, Reply, Request, Response};

/// Most requests in flight at once (a motion plus keep-alive pings is the usual case).
pub const MAX_IN_FLIGHT: usize = 4;

/// Timeouts and retries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// How long to wait for a reply before retransmitting, µs. A `Move` gets its expected
    /// duration ([`Command::busy_us`]) on top.
    pub timeout_us: u64,
    /// Retransmissions after the first attempt before the request fails.
    pub max_retries: u8,
}

impl Default for LinkConfig {
    fn default() -> Self {
        // 100 ms is far above a pty or USB round trip (~0.1 ms) and a Bluetooth one (~30 ms);
        // 5 retries ride out bursts of damaged frames while reporting a dead device in < 1 s.
        LinkConfig {
            timeout_us: 100_000,
            max_retries: 5,
        }
    }
}

/// Link counters, for `summary.json` and diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Requests sent (first attempts).
    pub requests: u32,
    /// Retransmissions.
    pub retransmitted: u32,
    /// Requests that failed after every retry.
    pub timeouts: u32,
    /// Replies matched to a request.
    pub replies: u32,
    /// Replies to no outstanding request (duplicates, or answers to abandoned requests).
    pub unmatched: u32,
    /// Frames rejected by COBS, CRC or decoding.
    pub corrupt: u32,
    /// Over-long frames.
    pub overflows: u32,
    /// Bytes handed out for transmission.
    pub bytes_sent: u64,
    /// Bytes received.
    pub bytes_received: u64,
}

/// Something the driver must know about.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// The reply to request `seq`.
    Reply {
        /// Sequence number of the request.
        seq: u8,
        /// The device's answer.
        response: Response,
    },
    /// Request `seq` got no reply after every retry: the device is not answering.
    TimedOut {
        /// Sequence number of the request.
        seq: u8,
    },
    /// A received frame was rejected (it is also counted in [`LinkStats`]).
    Corrupt(FrameError),
}

/// Why a request could not be queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkError {
    /// [`MAX_IN_FLIGHT`] requests are already outstanding.
    Busy,
}

#[derive(Debug, Clone)]
struct InFlight {
    seq: u8,
    /// A lone delimiter, then the frame: a retransmission is sent with the delimiter in front
    /// (see [`HostLink::poll_transmit`]), a first attempt without.
    wire: [u8; MAX_FRAME + 1],
    /// Length of `wire` in use (the frame plus the leading delimiter).
    wire_len: usize,
    /// Whether the frame has been written at least once.
    sent: bool,
    /// When to retransmit (or give up); `None` until first transmitted.
    deadline_us: Option<u64>,
    timeout_us: u64,
    retries_left: u8,
    needs_tx: bool,
}

/// The host-side protocol engine. See the module docs.
#[derive(Debug)]
pub struct HostLink {
    config: LinkConfig,
    next_seq: u8,
    in_flight: [Option<InFlight>; MAX_IN_FLIGHT],
    acc: Accumulator,
    events: Deque<LinkEvent, EVENTS>,
    stats: LinkStats,
}

impl HostLink {
    /// A link whose first request will carry `first_seq`.
    pub fn new(config: LinkConfig, first_seq: u8) -> Self {
        HostLink {
            config,
            next_seq: first_seq,
            in_flight: Default::default(),
            acc: Accumulator::new(),
            events: Deque::new(),
            stats: LinkStats::default(),
        }
    }

    /// The counters.
    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// The configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.config
    }

    /// Number of requests awaiting a reply.
    pub fn in_flight(&self) -> usize {
        self.in_flight.iter().flatten().count()
    }

    /// Queue a command; returns the sequence number its reply will carry.
    pub fn send(&mut self, command: Command) -> Result<u8, LinkError> {
        let slot = self
            .in_flight
            .iter()
            .position(Option::is_none)
            .ok_or(LinkError::Busy)?;
        let seq = self.next_seq;
        let timeout_us = self.config.timeout_us + command.busy_us();
        let frame = FrameBuf::new(&Request { seq, command }).map_err(|_| LinkError::Busy)?;
        let mut wire = [DELIMITER; MAX_FRAME + 1];
        let bytes = frame.as_bytes();
        wire[1..=bytes.len()].copy_from_slice(bytes);
        self.next_seq = self.next_seq.wrapping_add(1);
        self.stats.requests += 1;
        self.in_flight[slot] = Some(InFlight {
            seq,
            wire,
            wire_len: bytes.len() + 1,
            sent: false,
            deadline_us: None,
            timeout_us,
            retries_left: self.config.max_retries,
            needs_tx: true,
        });
        Ok(seq)
    }

    /// Stop waiting for request `seq`; a late reply to it will count as unmatched.
    pub fn abandon(&mut self, seq: u8) {
        for slot in &mut self.in_flight {
            if slot.as_ref().is_some_and(|f| f.seq == seq) {
                *slot = None;
            }
        }
    }

    /// Forget everything in flight and any partial frame (after a reconnect).
    pub fn reset(&mut self) {
        self.in_flight = Default::default();
        self.acc.reset();
        self.events.clear();
    }

    /// The next frame to write, if any. The link assumes it is written at `now_us`.
    ///
    /// A retransmission comes with a lone 0x00 in front (PROTOCOL.md §5): if the delimiter of
    /// an earlier frame was lost on the way, its remains would otherwise merge with the
    /// retransmission and take it down too. The receiver ignores the empty frame this makes.
    pub fn poll_transmit(&mut self, now_us: u64) -> Option<&[u8]> {
        let f = self.in_flight.iter_mut().flatten().find(|f| f.needs_tx)?;
        f.needs_tx = false;
        f.deadline_us = Some(now_us + f.timeout_us);
        let start = if f.sent { 0 } else { 1 };
        f.sent = true;
        let bytes = &f.wire[start..f.wire_len];
        self.stats.bytes_sent += bytes.len() as u64;
        Some(bytes)
    }

    /// When [`handle_timeout`](Self::handle_timeout) must next run.
    pub fn next_deadline(&self) -> Option<u64> {
        self.in_flight
            .iter()
            .flatten()
            .filter_map(|f| f.deadline_us)
            .min()
    }

    /// Retransmit or fail requests whose deadline has passed.
    pub fn handle_timeout(&mut self, now_us: u64) {
        for slot in &mut self.in_flight {
            let Some(f) = slot else { continue };
            if f.deadline_us.is_some_and(|d| now_us >= d) {
                if f.retries_left == 0 {
                    self.stats.timeouts += 1;
                    let seq = f.seq;
                    *slot = None;
                    push(&mut self.events, LinkEvent::TimedOut { seq });
                } else {
                    f.retries_left -= 1;
                    f.needs_tx = true;
                    f.deadline_us = None;
                    self.stats.retransmitted += 1;
                }
            }
        }
    }

    /// Feed bytes read from the device.
    pub fn handle_input(&mut self, input: &[u8]) {
        self.stats.bytes_received += input.len() as u64;
        let mut rest = input;
        loop {
            match self.acc.feed::<Reply>(rest) {
                Feed::Consumed => return,
                Feed::Frame { msg, remaining } => {
                    rest = remaining;
                    let slot = self
                        .in_flight
                        .iter_mut()
                        .find(|s| s.as_ref().is_some_and(|f| f.seq == msg.seq));
                    match slot {
                        Some(slot) => {
                            *slot = None;
                            self.stats.replies += 1;
                            push(
                                &mut self.events,
                                LinkEvent::Reply {
                                    seq: msg.seq,
                                    response: msg.response,
                                },
                            );
                        }
                        None => self.stats.unmatched += 1,
                    }
                }
                Feed::Corrupt { error, remaining } => {
                    rest = remaining;
                    self.stats.corrupt += 1;
                    push(&mut self.events, LinkEvent::Corrupt(error));
                }
                Feed::Overflow { remaining } => {
                    rest = remaining;
                    self.stats.overflows += 1;
                    push(&mut self.events, LinkEvent::Corrupt(FrameError::Overflow));
                }
            }
        }
    }

    /// The next event, if any.
    pub fn poll_event(&mut self) -> Option<LinkEvent> {
        self.events.pop_front()
    }
}

/// Capacity of the event queue.
const EVENTS: usize = 16;

/// Replies and timeouts are at most one per in-flight request (between two polls, at most
/// two per slot), so they always fit; corruption notices are informational and are dropped
/// rather than crowd them out (they are still counted in the stats).
fn push(events: &mut Deque<LinkEvent, EVENTS>, ev: LinkEvent) {
    let reserved = 2 * MAX_IN_FLIGHT;
    if matches!(ev, LinkEvent::Corrupt(_)) && events.len() >= EVENTS - reserved {
        return;
    }
    let _ = events.push_back(ev);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_retransmission_starts_with_a_lone_delimiter() {
        let mut link = HostLink::new(
            LinkConfig {
                timeout_us: 1000,
                max_retries: 2,
            },
            7,
        );
        let seq = link.send(Command::Ping).unwrap();
        let first = link.poll_transmit(0).unwrap().to_vec();
        let want = FrameBuf::new(&Request {
            seq,
            command: Command::Ping,
        })
        .unwrap();
        assert_eq!(first, want.as_bytes(), "a first attempt is the bare frame");
        link.handle_timeout(1000);
        let again = link.poll_transmit(1000).unwrap().to_vec();
        assert_eq!(again[0], DELIMITER);
        assert_eq!(&again[1..], want.as_bytes());
        assert_eq!(link.stats().bytes_sent, (2 * first.len() + 1) as u64);
        // A frame whose end was lost, then the retransmission: the receiver still gets that.
        let mut acc = Accumulator::new();
        // (Its last two bytes: a CRC byte and the delimiter.)
        let mut wire = first[..first.len() - 2].to_vec();
        wire.extend_from_slice(&again);
        let mut rest = &wire[..];
        let mut got = Vec::new();
        loop {
            match acc.feed::<Request>(rest) {
                Feed::Consumed => break,
                Feed::Frame { msg, remaining } => {
                    (got, rest) = ([got, vec![msg]].concat(), remaining)
                }
                Feed::Corrupt { remaining, .. } | Feed::Overflow { remaining } => rest = remaining,
            }
        }
        assert_eq!(
            got,
            [Request {
                seq,
                command: Command::Ping
            }]
        );
    }
}
