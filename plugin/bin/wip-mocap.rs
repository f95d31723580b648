//! `wip-mocap`: the command-line tool over the engine-agnostic core.
//!
//! - `eval`: motion → simulated UWB → solver → metrics (table, and JSON with `--json`).
//! - `simulate`: motion → a recording of simulated ranges.
//! - `dataset build`: a BVH tree → one `.npz` for training.
//! - `demo`: writes the built-in demo motion as BVH.
//! - `record`: any source URI to a recording; `devices`: what UWB hardware answers.
//! - `rigs`: writes the project's own glTF rigs (humanoid, camel, donkey).
//! - `drive`: motion → simulated UWB → solver → retargeting + IK on a glTF rig → an animated `.glb`.
//! - `bench`: WiP runtime latency and throughput per backend (median, p99, batched subject-frames/s).
//!
//! Without `--motion`, `eval` and `simulate` use the built-in demo walk, so the tool works with no set-up.

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use wip_mocap::eval::{EvalConfig, ReportBuilder, evaluate_clip, joints_evaluated};
use wip_mocap::motion::dataset::{build_dataset, find_bvh_files, split_files};
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::motion::{
    Clip, ClipOptions, MapFile, Units, UpAxis, clip_from_bvh, load_clip, load_skeleton_clip,
};
use wip_mocap::pwd::node_names;
use wip_mocap::recording::RecordingWriter;
use wip_mocap::sim::{NoiseModel, SimConfig, simulate};
use wip_mocap::skeleton::{Anchors, LayoutRegistry, SensorLayout};
use wip_mocap::solve::{
    MdsProcrustes, MultilaterationSolver, SiteTracker, Solver, TrackerMode, TrackerSettings,
};

#[derive(Parser)]
#[command(
    name = "wip-mocap",
    version,
    about = "Motion capture from UWB pairwise distances"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate UWB ranges for motion, reconstruct it with a solver and report the metrics.
    Eval(EvalArgs),
    /// Simulate UWB ranges for a motion and write them as a recording (CSV).
    Simulate(SimulateArgs),
    /// Build training datasets.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Record a UWB source (cdp://, nlink://, serial://, replay://, sim://) to a recording (CSV).
    Record {
        /// Source URI, e.g. `cdp://239.255.76.67:7667?iface=192.168.1.10` or `sim://demo?noise=realistic`.
        #[arg(long)]
        source: String,
        /// Rig config (TOML) mapping device ids to sites and anchors; without it raw device ids are recorded.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        /// Stop after this many samples.
        #[arg(long)]
        samples: Option<u64>,
    },
    /// List serial ports and what answers on them, and listen for CDP on the default multicast group.
    Devices {
        /// Seconds to listen on each port and baud rate.
        #[arg(long, default_value_t = 0.5)]
        listen: f64,
    },
    /// Benchmark the WiP runtime: step latency (median, p99) for one subject and batched throughput.
    Bench(BenchArgs),
    /// Drive a humanoid glTF rig with a motion: simulated UWB → solver → retargeting with limb IK; writes
    /// the rig with the result as a glTF animation and a report.
    Drive(DriveArgs),
    /// Write the project's own skinned glTF rigs (humanoid, camel, donkey) as .glb files.
    Rigs {
        /// Output directory.
        #[arg(long, default_value = "assets/rigs")]
        out: PathBuf,
    },
    /// Write the built-in demo motion (a procedural walk) as a BVH file.
    Demo {
        /// Output BVH file.
        #[arg(long)]
        out: PathBuf,
        /// Duration in seconds.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
    },
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Convert a tree of BVH files into one .npz of SMPL-24 joint positions.
    Build {
        /// A BVH file or a directory searched recursively.
        #[arg(long)]
        motion: PathBuf,
        /// Output .npz file.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        conv: ConversionArgs,
        /// Validation share, as `val=0.1`.
        #[arg(long, default_value = "val=0.1")]
        split: String,
        /// Seed of the split.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(Args, Clone)]
struct ConversionArgs {
    /// Target frame rate.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Explicit skeleton map (TOML) for rigs the automatic mapping does not know.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Source units: auto, m, cm, in, cmu, or metres per unit.
    #[arg(long, default_value = "auto")]
    units: String,
    /// Source up axis: auto, y, z, x, -y, -z, -x.
    #[arg(long, default_value = "auto")]
    up: String,
}

/// The quadruped pipeline's options (with `--layout quadruped…`).
#[derive(Args, Clone)]
struct AnimalArgs {
    /// Quadrupeds: do not lock planted feet.
    #[arg(long)]
    no_foot_lock: bool,
    /// Quadrupeds: how far each frame moves towards the averaged gait cycle (0 = no averaging, 1 = the
    /// average).
    #[arg(long, default_value_t = 0.5)]
    gait_weight: f64,
}

impl AnimalArgs {
    fn options(&self) -> Result<wip_mocap::animal::eval::AnimalOptions, String> {
        if !(0.0..=1.0).contains(&self.gait_weight) {
            return Err(format!(
                "--gait-weight must be within 0..1, got {}",
                self.gait_weight
            ));
        }
        Ok(wip_mocap::animal::eval::AnimalOptions {
            lock: !self.no_foot_lock,
            gait_weight: self.gait_weight,
            ..Default::default()
        })
    }
}

#[derive(Args, Clone)]
struct SetupArgs {
    /// Sensor layout: feet or knees (humans), or `quadruped` with optional `+pelvis`, `+tail`, `+knees`
    /// (animals: found on the motion's own skeleton; WiP-SI measures the six sites of plain `quadruped`).
    #[arg(long, default_value = "feet")]
    layout: String,
    /// Noise model: clean, paper or realistic.
    #[arg(long, default_value = "paper")]
    noise: String,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Anchor spacing in metres (anchors at the origin, +X and +Z).
    #[arg(long, default_value_t = 3.0)]
    anchor_spacing: f64,
    /// Any triangle of floor anchors instead of `--anchor-spacing`'s right angle, as `X,ZX,ZZ`: anchor o
    /// at the origin, anchor x at (X, 0, 0), anchor z at (ZX, 0, ZZ), metres.
    #[arg(long, conflicts_with = "anchor_spacing")]
    anchors: Option<String>,
    /// A further anchor anywhere, as `X,Y,Z` metres (repeat for more): the site tracker and the geometric
    /// solvers range against it too, WiP keeps the three reference anchors. One lifted off the floor is
    /// what observes a site's height.
    #[arg(long = "extra-anchor", value_name = "X,Y,Z")]
    extra_anchors: Vec<String>,
    /// `standard`: each clip's mean pelvis over the anchors' centroid; `wide`: its first pelvis there, the
    /// rest of its path as recorded (a roaming take leaves the anchors behind).
    #[arg(long, default_value = "standard")]
    area: String,
}

#[derive(Args)]
struct EvalArgs {
    /// A BVH file or a directory of them; the built-in demo walk when absent.
    #[arg(long)]
    motion: Option<PathBuf>,
    /// Solver: `wip` (the built-in WiP-H model), `wip-si` (built-in WiP-SI), `track` (the site tracker,
    /// geometry only), `multilateration` (per-frame least squares), `mds`, or a WiP model file
    /// `PATH.onnx`; with a quadruped layout also `truth` (the true sites, to measure the pipeline after
    /// the solver alone).
    #[arg(long, default_value = "wip")]
    solver: String,
    #[command(flatten)]
    runtime: RuntimeArgs,
    #[command(flatten)]
    conv: ConversionArgs,
    #[command(flatten)]
    setup: SetupArgs,
    #[command(flatten)]
    animal: AnimalArgs,
    /// Evaluate only one side of the dataset split (`val` or `train`), chosen by the same rule as
    /// `dataset build --split val=F --seed S`.
    #[arg(long)]
    only_split: Option<String>,
    /// Validation share for `--only-split`, as `val=0.1`.
    #[arg(long, default_value = "val=0.1")]
    split: String,
    /// Seed of the split for `--only-split`.
    #[arg(long, default_value_t = 0)]
    split_seed: u64,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args, Clone)]
struct RuntimeArgs {
    /// WiP inference backend: auto (ONNX Runtime when found, else tract), onnxruntime, tract.
    #[arg(long, default_value = "auto")]
    backend: String,
    /// WiP pose smoothing: off; MIN_CUTOFF_HZ,BETA[,DERIVATIVE_CUTOFF_HZ] for the live One-Euro filter
    /// (beta in Hz per m/s); or fixed-lag[:DELAY_S] (default 0.2 s) to show each pose DELAY_S late as a
    /// smooth mean of the poses around it (smoother and more accurate; `eval` and `drive` measure each
    /// pose against the frame it shows).
    #[arg(long, default_value = "1,3")]
    smoothing: String,
    /// Measured-site fusion: `adaptive` (the default), `adaptive:FLOOR_M`, a fixed model site
    /// uncertainty in metres (e.g. 0.025), or off. Each pose's sensor sites are pulled towards where the
    /// ranges put them (`--fusion-measure`), weighed against the model's uncertainty: adaptive estimates
    /// it from how far the model's sites have lately been from the measurements (over 1 s, never below
    /// FLOOR_M, 0.025 by default).
    #[arg(long)]
    site_fusion: Option<String>,
    /// Where site fusion's measurements come from: `track` (the site tracker, with `--tracker`'s
    /// settings) or `multilateration` (each frame's own least squares).
    #[arg(long, default_value = "track")]
    fusion_measure: String,
    /// Site tracker settings, as `KEY=VALUE,...` over the tracker's defaults (`--solver track`) or over
    /// site fusion's faster-following ones (`TrackerSettings::for_fusion`, with a WiP solver): anchor_sigma,
    /// site_sigma (metres), root_accel, site_accel (m/s²), huber, nlos_huber, gate (normalised
    /// innovations), max_range (m), lost_after, coast_decay (s), reinit_after (frames). `--solver track`
    /// is live unless `--smoothing fixed-lag[:S]`.
    #[arg(long, default_value = "")]
    tracker: String,
}

#[derive(Args)]
struct DriveArgs {
    /// The rig (.glb with its buffer embedded).
    #[arg(long)]
    rig: PathBuf,
    /// A BVH file; the built-in demo walk when absent.
    #[arg(long)]
    motion: Option<PathBuf>,
    /// Explicit bone map for the rig (TOML, the skeleton map format) where names are not recognised.
    #[arg(long)]
    map: Option<PathBuf>,
    /// `truth` (the motion's own joints straight to IK), `wip`, or a WiP-H model `PATH.onnx`; for a
    /// quadruped layout also `mds` or `wip-si`.
    #[arg(long, default_value = "truth")]
    solver: String,
    #[command(flatten)]
    runtime: RuntimeArgs,
    #[command(flatten)]
    setup: SetupArgs,
    #[command(flatten)]
    animal: AnimalArgs,
    /// Frame rate of the motion and the animation.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Output .glb (the rig with one animation).
    #[arg(long)]
    out: PathBuf,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also write the motion as BVH here.
    #[arg(long)]
    bvh: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// Model: `wip` (built-in WiP-H), `wip-si`, or `PATH.onnx`.
    #[arg(long, default_value = "wip")]
    solver: String,
    /// Backend: all (each available backend, one process each), auto, onnxruntime, tract.
    #[arg(long, default_value = "all")]
    backend: String,
    /// Subjects batched in the throughput measurement.
    #[arg(long, default_value_t = 16)]
    subjects: usize,
    /// Timed steps per measurement.
    #[arg(long, default_value_t = 300)]
    steps: usize,
    /// Intra-op threads per inference.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Write the results as a JSON array here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct SimulateArgs {
    /// A BVH file; the built-in demo walk when absent.
    #[arg(long)]
    motion: Option<PathBuf>,
    /// Output recording (CSV).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    conv: ConversionArgs,
    #[command(flatten)]
    setup: SetupArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => run_eval(a),
        Command::Simulate(a) => run_simulate(a),
        Command::Dataset {
            command:
                DatasetCommand::Build {
                    motion,
                    out,
                    conv,
                    split,
                    seed,
                },
        } => run_dataset(&motion, &out, &conv, &split, seed),
        Command::Record {
            source,
            rig,
            out,
            seconds,
            samples,
        } => run_record(&source, rig.as_deref(), &out, seconds, samples),
        Command::Devices { listen } => run_devices(listen),
        Command::Bench(a) => run_bench(a),
        Command::Rigs { out } => run_rigs(&out),
        Command::Drive(a) => run_drive(a),
        Command::Demo { out, seconds } => {
            if !(seconds > 0.0 && seconds.is_finite()) {
                Err(format!("--seconds must be positive, got {seconds}"))
            } else {
                demo_bvh(seconds)
                    .write(&out)
                    .map_err(|e| e.to_string())
                    .map(|_| eprintln!("wrote {} ({seconds} s of demo walk)", out.display()))
            }
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn clip_options(c: &ConversionArgs) -> Result<ClipOptions, String> {
    if !(c.fps > 0.0 && c.fps.is_finite()) {
        return Err(format!("--fps must be positive, got {}", c.fps));
    }
    let map = c
        .map
        .as_deref()
        .map(MapFile::read)
        .transpose()
        .map_err(|e| e.to_string())?;
    Ok(ClipOptions {
        fps: Some(c.fps),
        units: Units::parse(&c.units)?,
        up: UpAxis::parse(&c.up)?,
        map,
    })
}

fn parse_split(s: &str) -> Result<f64, String> {
    let v = s
        .strip_prefix("val=")
        .ok_or_else(|| format!("--split must look like `val=0.1`, got `{s}`"))?;
    let f: f64 = v
        .parse()
        .map_err(|_| format!("--split: `{v}` is not a number"))?;
    if !(0.0..=1.0).contains(&f) {
        return Err(format!(
            "--split: the validation share must be within 0..1, got {f}"
        ));
    }
    Ok(f)
}

fn setup(s: &SetupArgs) -> Result<EvalConfig, String> {
    let layout = LayoutRegistry::default().get(&s.layout)?.clone();
    if !(s.anchor_spacing > 0.2 && s.anchor_spacing.is_finite()) {
        return Err(format!(
            "--anchor-spacing must be more than 0.2 m, got {}",
            s.anchor_spacing
        ));
    }
    let mut anchors = match &s.anchors {
        None => Anchors::square(s.anchor_spacing),
        Some(text) => parse_anchor_triangle(text)?,
    };
    for (k, text) in s.extra_anchors.iter().enumerate() {
        let v: Vec<f64> = text
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| {
                format!("--extra-anchor must be three numbers `X,Y,Z` (metres), got `{text}`")
            })?;
        let [x, y, z] = v[..] else {
            return Err(format!(
                "--extra-anchor must be three numbers `X,Y,Z` (metres), got {} in `{text}`",
                v.len()
            ));
        };
        anchors = anchors
            .with_extra(format!("anchor_{}", k + 3), glam::DVec3::new(x, y, z))
            .map_err(|e| format!("--extra-anchor `{text}`: {e}"))?;
    }
    Ok(EvalConfig {
        layout,
        anchors,
        placement: wip_mocap::eval::Placement::parse(&s.area)?,
        noise: NoiseModel::parse(&s.noise)?,
        seed: s.seed,
        pair_timeout_s: 0.2,
    })
}

/// `--anchors X,ZX,ZZ`: a floor triangle with every side at least 0.2 m.
fn parse_anchor_triangle(text: &str) -> Result<Anchors, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--anchors must be three numbers `X,ZX,ZZ` (metres), got `{text}`"))?;
    let [x, zx, zz] = v[..] else {
        return Err(format!(
            "--anchors must be three numbers `X,ZX,ZZ` (metres), got {} in `{text}`",
            v.len()
        ));
    };
    if !(x.is_finite() && zx.is_finite() && zz.is_finite()) {
        return Err(format!("--anchors: `{text}` is not finite"));
    }
    let a = Anchors::new(x, glam::DVec3::new(zx, 0.0, zz));
    a.validate()
        .map_err(|e| format!("--anchors `{text}`: {e}"))?;
    Ok(a)
}

fn make_solver(name: &str, cfg: &EvalConfig, rt: &RuntimeArgs) -> Result<Box<dyn Solver>, String> {
    match name {
        "mds" => Ok(Box::new(MdsProcrustes::new(
            cfg.layout.clone(),
            cfg.anchors.clone(),
        ))),
        "multilateration" => Ok(Box::new(MultilaterationSolver::new(
            cfg.layout.clone(),
            cfg.anchors.clone(),
            8,
        ))),
        "track" => {
            let mut settings = TrackerSettings::default().with_overrides(&rt.tracker)?;
            settings.mode = if rt.smoothing.trim().starts_with("fixed-lag") {
                TrackerMode::parse(&rt.smoothing)?
            } else {
                TrackerMode::Live
            };
            Ok(Box::new(SiteTracker::new(
                cfg.layout.clone(),
                cfg.anchors.clone(),
                settings,
            )?))
        }
        "wip" | "wip-h" | "wip-si" => make_wip(name, cfg, rt),
        other if other.ends_with(".onnx") => make_wip(name, cfg, rt),
        other => Err(format!(
            "unknown solver `{other}`: expected `wip`, `wip-si`, `track`, `multilateration`, `mds` or a WiP model file `PATH.onnx`"
        )),
    }
}

#[cfg(feature = "wip-runtime")]
fn make_wip(name: &str, cfg: &EvalConfig, rt: &RuntimeArgs) -> Result<Box<dyn Solver>, String> {
    use wip_mocap::solve::wip::{Backend, WipModel, WipOptions, WipSolver};
    let model = WipModel::open(name).map_err(|e| e.to_string())?;
    let mut opts = WipOptions::new(cfg.anchors.clone());
    opts.backend = Backend::parse(&rt.backend)?;
    opts.smoothing = wip_mocap::solve::smoothing::Smoothing::parse(&rt.smoothing)?;
    if let Some(fusion) = &rt.site_fusion {
        opts.site_fusion = wip_mocap::solve::site_fusion::SiteFusion::parse(fusion)?;
    }
    opts.site_tracker = match rt.fusion_measure.as_str() {
        "track" => Some(TrackerSettings::for_fusion().with_overrides(&rt.tracker)?),
        "multilateration" => None,
        other => {
            return Err(format!(
                "--fusion-measure must be `track` or `multilateration`, got `{other}`"
            ));
        }
    };
    let solver = WipSolver::new(&model, cfg.layout.clone(), opts).map_err(|e| e.to_string())?;
    eprintln!(
        "WiP model {} on {}",
        model.name(),
        solver.backend().describe()
    );
    Ok(Box::new(solver))
}

#[cfg(not(feature = "wip-runtime"))]
fn make_wip(name: &str, _: &EvalConfig, _: &RuntimeArgs) -> Result<Box<dyn Solver>, String> {
    Err(format!(
        "--solver {name}: this build has no WiP runtime (build with the `wip-runtime` feature); use --solver mds"
    ))
}

#[cfg(feature = "wip-runtime")]
fn run_bench(a: BenchArgs) -> Result<(), String> {
    use wip_mocap::solve::wip::{Backend, WipModel, WipOptions, bench};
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
fn tempfile_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("wip-mocap-{}-{name}", std::process::id()))
}

#[cfg(not(feature = "wip-runtime"))]
fn run_bench(_: BenchArgs) -> Result<(), String> {
    Err("bench measures the WiP runtime: build with the `wip-runtime` feature".into())
}

fn run_drive(a: DriveArgs) -> Result<(), String> {
    let conv = ConversionArgs {
        fps: a.fps,
        map: None,
        units: "auto".into(),
        up: "auto".into(),
    };
    let rig = std::fs::read(&a.rig).map_err(|e| format!("{}: {e}", a.rig.display()))?;
    let rig_name = a.rig.display().to_string();
    if a.setup.layout.starts_with("quadruped") {
        use wip_mocap::animal::QuadrupedSetup;
        use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
        if a.map.is_some() {
            return Err(
                "--map applies to humanoid rigs; quadruped parts are found by shape".into(),
            );
        }
        let clip = match &a.motion {
            Some(p) => animal_clip(p, &conv)?,
            None => {
                // The project's own procedural trot, on the rig itself.
                let sk = wip_mocap::rig::RigSkeleton::from_gltf(&rig, &rig_name)
                    .map_err(|e| e.to_string())?;
                let rt = wip_mocap::rig::quadruped::QuadrupedRetargeter::new(sk)?;
                procedural_clip(&rt, ProceduralGait::Trot, 10.0, a.fps)
            }
        };
        let opts = a.animal.options()?;
        let driven = if a.solver == "truth" {
            wip_mocap::rig::drive::drive_quadruped(
                &rig,
                &rig_name,
                &clip,
                &a.setup.layout,
                None,
                &opts,
            )?
        } else {
            let setup = QuadrupedSetup::for_clip(&clip, &a.setup.layout)?;
            let cfg = setup_for_layout(&a.setup, setup.layout.clone())?;
            let mut solver = make_solver(&a.solver, &cfg, &a.runtime)?;
            wip_mocap::rig::drive::drive_quadruped(
                &rig,
                &rig_name,
                &clip,
                &a.setup.layout,
                Some((solver.as_mut(), &cfg)),
                &opts,
            )?
        };
        return write_driven(&a, driven);
    }
    let opts = clip_options(&conv)?;
    let clip = match &a.motion {
        None => demo_clip(&opts),
        Some(p) => load_clip(p, &opts).map_err(|e| e.to_string())?,
    };
    let map = a
        .map
        .as_deref()
        .map(MapFile::read)
        .transpose()
        .map_err(|e| e.to_string())?;
    let driven = if a.solver == "truth" {
        wip_mocap::rig::drive::drive(&rig, &rig_name, map.as_ref(), &clip, None)?
    } else {
        let cfg = setup(&a.setup)?;
        let mut solver = make_solver(&a.solver, &cfg, &a.runtime)?;
        wip_mocap::rig::drive::drive(
            &rig,
            &rig_name,
            map.as_ref(),
            &clip,
            Some((solver.as_mut(), &cfg)),
        )?
    };
    write_driven(&a, driven)
}

fn write_driven(a: &DriveArgs, driven: wip_mocap::rig::drive::Driven) -> Result<(), String> {
    let report = driven.report;
    std::fs::write(&a.out, &driven.glb).map_err(|e| format!("{}: {e}", a.out.display()))?;
    if let Some(p) = &a.bvh {
        driven.bvh?.write(p).map_err(|e| e.to_string())?;
    }
    println!(
        "{}: {} frames on {} ({}, height {:.2}), solver {}: effector error {:.2} cm (max {:.2}; shift {:.2} cm), bone length change {:.4} %, foot skate {}, IK {:.4} ms/frame",
        a.out.display(),
        report.frames,
        report.rig,
        report.rig_family,
        report.rig_height_m,
        report.solver,
        report.effector_error_cm,
        report.effector_error_max_cm,
        report.effector_shift_cm,
        report.bone_length_change_pct,
        report
            .foot_skate_cm_s
            .map_or("n/a".to_string(), |v| format!("{v:.1} cm/s")),
        report.ik_ms_per_frame
    );
    if let Some(out) = &a.json {
        let text = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        std::fs::write(out, text + "\n").map_err(|e| format!("{}: {e}", out.display()))?;
    }
    Ok(())
}

fn run_rigs(out: &Path) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    for spec in wip_mocap::rig::generate::all() {
        let path = out.join(format!("{}.glb", spec.name));
        let bytes = spec.to_glb()?;
        std::fs::write(&path, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        eprintln!(
            "wrote {} ({} joints, {} bytes)",
            path.display(),
            spec.bones.len(),
            bytes.len()
        );
    }
    Ok(())
}

fn demo_clip(opts: &ClipOptions) -> Clip {
    clip_from_bvh(&demo_bvh(60.0), "demo-walk", "<demo>", opts)
        .expect("the built-in demo motion converts")
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

fn run_eval(a: EvalArgs) -> Result<(), String> {
    if a.setup.layout.starts_with("quadruped") {
        return run_eval_quadruped(a);
    }
    let opts = clip_options(&a.conv)?;
    let cfg = setup(&a.setup)?;
    let mut solver = make_solver(&a.solver, &cfg, &a.runtime)?;
    let mut report = ReportBuilder::default();
    let mut skipped = 0usize;
    let mut source = "built-in demo walk (60 s)".to_string();
    match &a.motion {
        None => {
            if a.only_split.is_some() {
                return Err("--only-split needs --motion".into());
            }
            let clip = demo_clip(&opts);
            report.add(evaluate_clip(&clip, solver.as_mut(), 0, &cfg), clip.fps);
        }
        Some(path) => {
            let mut files = find_bvh_files(path).map_err(|e| e.to_string())?;
            if let Some(which) = &a.only_split {
                let want_val = match which.as_str() {
                    "val" => true,
                    "train" => false,
                    other => {
                        return Err(format!(
                            "--only-split must be `val` or `train`, got `{other}`"
                        ));
                    }
                };
                let base = if path.is_dir() {
                    path.clone()
                } else {
                    path.parent().map(Path::to_path_buf).unwrap_or_default()
                };
                let rel: Vec<String> = files
                    .iter()
                    .map(|f| f.strip_prefix(&base).unwrap_or(f).display().to_string())
                    .collect();
                let val = split_files(&rel, parse_split(&a.split)?, a.split_seed);
                files = files
                    .into_iter()
                    .zip(val)
                    .filter(|(_, v)| *v == want_val)
                    .map(|(f, _)| f)
                    .collect();
                if files.is_empty() {
                    return Err(format!(
                        "no files in the `{which}` split of {}",
                        path.display()
                    ));
                }
            }
            source = format!("{} ({} files)", path.display(), files.len());
            let pb = bar(files.len(), "files");
            for (k, f) in files.iter().enumerate() {
                pb.set_message(
                    f.file_name()
                        .map(|n| n.to_string_lossy().to_string())
                        .unwrap_or_default(),
                );
                match load_clip(f, &opts) {
                    Ok(clip) => {
                        let mut c = cfg.clone();
                        c.seed = cfg.seed.wrapping_add(k as u64);
                        report.add(evaluate_clip(&clip, solver.as_mut(), 0, &c), clip.fps);
                    }
                    Err(e) => {
                        pb.suspend(|| eprintln!("warning: skipping {e}"));
                        skipped += 1;
                    }
                }
                pb.inc(1);
            }
            pb.finish_and_clear();
            if skipped > 0 {
                eprintln!("skipped {skipped} of {} files", files.len());
            }
            if skipped == files.len() {
                return Err(format!(
                    "none of the {} files under {} could be evaluated",
                    files.len(),
                    path.display()
                ));
            }
        }
    }
    let r = report.finish(
        solver.as_ref(),
        &cfg,
        skipped,
        joints_evaluated(solver.as_ref(), &cfg.layout),
    );
    print_report(&r, &source);
    if let Some(out) = a.json {
        let text = serde_json::to_string_pretty(&r).map_err(|e| e.to_string())?;
        std::fs::write(&out, text + "\n").map_err(|e| format!("{}: {e}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}

/// The capture setup for a layout found on a clip (quadrupeds): anchors, noise and seed from the flags.
fn setup_for_layout(s: &SetupArgs, layout: SensorLayout) -> Result<EvalConfig, String> {
    let mut cfg = setup(&SetupArgs {
        layout: "feet".into(),
        ..s.clone()
    })?;
    cfg.layout = layout;
    Ok(cfg)
}

/// Loads an animal clip (its own skeleton) with the conversion flags (`--map` does not apply).
fn animal_clip(path: &Path, c: &ConversionArgs) -> Result<Clip, String> {
    if c.map.is_some() {
        return Err(
            "--map maps human skeletons onto SMPL-24; animal clips keep their own skeleton".into(),
        );
    }
    let up = match UpAxis::parse(&c.up)? {
        UpAxis::Auto => UpAxis::Axis(glam::DVec3::Y),
        up => up,
    };
    load_skeleton_clip(path, Units::parse(&c.units)?, up, Some(c.fps)).map_err(|e| e.to_string())
}

/// `eval --layout quadruped…`: the animal pipeline on each clip (sites, contacts, gait, locking).
fn run_eval_quadruped(a: EvalArgs) -> Result<(), String> {
    use wip_mocap::animal::QuadrupedSetup;
    use wip_mocap::animal::eval::{AnimalReport, track};
    let path = a
        .motion
        .as_ref()
        .ok_or("--layout quadruped needs --motion (a quadruped BVH file or a directory of them)")?;
    let files = find_bvh_files(path).map_err(|e| e.to_string())?;
    let opts = a.animal.options()?;
    let mut reports = Vec::new();
    let pb = bar(files.len(), "files");
    for (k, f) in files.iter().enumerate() {
        let clip = match animal_clip(f, &a.conv) {
            Ok(c) => c,
            Err(e) => {
                pb.suspend(|| eprintln!("warning: skipping {e}"));
                continue;
            }
        };
        let setup = QuadrupedSetup::for_clip(&clip, &a.setup.layout)?;
        let mut cfg = setup_for_layout(&a.setup, setup.layout.clone())?;
        cfg.seed = cfg.seed.wrapping_add(k as u64);
        let t = if a.solver == "truth" {
            track(&clip, &setup, None, &opts)?
        } else {
            let mut solver = make_solver(&a.solver, &cfg, &a.runtime)?;
            track(&clip, &setup, Some((solver.as_mut(), &cfg)), &opts)?
        };
        let r = AnimalReport::measure(&clip.name, &t);
        pb.suspend(|| {
            println!(
                "{:<24} {:>6} frames  sites {:6.2} → {:6.2} cm  skate raw {:6.1} avg {:6.1} locked {:6.1} (truth {:4.1}) cm/s  contact {:.3}  {}",
                r.clip, r.frames, r.sensor_error_cm, r.sensor_error_averaged_cm, r.foot_skate_raw_cm_s,
                r.foot_skate_averaged_cm_s, r.foot_skate_locked_cm_s, r.foot_skate_truth_cm_s,
                r.contact_accuracy, r.pattern
            )
        });
        reports.push(r);
        pb.inc(1);
    }
    pb.finish_and_clear();
    if reports.is_empty() {
        return Err(format!(
            "none of the files under {} could be evaluated",
            path.display()
        ));
    }
    let all = AnimalReport::combine(&reports);
    println!("motion       {} ({} clips)", path.display(), reports.len());
    println!(
        "solver       {}   layout {}   noise {}   seed {}",
        a.solver, a.setup.layout, a.setup.noise, a.setup.seed
    );
    println!(
        "frames       {} ({} without a pose, {} with a gait phase; {} of {} cycles accepted)",
        all.frames, all.frames_without_pose, all.frames_with_phase, all.cycles_accepted, all.cycles
    );
    println!(
        "site error   {:.2} cm raw, {:.2} cm after gait averaging",
        all.sensor_error_cm, all.sensor_error_averaged_cm
    );
    println!(
        "foot skate   raw {:.2}, averaged {:.2}, locked {:.2} cm/s (truth {:.2})",
        all.foot_skate_raw_cm_s,
        all.foot_skate_averaged_cm_s,
        all.foot_skate_locked_cm_s,
        all.foot_skate_truth_cm_s
    );
    println!(
        "contacts     accuracy {:.3}, precision {:.3}, recall {:.3}",
        all.contact_accuracy, all.contact_precision, all.contact_recall
    );
    if let Some(out) = a.json {
        let text =
            serde_json::to_string_pretty(&serde_json::json!({ "all": all, "clips": reports }))
                .map_err(|e| e.to_string())?;
        std::fs::write(&out, text + "\n").map_err(|e| format!("{}: {e}", out.display()))?;
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}

fn print_report(r: &wip_mocap::eval::Report, source: &str) {
    let na = if r.solver_output == "sites" {
        "n/a (solver reconstructs the sensor sites only)"
    } else {
        "n/a"
    };
    let f = |v: Option<f64>, unit: &str, digits: usize| {
        v.map_or(na.to_string(), |v| format!("{v:.digits$} {unit}"))
    };
    println!("motion       {source}");
    println!(
        "solver       {} (output: {})   layout {}   noise {}   seed {}",
        r.solver, r.solver_output, r.layout, r.noise, r.seed
    );
    println!(
        "frames       {} ({:.1} s at {} fps, {} clips, {} skipped files, {} frames without a pose)",
        r.frames, r.seconds, r.fps, r.clips, r.skipped_files, r.frames_without_pose
    );
    println!("joints       {}", r.joints_evaluated.join(", "));
    println!(
        "area         {} (pelvis from the anchors' centroid: mean {:.2} m, farthest {:.2} m)",
        r.area, r.pelvis_from_anchors_mean_m, r.pelvis_from_anchors_max_m
    );
    println!("PE           {}", f(r.pe_cm, "cm", 2));
    println!("EEE          {}", f(r.eee_cm, "cm", 2));
    println!("GTE          {}", f(r.gte_cm, "cm", 2));
    println!("GSE          {}", f(r.gse_cm, "cm", 2));
    println!(
        "jerk         {} (truth {})",
        f(r.jerk_km_s3, "km/s³", 3),
        f(r.jerk_truth_km_s3, "km/s³", 3)
    );
    println!("AJE          {}", f(r.aje_km_s3, "km/s³", 3));
    println!("foot contact {}", f(r.foot_contact, "", 3));
    println!("foot skate   {}", f(r.foot_skate_cm_s, "cm/s", 2));
    println!(
        "input PWD    CEV {}  TIS {}",
        f(r.input_cev, "", 3),
        f(r.input_tis, "", 3)
    );
}

fn run_simulate(a: SimulateArgs) -> Result<(), String> {
    let opts = clip_options(&a.conv)?;
    let cfg = setup(&a.setup)?;
    let mut clip = match &a.motion {
        None => demo_clip(&opts),
        Some(p) => load_clip(p, &opts).map_err(|e| e.to_string())?,
    };
    let c = cfg.anchors.centroid();
    clip.center_at(c.x, c.z);
    let sim = SimConfig {
        layout: cfg.layout.clone(),
        anchors: cfg.anchors.clone(),
        noise: cfg.noise.clone(),
        seed: cfg.seed,
    };
    let samples = simulate(&clip, &sim);
    let nodes = node_names(&cfg.layout.site_names(), &cfg.anchors);
    let file = std::fs::File::create(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let meta = vec![
        (
            "source".to_string(),
            format!("wip-mocap simulate {}", clip.source),
        ),
        ("noise".to_string(), cfg.noise.name().to_string()),
        ("seed".to_string(), cfg.seed.to_string()),
        ("layout".to_string(), cfg.layout.name.clone()),
    ];
    let io = |e: std::io::Error| format!("{}: {e}", a.out.display());
    let mut w = RecordingWriter::new(
        std::io::BufWriter::new(file),
        nodes,
        cfg.layout.sites.len(),
        Some(&cfg.anchors),
        &meta,
    )
    .map_err(io)?;
    let pb = bar(samples.len(), "samples");
    for (k, s) in samples.iter().enumerate() {
        w.write(s).map_err(io)?;
        if k % 10_000 == 0 {
            pb.set_position(k as u64);
        }
    }
    w.finish().map_err(io)?;
    pb.finish_and_clear();
    eprintln!(
        "wrote {} samples ({:.1} s, {} noise) to {}",
        samples.len(),
        clip.seconds(),
        cfg.noise.name(),
        a.out.display()
    );
    Ok(())
}

fn run_dataset(
    motion: &Path,
    out: &Path,
    conv: &ConversionArgs,
    split: &str,
    seed: u64,
) -> Result<(), String> {
    let opts = clip_options(conv)?;
    let val = parse_split(split)?;
    let pb = bar(0, "files");
    let summary = build_dataset(motion, out, &opts, val, seed, |k, n| {
        pb.set_length(n as u64);
        pb.set_position(k as u64);
    })
    .map_err(|e| e.to_string())?;
    pb.finish_and_clear();
    for s in &summary.skipped {
        eprintln!("warning: skipped {s}");
    }
    if !summary.skipped.is_empty() {
        eprintln!("skipped {} files", summary.skipped.len());
    }
    eprintln!(
        "wrote {}: {} clips ({} val), {} frames ({:.1} min at {} fps)",
        out.display(),
        summary.clips,
        summary.val_clips,
        summary.frames,
        summary.frames as f64 / conv.fps / 60.0,
        conv.fps
    );
    Ok(())
}

fn run_record(
    uri: &str,
    rig: Option<&Path>,
    out: &Path,
    seconds: Option<f64>,
    samples: Option<u64>,
) -> Result<(), String> {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use wip_mocap::device::{self, SourceSpec, recorder, rig::Rig};
    if let Some(s) = seconds
        && !(s > 0.0 && s.is_finite())
    {
        return Err(format!("--seconds must be positive, got {s}"));
    }
    let layouts = LayoutRegistry::default();
    let spec = SourceSpec::parse(uri)?;
    let rig = match rig {
        Some(p) => Some(Rig::read(p, &layouts).map_err(|e| e.to_string())?),
        None => spec.implied_rig(&layouts),
    };
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, flag.clone())
            .map_err(|e| format!("cannot install the signal handler: {e}"))?;
    }
    let mut source = device::open_source(uri, device::DEFAULT_CAPACITY)?;
    let file = std::fs::File::create(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let meta = vec![("source".to_string(), uri.to_string())];
    let stop = recorder::StopWhen {
        seconds,
        samples,
        flag: Some(flag),
    };
    eprintln!(
        "recording {uri} to {} (Ctrl-C stops and flushes)",
        out.display()
    );
    let sum = recorder::record(&mut source, rig.as_ref(), file, &stop, &meta)
        .map_err(|e| format!("{}: {e}", out.display()))?;
    let c = source.counters.snapshot();
    eprintln!(
        "wrote {} samples to {} (stopped by {}); source: {} packets, {} malformed, {} unknown items, {} dropped by overflow, {} reconnects",
        sum.samples,
        out.display(),
        sum.stopped_by,
        c.packets,
        c.malformed,
        c.unknown_items,
        c.dropped_overflow,
        c.reconnects
    );
    if rig.is_some() && sum.unmapped > 0 {
        eprintln!(
            "warning: {} samples came from devices the rig does not name (written with their raw ids)",
            sum.unmapped
        );
    }
    for e in sum
        .events
        .iter()
        .filter(|e| !e.starts_with("Connected") && !e.starts_with("Finished"))
    {
        eprintln!("event: {e}");
    }
    Ok(())
}

fn run_devices(listen: f64) -> Result<(), String> {
    use wip_mocap::device::{self, SourceMessage};
    if !(listen > 0.0 && listen.is_finite()) {
        return Err(format!("--listen must be positive, got {listen}"));
    }
    let dur = std::time::Duration::from_secs_f64(listen);
    #[cfg(feature = "serial")]
    {
        let ports = device::serial::list_ports();
        if ports.is_empty() {
            println!("serial: no ports found");
        }
        for p in ports {
            println!("serial {p}: {}", device::serial::probe(&p, dur));
        }
    }
    #[cfg(not(feature = "serial"))]
    println!("serial: this build has no serial support (feature `serial`)");
    let uri = "cdp://239.255.76.67:7667";
    match device::open_source(uri, device::DEFAULT_CAPACITY) {
        Err(e) => println!("{uri}: {e}"),
        Ok(mut h) => {
            std::thread::sleep(dur.max(std::time::Duration::from_secs(1)));
            h.stop();
            let mut ids = std::collections::BTreeSet::new();
            for m in h.rx.try_iter() {
                if let SourceMessage::Sample(s) = m {
                    ids.insert(s.a);
                    ids.insert(s.b);
                }
            }
            let c = h.counters.snapshot();
            if c.packets == 0 {
                println!("{uri}: nothing heard");
            } else {
                println!(
                    "{uri}: {} packets ({} malformed) from devices {}",
                    c.packets,
                    c.malformed,
                    ids.into_iter().collect::<Vec<_>>().join(", ")
                );
            }
        }
    }
    Ok(())
}
