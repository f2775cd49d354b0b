//! A thin tokio driver for [`HostLink`] over any `AsyncRead + AsyncWrite` (feature `tokio`):
//! a serial port from `tokio-serial`, a pty, a socket, an in-memory duplex.
//!
//! All protocol decisions (sequence numbers, retransmission, reply matching) stay in the
//! sans-IO [`HostLink`]; this only moves bytes and reads the clock.

use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

use crate::host::{HostLink, LinkConfig, LinkError, LinkEvent, LinkStats};
use crate::message::*;

/// Why a request failed.
#[derive(Debug)]
pub enum ClientError {
    /// The device went away: end of file or EIO on the port (unplugged, emulator killed).
    Disconnected,
    /// No reply after every retransmission.
    Timeout {
        /// The command that got no answer.
        command: &'static str,
        /// How many times it was sent.
        attempts: u32,
    },
    /// The device refused the request.
    Device(ErrorCode),
    /// The device answered with a reply of the wrong kind.
    Unexpected(Box<Response>),
    /// Any other I/O error.
    Io(std::io::Error),
}

impl core::fmt::Display for ClientError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ClientError::Disconnected => f.write_str("the device disconnected"),
            ClientError::Timeout { command, attempts } => {
                write!(
                    f,
                    "the device did not answer {command} ({attempts} attempts)"
                )
            }
            ClientError::Device(code) => write!(f, "the device refused the request: {code}"),
            ClientError::Unexpected(r) => write!(f, "unexpected reply from the device: {r:?}"),
            ClientError::Io(e) => write!(f, "I/O error on the port: {e}"),
        }
    }
}

impl std::error::Error for ClientError {}

/// EIO, the same number on Linux and macOS: what a pty or USB-serial read returns once the
/// other side has gone.
const EIO: i32 = 5;

fn io_error(e: std::io::Error) -> ClientError {
    use std::io::ErrorKind::*;
    if e.raw_os_error() == Some(EIO)
        || matches!(e.kind(), UnexpectedEof | BrokenPipe | ConnectionReset)
    {
        ClientError::Disconnected
    } else {
        ClientError::Io(e)
    }
}

fn command_name(c: &Command) -> &'static str {
    match c {
        Command::Hello { .. } => "Hello",
        Command::ArmWatchdog { .. } => "ArmWatchdog",
        Command::Move { .. } => "Move",
        Command::SetSpeed { .. } => "SetSpeed",
        Command::Stop => "Stop",
        Command::GetReport => "GetReport",
        Command::Ping => "Ping",
    }
}

/// Keep-alive pings per request sent because frames are being lost: with up to
/// `MAX_IN_FLIGHT - 1` other requests answered meanwhile, the device's 8-reply cache still holds
/// the answer to the request being retransmitted.
const MAX_LOSSY_PINGS: u8 = 3;

/// An async protocol client.
#[derive(Debug)]
pub struct Client<T> {
    io: T,
    link: HostLink,
    epoch: Instant,
    last_tx: Instant,
    keepalive: Option<Duration>,
    /// When a reply last arrived, and the retransmission count then: more retransmissions
    /// since mean the link is losing frames.
    last_heard: Instant,
    retransmitted_when_heard: u32,
    last_ping: Instant,
    /// Keep-alive pings sent during the current request (answered or not).
    pings: Vec<u8>,
    /// How many of those went out because frames were being lost.
    lossy_pings: u8,
    buf: Box<[u8; 512]>,
}

impl<T: AsyncRead + AsyncWrite + Unpin> Client<T> {
    /// Wrap a connected byte stream.
    pub fn new(io: T, config: LinkConfig) -> Self {
        let now = Instant::now();
        Client {
            io,
            link: HostLink::new(config, 1),
            epoch: now,
            last_tx: now,
            keepalive: None,
            last_heard: now,
            retransmitted_when_heard: 0,
            last_ping: now,
            pings: Vec::new(),
            lossy_pings: 0,
            buf: Box::new([0; 512]),
        }
    }

    /// Link counters.
    pub fn stats(&self) -> &LinkStats {
        self.link.stats()
    }

    /// The stream, for tests that need to misbehave on purpose.
    pub fn io_mut(&mut self) -> &mut T {
        &mut self.io
    }

    fn now_us(&self) -> u64 {
        self.epoch.elapsed().as_micros() as u64
    }

    /// Send a command and wait for its reply, retransmitting as the link decides. While waiting,
    /// a keep-alive `Ping` goes out whenever the host has been silent for half the armed
    /// watchdog period, so a long `Move` does not trip the watchdog; and, once frames are being
    /// lost (a retransmission with no reply since), every third of the period without a reply,
    /// so that a few lost frames in a row cannot starve the watchdog (PROTOCOL.md §5).
    pub async fn request(&mut self, command: Command) -> Result<Response, ClientError> {
        let name = command_name(&command);
        let seq = self.link.send(command).map_err(|LinkError::Busy| {
            ClientError::Io(std::io::Error::other("too many requests in flight"))
        })?;
        loop {
            self.flush().await?;
            while let Some(ev) = self.link.poll_event() {
                match ev {
                    LinkEvent::Reply { seq: s, response } if s == seq => {
                        // The answer proves the device heard us: pings still out have done
                        // their job. Waiting on would be worse than useless, because their
                        // cached replies may be gone from the device by the time a retransmission
                        // asks (8 are kept), and they would end as timeouts.
                        for p in self.pings.drain(..) {
                            self.link.abandon(p);
                        }
                        self.lossy_pings = 0;
                        return Ok(response);
                    }
                    LinkEvent::TimedOut { seq: s } if s == seq => {
                        // A request times out only after every retry (counting the link's
                        // retransmissions would count those of keep-alive pings too).
                        let attempts = 1 + u32::from(self.link.config().max_retries);
                        return Err(ClientError::Timeout {
                            command: name,
                            attempts,
                        });
                    }
                    // Replies to keep-alive pings, and corruption notices (counted in stats).
                    _ => {}
                }
            }
            let mut deadline = self
                .link
                .next_deadline()
                .map(|us| self.epoch + Duration::from_micros(us));
            if let Some(ping_at) = self.ping_at() {
                deadline = Some(deadline.map_or(ping_at, |d| d.min(ping_at)));
            }
            let deadline = deadline.unwrap_or_else(|| Instant::now() + Duration::from_secs(1));
            tokio::select! {
                read = self.io.read(&mut self.buf[..]) => {
                    match read {
                        Ok(0) => return Err(ClientError::Disconnected),
                        Ok(n) => {
                            let replies = self.link.stats().replies;
                            self.link.handle_input(&self.buf[..n]);
                            if self.link.stats().replies != replies {
                                self.last_heard = Instant::now();
                                self.retransmitted_when_heard = self.link.stats().retransmitted;
                            }
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(io_error(e)),
                    }
                }
                _ = tokio::time::sleep_until(deadline) => {
                    let now = self.now_us();
                    self.link.handle_timeout(now);
                    let due = self.ping_at().is_some_and(|t| t <= Instant::now());
                    if due && self.link.in_flight() < crate::host::MAX_IN_FLIGHT {
                        let quiet = self.keepalive.is_some_and(|k| self.last_tx.elapsed() >= k / 2);
                        if let Ok(p) = self.link.send(Command::Ping) {
                            self.pings.push(p);
                            if !quiet {
                                self.lossy_pings += 1;
                            }
                        }
                        self.last_ping = Instant::now();
                    }
                }
            }
        }
    }

    /// When the next keep-alive `Ping` is due, if the watchdog is armed.
    fn ping_at(&self) -> Option<Instant> {
        let k = self.keepalive?;
        let quiet = self.last_tx + k / 2;
        let lossy = self.link.stats().retransmitted != self.retransmitted_when_heard;
        // Every ping's answer takes a place in the device's cache of 8 replies; a request whose
        // answer was lost is answered from there, so our own pings must not push it out.
        if !lossy || self.lossy_pings >= MAX_LOSSY_PINGS {
            return Some(quiet);
        }
        let unanswered = self.last_heard.max(self.last_ping) + k / 3;
        Some(quiet.min(unanswered))
    }

    async fn flush(&mut self) -> Result<(), ClientError> {
        let mut wrote = false;
        loop {
            let now = self.now_us();
            let Some(frame) = self.link.poll_transmit(now) else {
                break;
            };
            let frame = frame.to_vec();
            self.io.write_all(&frame).await.map_err(io_error)?;
            wrote = true;
        }
        if wrote {
            self.io.flush().await.map_err(io_error)?;
            self.last_tx = Instant::now();
        }
        Ok(())
    }

    /// Open a session. A version mismatch comes back as `Device(VersionMismatch { .. })`.
    pub async fn hello(&mut self) -> Result<DeviceInfo, ClientError> {
        self.hello_version(PROTOCOL_VERSION).await
    }

    /// Open a session claiming `version` (the conformance suite uses this to test mismatches).
    pub async fn hello_version(&mut self, version: u16) -> Result<DeviceInfo, ClientError> {
        self.keepalive = None;
        match self.request(Command::Hello { version }).await? {
            Response::Hello(info) => Ok(info),
            other => Err(unexpected(other)),
        }
    }

    /// Arm the watchdog; keep-alive pings start.
    pub async fn arm(&mut self, period_ms: u16) -> Result<Report, ClientError> {
        let r = self.report_of(Command::ArmWatchdog { period_ms }).await?;
        self.keepalive = Some(Duration::from_millis(u64::from(period_ms)));
        Ok(r)
    }

    /// Stop sending keep-alive pings (to let the watchdog trip on purpose).
    pub fn disable_keepalive(&mut self) {
        self.keepalive = None;
    }

    /// A tick-limited move; returns the report sent when it ended.
    pub async fn move_wheels(
        &mut self,
        left: i32,
        right: i32,
        speed: u16,
    ) -> Result<Report, ClientError> {
        self.report_of(Command::Move { left, right, speed }).await
    }

    /// Constant wheel speeds.
    pub async fn set_speed(&mut self, left: i16, right: i16) -> Result<Report, ClientError> {
        self.report_of(Command::SetSpeed { left, right }).await
    }

    /// Stop both motors.
    pub async fn stop(&mut self) -> Result<Report, ClientError> {
        self.report_of(Command::Stop).await
    }

    /// Read the encoders.
    pub async fn report(&mut self) -> Result<Report, ClientError> {
        self.report_of(Command::GetReport).await
    }

    /// Round trip.
    pub async fn ping(&mut self) -> Result<(), ClientError> {
        match self.request(Command::Ping).await? {
            Response::Pong => Ok(()),
            other => Err(unexpected(other)),
        }
    }

    async fn report_of(&mut self, command: Command) -> Result<Report, ClientError> {
        match self.request(command).await? {
            Response::Report(r) => Ok(r),
            other => Err(unexpected(other)),
        }
    }
}

fn unexpected(r: Response) -> ClientError {
    match r {
        Response::Error(code) => ClientError::Device(code),
        other => ClientError::Unexpected(Box::new(other)),
    }
}
