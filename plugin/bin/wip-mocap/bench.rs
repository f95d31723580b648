//! `wip-mocap bench`: WiP runtime latency and throughput per backend, one child process each.

use clap::Args;
use std::path::PathBuf;
#[cfg(feature = "wip-runtime")]
use wip_mocap::skeleton::Anchors;

#[derive(Args)]
pub(crate) struct BenchArgs {
    /// Model: `wip` (built-in WiP-H), `wip-si`, or `PATH.onnx`.
    #[arg(long, default_value = "wip")]
    pub(crate) solver: String,
    /// Backend: all (each available backend, one process each), auto, onnxruntime, tract.
    #[arg(long, default_value = "all")]
    pub(crate) backend: String,
    /// Subjects batched in the throughput measurement.
    #[arg(long, default_value_t = 16)]
    pub(crate) subjects: usize,
    /// Timed steps per measurement.
    #[arg(long, default_value_t = 300)]
    pub(crate) steps: usize,
    /// Intra-op threads per inference.
    #[arg(long, default_value_t = 1)]
    pub(crate) threads: usize,
    /// What the network reads as the current frame's distances (the site tracker's by default), so the
    /// two can be timed side by side.
    #[arg(long, value_enum, default_value_t = crate::args::NetworkRanges::Track)]
    pub(crate) network_ranges: crate::args::NetworkRanges,
    /// Write the results as a JSON array here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
}

#[cfg(feature = "wip-runtime")]
pub(crate) fn run_bench(a: BenchArgs) -> Result<(), String> {
    use wip_mocap::pipeline::bench;
    use wip_mocap::solve::wip::{Backend, WipModel, WipOptions};
    let backends: Vec<&str> = match a.backend.as_str() {
        "all" => vec!["onnxruntime", "tract"],
        one => {
            Backend::parse(one)?;
            vec![one]
        }
    };
    let mut results: Vec<serde_json::Value> = Vec::new();
    if backends.len() > 1 {
        // ort's backend is process-global: each backend runs in a child process of its own.
        let exe = std::env::current_exe().map_err(|e| e.to_string())?;
        for b in backends {
            let dir = tempfile_path(&format!("bench-{b}.json"));
            let status = std::process::Command::new(&exe)
                .args(["bench", "--solver", &a.solver, "--backend", b])
                .args([
                    "--subjects",
                    &a.subjects.to_string(),
                    "--steps",
                    &a.steps.to_string(),
                ])
                .arg("--network-ranges")
                .arg(
                    clap::ValueEnum::to_possible_value(&a.network_ranges)
                        .expect("no variant is skipped")
                        .get_name(),
                )
                .args(["--threads", &a.threads.to_string(), "--json"])
                .arg(&dir)
                .status()
                .map_err(|e| e.to_string())?;
            if !status.success() {
                eprintln!("({b} unavailable: see above)");
                continue;
            }
            let text = std::fs::read_to_string(&dir).map_err(|e| e.to_string())?;
            let _ = std::fs::remove_file(&dir);
            let v: Vec<serde_json::Value> =
                serde_json::from_str(&text).map_err(|e| e.to_string())?;
            results.extend(v);
        }
        if results.is_empty() {
            return Err("no backend could run".into());
        }
    } else {
        let model = WipModel::open(&a.solver).map_err(|e| e.to_string())?;
        let layout = wip_mocap::skeleton::LayoutRegistry::default()
            .get(&model.contract.layout)
            .cloned()
            .unwrap_or_else(|_| wip_mocap::skeleton::SensorLayout::feet());
        let mut opts = WipOptions::new(Anchors::square(3.0));
        opts.backend = Backend::parse(backends[0])?;
        opts.threads = a.threads;
        opts.tracker_ranges = a.network_ranges == crate::args::NetworkRanges::Track;
        let r = bench::run(&model, layout, opts, a.subjects, a.steps)?;
        println!(
            "{:<12} {}: step p50 {:.3} ms  p99 {:.3} ms  (bare Session::run {:.3} ms, runtime {:+.1} %)  {} subjects batched: {:.3} ms/step = {:.0} subject-frames/s",
            r.backend,
            r.model,
            r.step_ms_p50,
            r.step_ms_p99,
            r.session_run_ms_p50,
            r.runtime_overhead_pct,
            r.subjects,
            r.batch_step_ms_p50,
            r.subject_frames_per_s
        );
        eprintln!(
            "  ({}; {} thread(s), {} steps)",
            r.backend_detail, r.threads, r.steps
        );
        results.push(serde_json::to_value(&r).map_err(|e| e.to_string())?);
    }
    if let Some(out) = a.json {
        let text = serde_json::to_string_pretty(&results).map_err(|e| e.to_string())?;
        std::fs::write(&out, text + "\n").map_err(|e| format!("{}: {e}", out.display()))?;
    }
    Ok(())
}

#[cfg(feature = "wip-runtime")]
pub(crate) fn tempfile_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("wip-mocap-{}-{name}", std::process::id()))
}

#[cfg(not(feature = "wip-runtime"))]
pub(crate) fn run_bench(_: BenchArgs) -> Result<(), String> {
    Err("bench measures the WiP runtime: build with the `wip-runtime` feature".into())
}
