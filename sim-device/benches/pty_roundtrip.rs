//! One automaton step over the real pty: `Move(45, 45, 360)` to the `sim-device` binary in fast
//! mode and its report back, with blocking std I/O on the host side (no tokio), so the figure is
//! the device's and the kernel's share of the live loop's step latency.
//! Run with `cargo bench -p sim-device --bench pty_roundtrip`.

#![allow(missing_docs)]

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsFd;
use std::process::{Child, Command as Process, Stdio};

use lad_protocol::frame::FrameBuf;
use lad_protocol::{Accumulator, Command, Feed, Reply, Request, PROTOCOL_VERSION};
use nix::poll::{poll, PollFd, PollFlags, PollTimeout};

fn main() {
    divan::main();
}

struct Device {
    child: Child,
    port: File,
    acc: Accumulator,
    seq: u8,
}

impl Device {
    fn start() -> Device {
        let mut child = Process::new(env!("CARGO_BIN_EXE_sim-device"))
            .args(["--time-scale", "0"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawn sim-device");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("pty line");
        let path = line
            .trim_end()
            .strip_prefix("pty: ")
            .expect("pty: line")
            .to_owned();
        let port = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .expect("open pty");
        let mut d = Device {
            child,
            port,
            acc: Accumulator::new(),
            seq: 0,
        };
        d.call(Command::Hello {
            version: PROTOCOL_VERSION,
        });
        d.call(Command::ArmWatchdog { period_ms: 60_000 });
        d
    }

    fn call(&mut self, command: Command) -> Reply {
        self.seq = self.seq.wrapping_add(1);
        let frame = FrameBuf::new(&Request {
            seq: self.seq,
            command,
        })
        .expect("encode");
        self.port.write_all(frame.as_bytes()).expect("write");
        let mut buf = [0u8; 64];
        loop {
            let mut fds = [PollFd::new(self.port.as_fd(), PollFlags::POLLIN)];
            assert!(
                poll(&mut fds, PollTimeout::from(5000u16)).expect("poll") > 0,
                "device silent"
            );
            let n = self.port.read(&mut buf).expect("read");
            let mut rest = &buf[..n];
            while !rest.is_empty() {
                match self.acc.feed::<Reply>(rest) {
                    Feed::Frame { msg, remaining } => {
                        if msg.seq == self.seq {
                            return msg;
                        }
                        rest = remaining;
                    }
                    Feed::Consumed => break,
                    Feed::Corrupt { remaining, .. } | Feed::Overflow { remaining } => {
                        rest = remaining
                    }
                }
            }
        }
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        // Our own child, by its handle.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[divan::bench(sample_count = 20, sample_size = 200)]
fn move_round_trip(b: divan::Bencher<'_, '_>) {
    let mut dev = Device::start();
    let mut forward = true;
    b.bench_local(|| {
        // Alternate forward and backward so the robot stays near the origin.
        let t = if forward { 45 } else { -45 };
        forward = !forward;
        divan::black_box(dev.call(Command::Move {
            left: t,
            right: t,
            speed: 360,
        }))
    });
}
