//! `lad run`: the live loop. The automaton drives a robot over the protocol, one motion per
//! step, through the same [`Engine`] that batch mode drives with in-process physics.
//!
//! Files in `--out`: `trajectory.jsonl` (one line per action, written and flushed as each step
//! completes, so a crash leaves it valid up to the last completed step), `summary.json`,
//! `trajectory.svg` and `probabilities.svg`; for the emulator also `truth.jsonl`, the true
//! pose after each motion.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use lad::batch::{base_world, Stats};
use lad::engine::{Engine, Next, Outcome, StepRecord};
use lad::experiment::{Episode, Experiment};
use lad::plot;
use lad::robot_spec::{Connection, RobotSpec, SimOptions};
use lad_protocol::client::ClientError;
use lad_protocol::faults::{FaultConfig, FaultStats};
use lad_protocol::host::LinkConfig;
use lad_protocol::{DeviceInfo, MotionState};
use serde::Serialize;

use super::batch::{prepare_dir, write, DEFAULT_SEED};

/// Arguments of `lad run`.
#[derive(clap::Args)]
pub struct Args {
    /// The robot: `sim` (the emulator on a pty), `sim:WORLD.toml`, or `serial:PATH[@BAUD]`.
    #[arg(long)]
    pub robot: String,
    /// Experiment preset 1–5, or a TOML experiment file.
    #[arg(long, default_value = "1")]
    pub experiment: String,
    /// Seed for goals and the automaton (overrides the experiment file's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Episodes to run one after another.
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    /// Emulator only: 1 = real time, 0 = deterministic fast mode (a motion completes as soon as
    /// it is commanded, in simulated time).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Watchdog period armed on the device, ms: the robot stops if lad goes silent this long.
    #[arg(long, default_value_t = 500)]
    pub watchdog_ms: u16,
    /// Do not print progress.
    #[arg(long, short)]
    pub quiet: bool,
    /// Emulator only: perturb the link, `drop=P,corrupt=P,duplicate=P,delay=MIN-MAXms,seed=N`
    /// (probabilities per frame, both directions; episode i uses seed N+i). The trajectory must
    /// not change; `summary.json`'s `link` block shows what was injected and survived.
    #[arg(long, value_name = "SPEC")]
    pub faults: Option<FaultConfig>,
}

/// One line of `trajectory.jsonl`.
#[derive(Serialize)]
struct Line<'a> {
    #[serde(flatten)]
    record: &'a StepRecord,
    /// Device clock at the end of the motion (µs, wrapping at 2^32).
    device_time_us: u32,
    /// Host clock at the end of the motion, µs since the run started.
    host_time_us: u64,
    /// Host round trip of this step (Move sent → its Report received), µs.
    latency_us: u64,
}

#[derive(Serialize, Default, Clone, Copy)]
struct LinkCounters {
    requests: u32,
    retransmitted: u32,
    timeouts: u32,
    corrupt: u32,
    unmatched: u32,
    bytes_sent: u64,
    bytes_received: u64,
    bytes_per_step: f64,
    /// What the emulator's fault injector did (`--faults`).
    #[serde(skip_serializing_if = "Option::is_none")]
    injected: Option<FaultStats>,
}

#[derive(Serialize, Clone, Copy)]
struct EpisodeSummary {
    episode: u32,
    goal: [f64; 2],
    outcome: Option<Outcome>,
    reached: bool,
    steps: u32,
    final_distance: f64,
}

#[derive(Serialize)]
struct Summary<'a> {
    lad_version: &'static str,
    robot: &'a str,
    device: Option<&'a DeviceInfo>,
    experiment: &'a Experiment,
    seed: u64,
    time_scale: Option<f64>,
    interrupted: bool,
    /// Reached in every episode.
    reached: bool,
    steps: u32,
    final_distance: f64,
    episodes: Vec<EpisodeSummary>,
    wall_time_s: f64,
    steps_per_second: f64,
    step_latency_us: Stats,
    link: LinkCounters,
    /// Peak resident memory of this `lad` process (with the in-process emulator), KiB.
    peak_rss_kb: Option<u64>,
}

/// How a run ended.
enum End {
    Finished,
    Interrupted,
}

/// Everything the run accumulates, so that an error or Ctrl-C still writes complete files.
struct State {
    dir: PathBuf,
    log: File,
    truth_log: Option<File>,
    started: Instant,
    episodes: Vec<EpisodeSummary>,
    records: Vec<StepRecord>,
    truth: Vec<[f64; 2]>,
    latencies: Vec<f64>,
    device: Option<DeviceInfo>,
    link: LinkCounters,
    last_episode: Option<Episode>,
}

/// Run the live loop.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let spec: RobotSpec = args.robot.parse()?;
    let exp = Experiment::from_arg(&args.experiment)?;
    let seed = args.seed.or(exp.seed).unwrap_or(DEFAULT_SEED);
    if args.episodes == 0 {
        bail!("--episodes 0: use at least 1 episode");
    }
    if args.faults.is_some() && !matches!(spec, RobotSpec::Sim { .. }) {
        bail!("--faults needs --robot sim: the emulator injects the faults on its own link (a real robot runs on the link it has)");
    }
    if !(args.time_scale >= 0.0 && args.time_scale.is_finite()) {
        bail!(
            "--time-scale {}: use 1 for real time or 0 for fast mode",
            args.time_scale
        );
    }
    if args.watchdog_ms == 0 {
        bail!("--watchdog-ms 0: use a period of at least 1 ms (500 is a good default)");
    }
    prepare_dir(&args.out)?;
    let log_path = args.out.join("trajectory.jsonl");
    let log =
        File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let is_sim = matches!(spec, RobotSpec::Sim { .. });
    let truth_log = if is_sim {
        let p = args.out.join("truth.jsonl");
        Some(File::create(&p).with_context(|| format!("cannot create {}", p.display()))?)
    } else {
        None
    };
    let mut st = State {
        dir: args.out.clone(),
        log,
        truth_log,
        started: Instant::now(),
        episodes: vec![],
        records: vec![],
        truth: vec![],
        latencies: vec![],
        device: None,
        link: LinkCounters::default(),
        last_episode: None,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = rt.block_on(drive(&args, &spec, &exp, seed, &mut st));
    let interrupted = matches!(result, Ok(End::Interrupted));
    // Files are completed whatever happened; an error is reported after that.
    finish(&args, &exp, seed, &st, interrupted, is_sim)?;
    match result {
        Ok(End::Finished) => Ok(ExitCode::SUCCESS),
        Ok(End::Interrupted) => {
            eprintln!(
                "lad run: interrupted; motors stopped, files in {} are complete",
                args.out.display()
            );
            Ok(ExitCode::from(130))
        }
        Err(e) => Err(e.context(format!(
            "run stopped; files in {} are valid up to the last completed step",
            args.out.display()
        ))),
    }
}

/// Write the emulator's world for an episode: the experiment's physics (or the world file
/// given as `sim:WORLD.toml`, which wins) plus this episode's obstacles, starting at the
/// experiment's start pose; exactly what batch mode simulates.
fn write_world(
    dir: &Path,
    exp: &Experiment,
    user_world: Option<&Path>,
    episode: &Episode,
) -> anyhow::Result<PathBuf> {
    let mut world = match user_world {
        Some(p) => {
            let mut w = sim_device::world::load(p)?;
            w.start = sim_device::Pose::new(exp.start.x, exp.start.y, exp.start.theta);
            w
        }
        None => base_world(exp)?,
    };
    world.obstacles.extend(
        episode
            .obstacles
            .iter()
            .map(|d| sim_device::physics::Obstacle::Disc {
                x: d.x,
                y: d.y,
                r: d.r,
            }),
    );
    let path = dir.join(".world.toml");
    std::fs::write(&path, sim_device::world::to_toml(&world))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

async fn drive(
    args: &Args,
    spec: &RobotSpec,
    exp: &Experiment,
    seed: u64,
    st: &mut State,
) -> anyhow::Result<End> {
    use tokio::signal::unix::{signal, SignalKind};
    // Installed once, up front, so a signal between two steps is not lost.
    let mut sigint = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut sigterm = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let config = exp.engine_config();
    // Progress redraws one line in place, so only on a terminal.
    let tty = !args.quiet && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut conn: Option<Connection> = None;
    for index in 0..args.episodes {
        let episode = exp.episode(seed, index);
        st.last_episode = Some(episode.clone());
        let truth_tmp = st.dir.join(".truth-episode.jsonl");
        // The emulator is started afresh for each episode with that episode's world (its
        // obstacles depend on the goal); a real robot keeps its link and starts where it stands.
        if matches!(spec, RobotSpec::Sim { .. }) || conn.is_none() {
            if let Some(mut old) = conn.take() {
                save_link(st, &mut old);
            }
            let sim = SimOptions {
                time_scale: args.time_scale,
                seed: episode.sim_seed,
                truth_log: Some(truth_tmp.clone()),
                faults: args.faults.map(|f| FaultConfig {
                    seed: f.seed.wrapping_add(u64::from(index)),
                    ..f
                }),
                ..SimOptions::default()
            };
            let spec = match spec {
                RobotSpec::Sim { world } => RobotSpec::Sim {
                    world: Some(write_world(&st.dir, exp, world.as_deref(), &episode)?),
                },
                other => other.clone(),
            };
            let mut c = spec.connect(&sim, LinkConfig::default())?;
            let info = c.client.hello().await.map_err(|e| link_error(e, &c))?;
            if !args.quiet {
                eprintln!(
                    "lad run: {} '{}' firmware {} on {}",
                    kind(&info),
                    info.name,
                    info.firmware,
                    c.path.display()
                );
            }
            st.device = Some(info);
            c.client
                .arm(args.watchdog_ms)
                .await
                .map_err(|e| link_error(e, &c))?;
            conn = Some(c);
        }
        let Some(c) = conn.as_mut() else {
            bail!("no connection")
        };
        let start = c.client.report().await?;
        let mut engine = Engine::new(&config, &episode.setup);
        let mut motion = engine.start((start.left, start.right));
        let mut last_progress = Instant::now();
        st.records.clear();
        st.truth.clear();
        let outcome = loop {
            let sent = Instant::now();
            let result = tokio::select! {
                r = c.client.move_wheels(motion.left, motion.right, motion.speed) => Some(r),
                _ = sigint.recv() => None,
                _ = sigterm.recv() => None,
            };
            let report = match result {
                Some(Ok(r)) => r,
                Some(Err(e)) => {
                    record_episode(st, &engine, &episode);
                    save_link(st, c);
                    return Err(link_error(e, c));
                }
                None => {
                    // Stop first: the robot must not run on. The abandoned Move's late reply is
                    // dropped by the link as unmatched.
                    let _ = tokio::time::timeout(Duration::from_millis(500), c.client.stop()).await;
                    record_episode(st, &engine, &episode);
                    save_link(st, c);
                    return Ok(End::Interrupted);
                }
            };
            let latency = sent.elapsed();
            if report.state == MotionState::WatchdogTripped {
                record_episode(st, &engine, &episode);
                save_link(st, c);
                bail!("the device's watchdog tripped: lad was too slow to keep it fed (raise --watchdog-ms)");
            }
            let step = engine.on_motion_done(
                (report.left, report.right),
                report.state == MotionState::Stalled,
            );
            let line = Line {
                record: &step.record,
                device_time_us: report.time_us,
                host_time_us: st.started.elapsed().as_micros() as u64,
                latency_us: latency.as_micros() as u64,
            };
            let mut text = serde_json::to_string(&line).context("encoding a trajectory line")?;
            text.push('\n');
            // One write per line, straight to the file: after a crash the log is valid up to
            // the last completed step.
            st.log
                .write_all(text.as_bytes())
                .context("writing trajectory.jsonl")?;
            st.records.push(step.record);
            st.latencies.push(latency.as_secs_f64() * 1e6);
            if tty && last_progress.elapsed() > Duration::from_millis(250) {
                last_progress = Instant::now();
                eprint!(
                    "\r\x1b[Kepisode {index}: step {} distance {:.1} cm",
                    step.record.step, step.record.distance
                );
            }
            match step.next {
                Next::Move(m) => motion = m,
                Next::Done(o) => break o,
            }
        };
        record_episode(st, &engine, &episode);
        collect_truth(st, &truth_tmp, index)?;
        if tty {
            eprint!("\r\x1b[K");
        }
        if !args.quiet {
            eprintln!(
                "episode {index}: {} after {} steps, {:.2} cm from the goal",
                match outcome {
                    Outcome::Reached => "reached",
                    Outcome::GaveUp => "gave up",
                    Outcome::Stalled => "stalled",
                },
                engine.steps(),
                engine.distance()
            );
        }
    }
    if let Some(c) = conn.as_mut() {
        let _ = c.client.stop().await;
        save_link(st, c);
    }
    Ok(End::Finished)
}

fn kind(info: &DeviceInfo) -> &'static str {
    match info.kind {
        lad_protocol::DeviceKind::Emulator => "emulator",
        lad_protocol::DeviceKind::Nxt => "NXT",
        lad_protocol::DeviceKind::Custom => "device",
    }
}

fn link_error(e: ClientError, c: &Connection) -> anyhow::Error {
    let path = c.path.display();
    match e {
        ClientError::Disconnected => anyhow::anyhow!("the robot on {path} disconnected (unplugged, powered off, or the emulator died)"),
        ClientError::Timeout { command, attempts } => anyhow::anyhow!(
            "the robot on {path} did not answer {command} after {attempts} attempts: is it a lad protocol device, powered and at this baud rate?"
        ),
        ClientError::Device(code @ lad_protocol::ErrorCode::VersionMismatch { .. }) => {
            anyhow::anyhow!("{code}: update the robot's firmware or lad so both speak the same version")
        }
        other => anyhow::anyhow!("robot on {path}: {other}"),
    }
}

fn record_episode(st: &mut State, engine: &Engine, episode: &Episode) {
    st.episodes.push(EpisodeSummary {
        episode: episode.setup.episode,
        goal: episode.setup.goal,
        outcome: engine.outcome(),
        reached: engine.outcome() == Some(Outcome::Reached),
        steps: engine.steps(),
        final_distance: engine.distance(),
    });
}

/// Add a connection's counters to the run's; call once per connection, as it is retired (it
/// stops the emulator, to collect what its fault injector did).
fn save_link(st: &mut State, c: &mut Connection) {
    if let Some(f) = c.emulator.take().and_then(|e| e.stop()) {
        st.link.injected.get_or_insert_default().add(&f);
    }
    let s = c.client.stats();
    st.link.requests += s.requests;
    st.link.retransmitted += s.retransmitted;
    st.link.timeouts += s.timeouts;
    st.link.corrupt += s.corrupt;
    st.link.unmatched += s.unmatched;
    st.link.bytes_sent += s.bytes_sent;
    st.link.bytes_received += s.bytes_received;
}

/// Move the emulator's truth log for this episode into `truth.jsonl`, tagging each line.
fn collect_truth(st: &mut State, tmp: &Path, episode: u32) -> anyhow::Result<()> {
    let Some(out) = st.truth_log.as_mut() else {
        return Ok(());
    };
    let Ok(text) = std::fs::read_to_string(tmp) else {
        return Ok(());
    };
    st.truth.clear();
    for line in text.lines() {
        let Ok(mut v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if let (Some(x), Some(y)) = (v["x"].as_f64(), v["y"].as_f64()) {
            st.truth.push([x, y]);
        }
        v["episode"] = episode.into();
        writeln!(out, "{v}").context("writing truth.jsonl")?;
    }
    let _ = std::fs::remove_file(tmp);
    Ok(())
}

fn finish(
    args: &Args,
    exp: &Experiment,
    seed: u64,
    st: &State,
    interrupted: bool,
    is_sim: bool,
) -> anyhow::Result<()> {
    let dir = &args.out;
    let _ = std::fs::remove_file(dir.join(".world.toml"));
    let steps: u32 = st.episodes.iter().map(|e| e.steps).sum();
    let wall = st.started.elapsed().as_secs_f64();
    let mut link = st.link;
    link.bytes_per_step = if steps > 0 {
        (link.bytes_sent + link.bytes_received) as f64 / f64::from(steps)
    } else {
        0.0
    };
    let summary = Summary {
        lad_version: env!("CARGO_PKG_VERSION"),
        robot: &args.robot,
        device: st.device.as_ref(),
        experiment: exp,
        seed,
        time_scale: is_sim.then_some(args.time_scale),
        interrupted,
        reached: !st.episodes.is_empty() && st.episodes.iter().all(|e| e.reached),
        steps,
        final_distance: st.episodes.last().map_or(f64::NAN, |e| e.final_distance),
        episodes: st.episodes.clone(),
        wall_time_s: wall,
        steps_per_second: if wall > 0.0 {
            f64::from(steps) / wall
        } else {
            0.0
        },
        step_latency_us: Stats::of(st.latencies.iter().copied()),
        link,
        peak_rss_kb: lad::resources::peak_rss_kb(),
    };
    let json = serde_json::to_string_pretty(&summary).context("encoding summary.json")?;
    write(dir, "summary.json", json + "\n")?;
    // Pictures of the last episode, paper style.
    if let Some(ep) = &st.last_episode {
        let path: Vec<[f64; 2]> = st.records.iter().map(|r| [r.pose.x, r.pose.y]).collect();
        let title = format!(
            "experiment {} (seed {seed}, episode {}): {} steps",
            exp.name,
            ep.setup.episode,
            st.records.len()
        );
        let truth = (!st.truth.is_empty()).then_some(st.truth.as_slice());
        let svg = plot::trajectory_svg(&plot::Trajectory {
            title: &title,
            start: ep.setup.start,
            path: &path,
            true_path: truth,
            goal: ep.setup.goal,
            tolerance: exp.tolerance,
            obstacles: &ep.obstacles,
            robot_radius: exp.robot_radius,
        });
        write(dir, "trajectory.svg", svg)?;
        let probs: Vec<_> = st.records.iter().map(|r| r.probabilities).collect();
        write(
            dir,
            "probabilities.svg",
            plot::probabilities_svg(&title, &probs),
        )?;
    }
    Ok(())
}
