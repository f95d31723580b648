//! `wip-mocap stream`: a live source → a solver → VMC and VRChat OSC over UDP, with the send rate and the
//! source's health printed while it runs.

use crate::args::{Feet, RuntimeArgs, make_solver, measured_config};
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use wip_mocap::assemble::{FrameAssembler, FrameClock, SampleError};
use wip_mocap::device::setup::{CaptureSetup, Router};
use wip_mocap::device::{self, SourceMessage, SourceSpec, SourceStatus};
use wip_mocap::skeleton::LayoutRegistry;
use wip_mocap::solve::{Reconstructs, SolveError};
use wip_mocap::stream::{
    PoseStreamer, StreamSettings, StreamStats, VMC_DEFAULT_PORT, VRCHAT_DEFAULT_PORT,
    VrchatTracker, VrchatTrackers, parse_target,
};

/// Flags of `wip-mocap stream`.
#[derive(Args)]
pub(crate) struct StreamArgs {
    /// Source URI, e.g. `cdp://239.255.76.67:7667`, `nlink:///dev/ttyUSB0`, `replay://take.csv` or
    /// `sim://demo`.
    #[arg(long)]
    source: String,
    /// Capture setup (TOML) naming which device sits where; the simulator implies its own.
    #[arg(long, visible_alias = "rig")]
    setup: Option<PathBuf>,
    /// The setup's subject to stream (its first by default).
    #[arg(long)]
    subject: Option<String>,
    /// A full-body solver: `wip` (the built-in WiP-H) or a WiP model file `PATH.onnx`.
    #[arg(long, default_value = "wip")]
    solver: String,
    /// Send VMC (OSC bundles) to HOST[:PORT]; the flag alone sends to 127.0.0.1:39539.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1")]
    vmc: Option<String>,
    /// Send VRChat OSC trackers to HOST[:PORT]; the flag alone sends to 127.0.0.1:9000.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1")]
    vrchat: Option<String>,
    /// VRChat's trackers: `all`, or any of hip, chest, feet, knees, elbows (and left_/right_ foot, knee,
    /// elbow). Fewer trackers let VRChat's IK absorb noise better.
    #[arg(long, default_value = "hip,feet")]
    vrchat_trackers: String,
    /// Do not send VRChat's head tracker (it aligns the two tracking spaces).
    #[arg(long)]
    no_vrchat_head: bool,
    /// Most frames per second sent.
    #[arg(long, default_value_t = 60.0)]
    rate: f64,
    /// Frames per second the ranges are assembled and solved at.
    #[arg(long, default_value_t = 30.0)]
    frame_rate: f64,
    /// Stop after this many seconds (wall clock); Ctrl-C stops too.
    #[arg(long)]
    seconds: Option<f64>,
    #[command(flatten)]
    runtime: RuntimeArgs,
}

/// How long without a sample before the subject counts as lost.
const LOST_AFTER: Duration = Duration::from_millis(500);

pub(crate) fn run_stream(a: StreamArgs) -> Result<(), String> {
    if let Some(s) = a.seconds
        && !(s > 0.0 && s.is_finite())
    {
        return Err(format!("--seconds must be positive, got {s}"));
    }
    if !(a.frame_rate.is_finite() && a.frame_rate >= 1.0) {
        return Err(format!(
            "--frame-rate must be at least 1, got {}",
            a.frame_rate
        ));
    }
    let settings = StreamSettings {
        vmc: a
            .vmc
            .as_deref()
            .map(|t| parse_target(t, VMC_DEFAULT_PORT))
            .transpose()
            .map_err(|e| e.to_string())?,
        vrchat: a
            .vrchat
            .as_deref()
            .map(|t| parse_target(t, VRCHAT_DEFAULT_PORT))
            .transpose()
            .map_err(|e| e.to_string())?,
        vrchat_trackers: VrchatTrackers {
            trackers: VrchatTracker::parse_list(&a.vrchat_trackers)?,
            head: !a.no_vrchat_head,
        },
        rate_hz: a.rate,
    };
    if settings.vmc.is_none() && settings.vrchat.is_none() {
        return Err("stream needs a target: --vmc [HOST:PORT] and/or --vrchat [HOST:PORT]".into());
    }
    let mut streamer = PoseStreamer::new(&settings).map_err(|e| e.to_string())?;

    let layouts = LayoutRegistry::default();
    let spec = SourceSpec::parse(&a.source)?;
    let setup = match &a.setup {
        Some(p) => CaptureSetup::read(p, &layouts).map_err(|e| e.to_string())?,
        None => spec.implied_setup(&layouts).ok_or_else(|| {
            format!(
                "{}: this source does not say which device sits where; give --setup SETUP.toml",
                a.source
            )
        })?,
    };
    let k = match &a.subject {
        Some(name) => setup
            .subjects
            .iter()
            .position(|s| &s.name == name)
            .ok_or_else(|| {
                format!(
                    "no subject `{name}` in the setup (it has {})",
                    setup
                        .subjects
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?,
        None if setup.subjects.is_empty() => return Err("the setup has no subject".into()),
        None => 0,
    };
    let subject = &setup.subjects[k];
    let cfg = measured_config(subject.layout.clone(), setup.anchors.clone());
    let mut solver = make_solver(&a.solver, &cfg, &a.runtime, &Feet::human(&cfg.layout))?;
    if solver.reconstructs() != Reconstructs::FullBody {
        return Err(format!(
            "--solver {}: streaming drives a whole humanoid and needs a full-body solver (wip, or a WiP-H model file)",
            a.solver
        ));
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())
            .map_err(|e| format!("cannot install the signal handler: {e}"))?;
    }
    let source = device::open_source(&a.source, device::DEFAULT_CAPACITY)?;
    let mut router = Router::new(&setup);
    let mut assembler = FrameAssembler::new(subject.layout.sites.len(), setup.anchors.clone(), 0.2)
        .with_bounds(setup.bounds(k));
    let mut clock = FrameClock::new(a.frame_rate);
    let targets: Vec<String> = [
        settings.vmc.map(|t| format!("VMC to {t}")),
        settings.vrchat.map(|t| format!("VRChat trackers to {t}")),
    ]
    .into_iter()
    .flatten()
    .collect();
    eprintln!(
        "streaming subject `{}` of {} through {} as {} (at most {} frames/s; Ctrl-C stops)",
        subject.name,
        a.source,
        solver.name(),
        targets.join(" and "),
        a.rate
    );

    let started = Instant::now();
    let mut last_heard = Instant::now();
    let mut newest_t: Option<f64> = None;
    let mut report = Report::new();
    let mut finished = false;
    let (mut rejected, mut rate_limited, mut failed, mut frames_skipped) = (0u64, 0u64, 0u64, 0u64);
    while !stop.load(Ordering::Relaxed)
        && a.seconds
            .is_none_or(|s| started.elapsed().as_secs_f64() < s)
        && !finished
    {
        let mut heard = false;
        match source.rx.recv_timeout(Duration::from_millis(10)) {
            Ok(SourceMessage::Sample(s)) => {
                let mut push = |si: usize, rs: wip_mocap::sim::RangeSample| {
                    if si != k {
                        return;
                    }
                    if newest_t.is_some_and(|t| rs.t < t - 1.0) {
                        // The data clock jumped back (a replay looped): start assembly afresh.
                        assembler = FrameAssembler::new(
                            subject.layout.sites.len(),
                            setup.anchors.clone(),
                            0.2,
                        )
                        .with_bounds(setup.bounds(k));
                        clock = FrameClock::new(a.frame_rate);
                        newest_t = None;
                        solver.reset(0);
                        streamer.reset();
                    }
                    newest_t = Some(newest_t.map_or(rs.t, |t| t.max(rs.t)));
                    match assembler.push(&rs) {
                        Ok(()) => {}
                        Err(SampleError::RateLimited { .. }) => rate_limited += 1,
                        Err(_) => rejected += 1,
                    }
                    heard = true;
                };
                router.route(&s, &mut push);
            }
            Ok(SourceMessage::Status(SourceStatus::Finished)) => finished = true,
            Ok(SourceMessage::Status(status)) => eprintln!("event: {status:?}"),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => finished = true,
        }
        if heard {
            last_heard = Instant::now();
            if let Some(now) = newest_t {
                let (due, skipped) = clock.due(now, 4);
                frames_skipped += skipped;
                for t in due {
                    match solver.step(0, &assembler.frame_at(t + 1e-9)) {
                        Ok(pose) => {
                            streamer.push(pose.t, Some(&pose));
                        }
                        Err(SolveError::Delayed { .. }) => {}
                        Err(e) => {
                            failed += 1;
                            report.last_error = Some(e.to_string());
                            streamer.push(t, None);
                        }
                    }
                }
            }
        } else if let Some(t) = newest_t
            && last_heard.elapsed() > LOST_AFTER
        {
            // Silence: receivers hear that tracking is lost, at the stream's rate, on a clock that goes on.
            streamer.push(t + last_heard.elapsed().as_secs_f64(), None);
        }
        if report.due() {
            let c = source.counters.snapshot();
            report.print(
                &streamer.stats(),
                &format!(
                    "source: {} packets, {} malformed, {} lost in transit, {} reconnects; {} ranges rejected, {} rate-limited; {} frames failed, {} skipped",
                    c.packets, c.malformed, c.lost_packets, c.reconnects, rejected, rate_limited, failed, frames_skipped
                ),
            );
        }
    }
    for pose in solver.flush(0) {
        streamer.push(pose.t, Some(&pose));
    }
    let s = streamer.stats();
    eprintln!(
        "stopped after {:.1} s: {} frames sent, {} as tracking lost, {} poses refused{}",
        started.elapsed().as_secs_f64(),
        s.frames_sent,
        s.frames_lost,
        s.poses_refused,
        s.last_refusal
            .map(|r| format!(" (last: {r})"))
            .unwrap_or_default()
    );
    for (name, t) in [("VMC", &s.vmc), ("VRChat", &s.vrchat)] {
        if let Some(t) = t {
            eprintln!(
                "{name}: {} datagrams, {} bytes, {} failed{}",
                t.datagrams,
                t.bytes,
                t.failed,
                t.last_error
                    .as_ref()
                    .map(|e| format!(" (last: {e})"))
                    .unwrap_or_default()
            );
        }
    }
    if let Some(e) = report.last_error {
        eprintln!("last solver error: {e}");
    }
    Ok(())
}

/// Once a second: what went out since the last line.
struct Report {
    last: Instant,
    last_stats: StreamStats,
    last_error: Option<String>,
}

impl Report {
    fn new() -> Self {
        Self {
            last: Instant::now(),
            last_stats: StreamStats::default(),
            last_error: None,
        }
    }

    fn due(&self) -> bool {
        self.last.elapsed() >= Duration::from_secs(1)
    }

    fn print(&mut self, now: &StreamStats, health: &str) {
        let dt = self.last.elapsed().as_secs_f64();
        let rate = |a: u64, b: u64| (a - b) as f64 / dt;
        let mut parts = vec![format!(
            "{:.1} frames/s sent, {:.1} lost",
            rate(now.frames_sent, self.last_stats.frames_sent),
            rate(now.frames_lost, self.last_stats.frames_lost)
        )];
        for (name, t, t0) in [
            ("VMC", &now.vmc, &self.last_stats.vmc),
            ("VRChat", &now.vrchat, &self.last_stats.vrchat),
        ] {
            if let Some(t) = t {
                let t0 = t0.clone().unwrap_or_default();
                parts.push(format!(
                    "{name} {:.0} datagrams/s, {:.1} KB/s, {} failed",
                    rate(t.datagrams, t0.datagrams),
                    rate(t.bytes, t0.bytes) / 1000.0,
                    t.failed
                ));
            }
        }
        eprintln!("{}; {health}", parts.join("; "));
        self.last = Instant::now();
        self.last_stats = now.clone();
    }
}
