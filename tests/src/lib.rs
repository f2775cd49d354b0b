//! Helpers shared by the end-to-end tests: locating the workspace's binaries and starting them.
//!
//! These tests need the binaries built and fresh, which `cargo test --workspace` guarantees
//! (it builds every package's binaries before running any test). They start real processes on
//! real pseudo-terminals and talk through the real serial stack (`tokio-serial`), exactly like
//! a user's `lad` talking to a USB-serial robot.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

pub use lad::robot_spec::{open_serial, Emulator, SimOptions};

pub mod http;

/// Path of a workspace binary (`lad`, `sim-device`, ...) in the target directory of this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    for dir in exe.ancestors().skip(1).take(2) {
        let p = dir.join(name);
        if p.is_file() {
            return p;
        }
    }
    panic!(
        "binary {name} not found next to {}: run the tests with `cargo test --workspace`",
        exe.display()
    );
}

/// A device process (`sim-device`, `nxt-bridge`) that announces `pty: PATH` on its first
/// line; killed when dropped.
pub struct DeviceProcess {
    child: Child,
    /// The pty it announced on its first line.
    pub pty: PathBuf,
}

/// The emulator is the device most tests start.
pub type SimDevice = DeviceProcess;

impl DeviceProcess {
    /// Start the real `sim-device` binary with `args` and read its `pty: PATH` line.
    pub fn spawn(args: &[&str]) -> DeviceProcess {
        Self::spawn_bin("sim-device", args)
    }

    /// Start workspace binary `name` with `args` and read its `pty: PATH` line.
    pub fn spawn_bin(name: &str, args: &[&str]) -> DeviceProcess {
        let mut child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name} starts: {e}"));
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("first line");
        let pty = line
            .strip_prefix("pty: ")
            .unwrap_or_else(|| panic!("{name}: first line was {line:?}"))
            .trim_end()
            .into();
        DeviceProcess { child, pty }
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Wait for it to exit by itself.
    pub fn wait(&mut self) -> std::process::ExitStatus {
        self.child.wait().expect("wait for sim-device")
    }
}

impl Drop for DeviceProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A current-thread tokio runtime for a test.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime")
}

/// A fresh temporary directory under the target directory (emptied at the start of each use,
/// kept afterwards for inspection).
pub fn temp_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let base = exe
        .ancestors()
        .nth(2)
        .expect("target dir")
        .join("e2e-tmp")
        .join(name);
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).expect("create temp dir");
    base
}

/// Wait (by polling the file, not by guessing a delay) until `log` holds at least `lines`
/// complete lines; fails after 30 s.
pub fn wait_for_lines(log: &std::path::Path, lines: usize) {
    let started = std::time::Instant::now();
    while std::fs::read_to_string(log).map_or(0, |t| t.lines().count()) < lines {
        assert!(
            started.elapsed().as_secs() < 30,
            "{} never reached {lines} lines",
            log.display()
        );
        std::thread::yield_now();
    }
}
