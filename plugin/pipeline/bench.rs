//! The runtime benchmark behind `wip-mocap bench`: step latency for one subject, throughput for a batch
//! of subjects, and the bare `Session::run` time on the same inputs, so the runtime's own overhead is a
//! ratio measured side by side.

use crate::assemble::FrameAssembler;
use crate::motion::demo::demo_bvh;
use crate::motion::{ClipOptions, clip_from_bvh};
use crate::pwd::PwdFrame;
use crate::sim::{NoiseModel, SimConfig, simulate};
use crate::skeleton::{Anchors, SensorLayout};
use crate::solve::wip::{WipModel, WipOptions, WipSolver};
use crate::solve::{Solver, SubjectId};
use ort::value::TensorRef;
use serde::Serialize;
use std::time::Instant;

/// One backend's figures (the JSON objects of `wip-mocap bench --json`).
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    /// `onnxruntime` or `tract`.
    pub backend: String,
    /// Backend details (library and version).
    pub backend_detail: String,
    /// The model file.
    pub model: String,
    /// Intra-op threads.
    pub threads: usize,
    /// Timed steps per measurement.
    pub steps: usize,
    /// One subject: median `WipSolver::step`, ms.
    pub step_ms_p50: f64,
    /// One subject: 99th percentile, ms.
    pub step_ms_p99: f64,
    /// One subject: median bare `Session::run` on a fixed input of the same shape, ms.
    pub session_run_ms_p50: f64,
    /// `step_ms_p50 / session_run_ms_p50 − 1`, in percent.
    pub runtime_overhead_pct: f64,
    /// Subjects batched in the throughput measurement.
    pub subjects: usize,
    /// Median batched `step_many` for all subjects, ms.
    pub batch_step_ms_p50: f64,
    /// Subject-frames solved per second in the batch (subjects / median batch step).
    pub subject_frames_per_s: f64,
}

/// Simulated frames of the built-in demo walk (paper noise), for benchmarks and tests.
pub fn demo_frames(
    layout: &SensorLayout,
    anchors: &Anchors,
    count: usize,
    seed: u64,
) -> Vec<PwdFrame> {
    let opts = ClipOptions {
        fps: Some(30.0),
        ..ClipOptions::default()
    };
    let seconds = (count as f64 / 30.0 + 1.0).max(2.0);
    let mut clip = clip_from_bvh(&demo_bvh(seconds), "demo-walk", "<demo>", &opts)
        .expect("the built-in demo motion converts");
    let c = anchors.centroid();
    clip.center_at(c.x, c.z);
    let samples = simulate(
        &clip,
        &SimConfig {
            layout: layout.clone(),
            anchors: anchors.clone(),
            noise: NoiseModel::parse("paper").expect("a known noise model"),
            seed,
        },
    );
    let mut asm = FrameAssembler::new(layout.sites.len(), anchors.clone(), 0.2);
    let mut next = 0;
    (0..count.min(clip.frame_count()))
        .map(|f| {
            let t = f as f64 / 30.0;
            while next < samples.len() && samples[next].t <= t + 1e-9 {
                asm.push(&samples[next])
                    .expect("simulated samples are valid");
                next += 1;
            }
            asm.frame_at(t + 1e-9)
        })
        .collect()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// Runs the benchmark for one model on the process's backend.
pub fn run(
    model: &WipModel,
    layout: SensorLayout,
    mut opts: WipOptions,
    subjects: usize,
    steps: usize,
) -> Result<BenchResult, String> {
    let subjects = subjects.max(1);
    let steps = steps.max(10);
    opts.threads = opts.threads.max(1);
    let mut solver =
        WipSolver::new(model, layout.clone(), opts.clone()).map_err(|e| e.to_string())?;
    let warmup = 20;
    let frames = demo_frames(&layout, &opts.anchors, steps + warmup + 3 * subjects, 7);
    let frame = |k: usize| &frames[k % frames.len()];

    // One subject, and the bare `Session::run` on a fixed input of the same shape, interleaved step by
    // step so that both see the same machine load.
    let c = model.contract.clone();
    let (w, n, m) = (c.window, c.nodes(), c.measured());
    let prev = vec![0.5f32; w * n * n];
    let meas = vec![0.5f32; w * m * m];
    let mask = vec![1.0f32; w * m * m];
    let pos = vec![0.5f32; w * m * 3];
    let avail = vec![1.0f32; w * m];
    let mut step_ms = Vec::with_capacity(steps);
    let mut bare_ms = Vec::with_capacity(steps);
    for k in 0..steps + warmup {
        let t0 = Instant::now();
        solver.step(0, frame(k)).map_err(|e| e.to_string())?;
        let step = t0.elapsed().as_secs_f64() * 1e3;
        let session = solver.session_mut();
        let t0 = Instant::now();
        let inputs = ort::inputs![
            "prev_pwd" => TensorRef::from_array_view(([1, w, n, n], &prev[..])).map_err(|e| e.to_string())?,
            "meas_pwd" => TensorRef::from_array_view(([1, w, m, m], &meas[..])).map_err(|e| e.to_string())?,
            "meas_mask" => TensorRef::from_array_view(([1, w, m, m], &mask[..])).map_err(|e| e.to_string())?,
            "meas_pos" => TensorRef::from_array_view(([1, w, m, 3], &pos[..])).map_err(|e| e.to_string())?,
            "meas_avail" => TensorRef::from_array_view(([1, w, m], &avail[..])).map_err(|e| e.to_string())?,
        ];
        drop(session.run(inputs).map_err(|e| e.to_string())?);
        let bare = t0.elapsed().as_secs_f64() * 1e3;
        if k >= warmup {
            step_ms.push(step);
            bare_ms.push(bare);
        }
    }
    let (step_ms, bare_ms) = (sorted(step_ms), sorted(bare_ms));

    // Many subjects in one batched run.
    for s in 0..subjects {
        solver.reset(s as SubjectId);
    }
    let mut batch_ms = Vec::with_capacity(steps);
    for k in 0..steps + warmup {
        let batch: Vec<(SubjectId, &PwdFrame)> = (0..subjects)
            .map(|s| (s as SubjectId, frame(k + 3 * s)))
            .collect();
        let t0 = Instant::now();
        let results = solver.step_many(&batch);
        if k >= warmup {
            batch_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        if let Some(Err(e)) = results.into_iter().find(|r| r.is_err()) {
            return Err(e.to_string());
        }
    }
    let batch_ms = sorted(batch_ms);
    let (p50, bare50, batch50) = (
        percentile(&step_ms, 0.5),
        percentile(&bare_ms, 0.5),
        percentile(&batch_ms, 0.5),
    );
    Ok(BenchResult {
        backend: solver.backend().name().into(),
        backend_detail: solver.backend().describe(),
        model: model.name(),
        threads: opts.threads,
        steps,
        step_ms_p50: p50,
        step_ms_p99: percentile(&step_ms, 0.99),
        session_run_ms_p50: bare50,
        runtime_overhead_pct: (p50 / bare50 - 1.0) * 100.0,
        subjects,
        batch_step_ms_p50: batch50,
        subject_frames_per_s: subjects as f64 / (batch50 / 1e3),
    })
}
