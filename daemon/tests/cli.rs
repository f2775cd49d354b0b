//! The `lad` binary starts and describes itself.
//!
//! Also why this file exists: cargo builds a package's binaries for `cargo test` only when the
//! package has an integration test, and the end-to-end tests in `tests/` run the `lad` binary.
//! Without this file, `cargo test --workspace` in a fresh clone would not build `lad`.

use std::process::Command;

#[test]
fn lad_names_its_subcommands() {
    let o = Command::new(env!("CARGO_BIN_EXE_lad"))
        .arg("--help")
        .output()
        .expect("lad runs");
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for sub in ["run", "batch", "conformance", "serve"] {
        assert!(help.contains(sub), "{sub} missing from: {help}");
    }
}
