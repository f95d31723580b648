//! Benchmark: the site tracker per subject-frame, live and fixed-lag (0.2 s), beside per-frame
//! multilateration of the same frames, on one core.
//!
//! The built-in demo walk (20 s at 30 fps) through the simulator with the paper's noise is assembled into
//! frames once (the WiP benchmark's `demo_frames`, hence the `wip-runtime` feature); each run then steps
//! every frame through a fresh solver. Those frames carry no link quality, so the body in the paths
//! (`TrackerSettings::shadow`) is off by default; one more live run forces it on, at the cost it has on
//! radios that report quality. Median of `WIP_BENCH_RUNS`
//! (default 7) runs. `cargo bench --bench site_tracker`

use std::hint::black_box;
use std::time::Instant;
use wip_mocap::pipeline::bench::demo_frames;
use wip_mocap::pwd::PwdFrame;
use wip_mocap::skeleton::{Anchors, SensorLayout};
use wip_mocap::solve::{
    BodyShadow, MultilaterationSolver, ShadowUse, SiteTracker, Solver, TrackerMode, TrackerSettings,
};

fn time(frames: &[PwdFrame], runs: usize, make: impl Fn() -> Box<dyn Solver>) -> f64 {
    let mut per_frame: Vec<f64> = (0..runs)
        .map(|_| {
            let mut solver = make();
            let t0 = Instant::now();
            for f in frames {
                let _ = black_box(solver.step(0, black_box(f)));
            }
            black_box(solver.flush(0));
            t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64
        })
        .collect();
    per_frame.sort_by(f64::total_cmp);
    per_frame[per_frame.len() / 2]
}

fn main() {
    let runs: usize = std::env::var("WIP_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);
    let frames = demo_frames(&SensorLayout::feet(), &Anchors::square(3.0), 600, 0);
    let tracker = |mode: TrackerMode, shadow: ShadowUse| {
        move || -> Box<dyn Solver> {
            let settings = TrackerSettings {
                mode,
                shadow: BodyShadow {
                    when: shadow,
                    ..BodyShadow::default()
                },
                ..TrackerSettings::default()
            };
            Box::new(
                SiteTracker::new(SensorLayout::feet(), Anchors::square(3.0), settings)
                    .expect("default settings are valid"),
            )
        }
    };
    let auto = ShadowUse::WhereQualityReported;
    let live = time(&frames, runs, tracker(TrackerMode::Live, auto));
    let shadowed = time(&frames, runs, tracker(TrackerMode::Live, ShadowUse::On));
    let lag = time(
        &frames,
        runs,
        tracker(TrackerMode::FixedLag { delay_s: 0.2 }, auto),
    );
    let multilateration = time(&frames, runs, || {
        Box::new(MultilaterationSolver::new(
            SensorLayout::feet(),
            Anchors::square(3.0),
            8,
        ))
    });
    println!(
        "site tracker, {} frames, {runs} runs, median ms per subject-frame: live {live:.4}, live with the body in the paths {shadowed:.4}, fixed-lag 0.2 s {lag:.4}; per-frame multilateration {multilateration:.4} (live / multilateration {:.2}x)",
        frames.len(),
        live / multilateration
    );
}
