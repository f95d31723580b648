//! The core pipeline in a few lines, without the CLI: the built-in demo walk → simulated UWB with the
//! realistic noise model → frame assembly at 30 Hz → MDS + Procrustes → error per second of motion.
//!
//! `cargo run --example simulate_and_solve`

use wip_mocap::assemble::FrameAssembler;
use wip_mocap::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh};
use wip_mocap::sim::{NoiseModel, SimConfig, simulate};
use wip_mocap::skeleton::{Anchors, SensorLayout};
use wip_mocap::solve::{MdsProcrustes, Solver};

fn main() {
    let layout = SensorLayout::feet();
    let anchors = Anchors::square(3.0);
    let mut clip = clip_from_bvh(&demo_bvh(10.0), "demo", "<demo>", &ClipOptions::default())
        .expect("demo converts");
    let c = anchors.centroid();
    clip.center_at(c.x, c.z);

    let cfg = SimConfig {
        layout: layout.clone(),
        anchors: anchors.clone(),
        noise: NoiseModel::parse("realistic").unwrap(),
        seed: 7,
    };
    let samples = simulate(&clip, &cfg);
    println!(
        "{} range samples over {:.1} s ({} pairs at ~25 Hz, with dropouts)",
        samples.len(),
        clip.seconds(),
        samples.len() as f64 / clip.seconds() / 25.0
    );

    let mut assembler = FrameAssembler::new(layout.sites.len(), anchors.clone(), 0.2);
    let mut solver = MdsProcrustes::new(layout.clone(), anchors);
    let mut next = 0;
    let mut err_sum = 0.0;
    let mut n = 0;
    for f in 0..clip.frame_count() {
        let t = f as f64 / clip.fps;
        while next < samples.len() && samples[next].t <= t {
            assembler
                .push(&samples[next])
                .expect("simulated samples are valid");
            next += 1;
        }
        let frame = assembler.frame_at(t);
        let Ok(pose) = solver.step(0, &frame) else {
            continue;
        };
        for s in &layout.sites {
            err_sum += (pose.joints[s.joint] - clip.frame(f)[s.joint]).length();
            n += 1;
        }
        if (f + 1) % 30 == 0 {
            println!(
                "t = {:>4.1} s  mean site error so far {:5.1} cm  confidence {:.2}  pairs {}/33",
                t,
                100.0 * err_sum / n as f64,
                pose.confidence,
                frame.measured_pairs()
            );
        }
    }
}
