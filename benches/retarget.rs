//! Benchmark: humanoid retargeting (bone map applied, swing rotations, two-bone IK on four limbs) per
//! frame on one core, for the project's humanoid rig driven by the built-in demo walk.
//!
//! Median of `WIP_BENCH_RUNS` (default 7) runs over the whole 20 s clip. `cargo bench --bench retarget`

use std::hint::black_box;
use std::time::Instant;
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::motion::{ClipOptions, clip_from_bvh};
use wip_mocap::rig::RigSkeleton;
use wip_mocap::rig::generate::humanoid;
use wip_mocap::rig::retarget::{HumanoidMap, Retargeter};

fn main() {
    let runs: usize = std::env::var("WIP_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);
    let bytes = humanoid().to_glb().expect("the humanoid rig builds");
    let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").expect("it reads back");
    let map = HumanoidMap::for_rig(&sk, None, "humanoid.glb").expect("it maps");
    let rt = Retargeter::new(sk, map);
    let clip =
        clip_from_bvh(&demo_bvh(20.0), "demo", "<demo>", &ClipOptions::default()).expect("demo");
    let scale = rt.scale_for(clip.frame(0));
    let mut per_frame = Vec::new();
    for _ in 0..runs {
        let t0 = Instant::now();
        for f in 0..clip.frame_count() {
            black_box(rt.retarget(black_box(clip.frame(f)), scale));
        }
        per_frame.push(t0.elapsed().as_secs_f64() * 1e3 / clip.frame_count() as f64);
    }
    per_frame.sort_by(f64::total_cmp);
    println!(
        "humanoid retarget + limb IK: median {:.4} ms per frame ({} frames, {} runs)",
        per_frame[per_frame.len() / 2],
        clip.frame_count(),
        runs
    );
}
