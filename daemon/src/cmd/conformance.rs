//! `lad conformance`: the executable form of PROTOCOL.md (see `lad::conformance`).

use std::process::ExitCode;

use anyhow::Context;
use lad::conformance::{run_all, Probe};
use lad::robot_spec::{open_serial, RobotSpec, SimOptions};

/// Arguments of `lad conformance`.
#[derive(clap::Args)]
pub struct Args {
    /// The device: `sim` (starts the emulator on a pty), `sim:WORLD.toml`, `serial:PATH[@BAUD]`,
    /// or a LEGO NXT through the bridge: `nxt:PATH[?OPTIONS]`, `nxt-usb[?OPTIONS]`.
    #[arg(long)]
    pub robot: String,
}

/// Run the suite, print the table, fail if any check fails.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let spec: RobotSpec = args.robot.parse()?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        // Real time for the emulator: the suite checks the device clock and the watchdog.
        let (path, baud, _emulator) = spec.start_device(&SimOptions::default())?;
        let port = open_serial(&path, baud)?;
        let mut probe = Probe::new(port);
        let (info, results) = run_all(&mut probe).await;
        println!(
            "lad conformance: protocol v{} against {} ({})",
            lad_protocol::PROTOCOL_VERSION,
            args.robot,
            path.display()
        );
        if let Some(i) = &info {
            println!("device: {:?} '{}' firmware {}", i.kind, i.name, i.firmware);
        }
        println!();
        println!("{:<4} {:<44} {:<6} detail", "", "check", "spec");
        let mut failed = 0;
        for r in &results {
            let (mark, detail) = match &r.outcome {
                Ok(d) => ("pass", d.as_str()),
                Err(e) => {
                    failed += 1;
                    ("FAIL", e.as_str())
                }
            };
            println!("{mark:<4} {:<44} {:<6} {detail}", r.name, r.section);
        }
        println!();
        println!("{} passed, {} failed", results.len() - failed, failed);
        Ok(if failed == 0 && info.is_some() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        })
    })
}
