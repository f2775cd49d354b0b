//! Helpers shared by the end-to-end tests: locating the workspace's binaries and starting them.
//!
//! These tests need the binaries built, which `cargo test --workspace` does before running any
//! test. They start real processes on real pseudo-terminals and talk through the real serial
//! stack (`tokio-serial`), exactly like a user's `lad` talking to a USB-serial robot.

use std::path::PathBuf;

pub use lad::robot_spec::{open_serial, Emulator, SimOptions};

/// Path of a workspace binary (`lad`, `sim-device`, ...) in the target directory of this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    for dir in exe.ancestors().skip(1).take(2) {
        let p = dir.join(name);
        if p.is_file() {
            return p;
        }
    }
    panic!("binary {name} not found next to {}: run the tests with `cargo test --workspace`", exe.display());
}

/// Start `sim-device` with the given options.
pub fn emulator(opts: SimOptions) -> Emulator {
    Emulator::start(None, &opts).expect("sim-device starts")
}

/// A current-thread tokio runtime for a test.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime")
}

/// A fresh temporary directory under the target directory (removed at the start of each use,
/// kept afterwards for inspection).
pub fn temp_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let base = exe.ancestors().nth(2).expect("target dir").join("e2e-tmp").join(name);
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).expect("create temp dir");
    base
}
