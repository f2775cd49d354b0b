//! `lad conformance`: the executable form of PROTOCOL.md (see `lad::conformance`).

use std::process::ExitCode;

use std::time::Duration;

use anyhow::{bail, Context};
use lad::conformance::{reconnect_without_replay, run_all, Probe, Retransmit};
use lad::robot_spec::{open_serial, RobotSpec, SimOptions};
use lad_protocol::faults::FaultConfig;

/// Arguments of `lad conformance`.
#[derive(clap::Args)]
pub struct Args {
    /// The device: `sim` (starts the emulator on a pty), `sim:WORLD.toml`, `serial:PATH[@BAUD]`,
    /// or a LEGO NXT through the bridge: `nxt:PATH[?OPTIONS]`, `nxt-usb[?OPTIONS]`.
    #[arg(long)]
    pub robot: String,
    /// Emulator only: run the whole suite through a fault-injecting link,
    /// `drop=P,corrupt=P,duplicate=P,delay=MIN-MAXms,seed=N` (probabilities per frame, both
    /// directions). The probe then retransmits, and fault-tolerance checks are added.
    #[arg(long, value_name = "SPEC")]
    pub faults: Option<FaultConfig>,
}

/// Run the suite, print the table, fail if any check fails.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let spec: RobotSpec = args.robot.parse()?;
    if args.faults.is_some() && !matches!(spec, RobotSpec::Sim { .. }) {
        bail!("--faults needs --robot sim: the emulator injects the faults on its own link (a real device is tested on the link it has)");
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        // Real time for the emulator: the suite checks the device clock and the watchdog.
        let sim = SimOptions {
            faults: args.faults,
            ..SimOptions::default()
        };
        let (path, baud, emulator) = spec.start_device(&sim)?;
        let port = open_serial(&path, baud)?;
        let mut probe = Probe::new(port);
        if let Some(f) = &args.faults {
            probe =
                probe.retransmitting(Retransmit::for_delay(Duration::from_millis(f.delay_max_ms)));
        }
        let (info, mut results) = run_all(&mut probe).await;
        if info.is_some() {
            // The host hangs up and comes back, as after a cable glitch or a lad restart. Its
            // last request is a GetReport, so a replayed cache would answer with a Report.
            let _ = probe.call(lad_protocol::Command::GetReport).await;
            let old_seq = probe.last_seq();
            let (retransmissions, corrupt_in) = (probe.retransmissions, probe.corrupt_in);
            drop(probe);
            let mut again = Probe::new(open_serial(&path, baud)?);
            if let Some(f) = &args.faults {
                again = again
                    .retransmitting(Retransmit::for_delay(Duration::from_millis(f.delay_max_ms)));
            }
            results.push(reconnect_without_replay(&mut again, old_seq).await);
            probe = again;
            probe.retransmissions += retransmissions;
            probe.corrupt_in += corrupt_in;
        }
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
        if let Some(f) = &args.faults {
            // What the link did, so a pass means something: the faults really happened.
            let injected = emulator.and_then(|e| e.stop()).unwrap_or_default();
            let (d, h) = (injected.to_device, injected.to_host);
            println!("faults: {f}");
            println!(
                "  to device: {} frames, {} dropped, {} corrupted, {} duplicated, {} delayed",
                d.segments, d.dropped, d.corrupted, d.duplicated, d.delayed
            );
            println!(
                "  to host:   {} frames, {} dropped, {} corrupted, {} duplicated, {} delayed",
                h.segments, h.dropped, h.corrupted, h.duplicated, h.delayed
            );
            println!(
                "  probe: {} retransmissions, {} corrupt replies skipped",
                probe.retransmissions, probe.corrupt_in
            );
            println!();
        }
        println!("{} passed, {} failed", results.len() - failed, failed);
        Ok(if failed == 0 && info.is_some() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        })
    })
}
