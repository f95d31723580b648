//! Benchmark: load and evaluate one hour of 30 fps motion with MDS + Procrustes (paper noise).
//!
//! The motion is the built-in demo walk, written to a BVH file first so that parsing, forward kinematics,
//! skeleton mapping and resampling (60 → 30 fps) are all inside the timed region. Single-threaded: the
//! figure is for one core. Prints the median and the spread of `WIP_BENCH_RUNS` runs (default 5).
//!
//! `cargo bench --bench eval_hour`

use std::time::Instant;
use wip_mocap::motion::{ClipOptions, demo::demo_bvh, load_clip};
use wip_mocap::pipeline::eval::{EvalConfig, evaluate_clip};
use wip_mocap::sim::NoiseModel;
use wip_mocap::skeleton::{Anchors, SensorLayout};
use wip_mocap::solve::MdsProcrustes;

fn main() {
    let runs: usize = std::env::var("WIP_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("hour.bvh");
    demo_bvh(3600.0)
        .write(&path)
        .expect("write the benchmark BVH");
    let size_mb = std::fs::metadata(&path)
        .map(|m| m.len() as f64 / 1e6)
        .unwrap_or(0.0);
    let cfg = EvalConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        placement: wip_mocap::pipeline::eval::Placement::Centred,
        noise: NoiseModel::paper(),
        seed: 0,
        pair_timeout_s: 0.2,
    };
    let mut load_s = Vec::new();
    let mut eval_s = Vec::new();
    let mut total_s = Vec::new();
    let mut eee = 0.0;
    for _ in 0..runs {
        let t0 = Instant::now();
        let clip = load_clip(&path, &ClipOptions::default()).expect("load");
        let t1 = Instant::now();
        let mut mds = MdsProcrustes::new(cfg.layout.clone(), cfg.anchors.clone());
        let m = evaluate_clip(&clip, &mut mds, 0, &cfg);
        let t2 = Instant::now();
        assert_eq!(m.frames, 108_000);
        eee = m.eee.unwrap_or(f64::NAN);
        load_s.push((t1 - t0).as_secs_f64());
        eval_s.push((t2 - t1).as_secs_f64());
        total_s.push((t2 - t0).as_secs_f64());
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (min, max) = (
        total_s.iter().copied().fold(f64::INFINITY, f64::min),
        total_s.iter().copied().fold(0.0, f64::max),
    );
    println!(
        "eval_hour: 1 h of 30 fps motion ({size_mb:.0} MB BVH at 60 fps), MDS + Procrustes, paper noise, {runs} runs"
    );
    println!(
        "  load (parse + FK + map + resample)  median {:.3} s",
        med(&mut load_s)
    );
    println!(
        "  simulate + assemble + solve + metrics median {:.3} s",
        med(&mut eval_s)
    );
    println!(
        "  total                                median {:.3} s  (min {min:.3}, max {max:.3}; target < 10 s)",
        med(&mut total_s)
    );
    println!("  EEE {:.2} cm", eee * 100.0);
}
