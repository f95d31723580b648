//! Arguments and helpers several commands share: conversion of motion files, the simulated capture setup,
//! the solver choice and the WiP runtime options.

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::motion::{
    Clip, ClipOptions, MapFile, Units, UpAxis, clip_from_bvh, load_skeleton_clip,
};
use wip_mocap::pipeline::eval::EvalConfig;
use wip_mocap::sim::NoiseModel;
use wip_mocap::skeleton::{Anchors, LayoutRegistry, SensorLayout};
use wip_mocap::solve::{
    MdsProcrustes, MultilaterationSolver, SiteTracker, Solver, StanceSettings, TrackerMode,
    TrackerSettings,
};

#[derive(Args, Clone)]
pub(crate) struct ConversionArgs {
    /// Target frame rate.
    #[arg(long, default_value_t = 30.0)]
    pub(crate) fps: f64,
    /// Explicit skeleton map (TOML) for rigs the automatic mapping does not know.
    #[arg(long)]
    pub(crate) map: Option<PathBuf>,
    /// Source units: auto, m, cm, in, cmu, or metres per unit.
    #[arg(long, default_value = "auto")]
    pub(crate) units: String,
    /// Source up axis: auto, y, z, x, -y, -z, -x.
    #[arg(long, default_value = "auto")]
    pub(crate) up: String,
}

/// The quadruped pipeline's options (with `--layout quadruped…`).
#[derive(Args, Clone)]
pub(crate) struct AnimalArgs {
    /// Quadrupeds: do not lock planted feet.
    #[arg(long)]
    pub(crate) no_foot_lock: bool,
    /// Quadrupeds: the most any frame moves towards the averaged gait cycle (0 = no averaging, 1 = up to
    /// the average); within it each site moves by its noise against its cycles' consistency.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) gait_weight: f64,
    /// Quadrupeds: the animal `SCALE` times as large (lengths ×SCALE, durations ×√SCALE: a dog's clip as a
    /// donkey's at 2.5, a camel's at 4.5); space the anchors to match.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) scale: f64,
}

impl AnimalArgs {
    /// `clip` at `--scale` (unchanged at 1).
    pub(crate) fn resize(&self, clip: Clip) -> Result<Clip, String> {
        if self.scale == 1.0 {
            return Ok(clip);
        }
        clip.scaled(self.scale).map_err(|e| format!("--scale: {e}"))
    }

    /// The pipeline's options; `smoothing` (`--smoothing`) says how late each frame is shown, which is how
    /// far past it contacts may look (`fixed-lag[:S]`; live otherwise).
    pub(crate) fn options(
        &self,
        smoothing: &str,
    ) -> Result<wip_mocap::pipeline::animal::AnimalOptions, String> {
        let contact_lookahead_s = tracker_mode(smoothing)?.delay_s();
        if !(0.0..=1.0).contains(&self.gait_weight) {
            return Err(format!(
                "--gait-weight must be within 0..1, got {}",
                self.gait_weight
            ));
        }
        Ok(wip_mocap::pipeline::animal::AnimalOptions {
            lock: !self.no_foot_lock,
            gait_weight: self.gait_weight,
            contact_lookahead_s,
            ..Default::default()
        })
    }
}

/// Where the simulated anchors stand.
#[derive(Args, Clone)]
pub(crate) struct AnchorArgs {
    /// Anchor spacing in metres (anchors at the origin, +X and +Z).
    #[arg(long, default_value_t = 3.0)]
    pub(crate) anchor_spacing: f64,
    /// Any triangle of floor anchors instead of `--anchor-spacing`'s right angle, as `X,ZX,ZZ`: anchor o
    /// at the origin, anchor x at (X, 0, 0), anchor z at (ZX, 0, ZZ), metres.
    #[arg(long, conflicts_with = "anchor_spacing")]
    pub(crate) anchors: Option<String>,
    /// A further anchor anywhere, as `X,Y,Z` metres (repeat for more): the site tracker and the geometric
    /// solvers range against it too, WiP keeps the three reference anchors. One lifted off the floor is
    /// what observes a site's height.
    #[arg(long = "extra-anchor", value_name = "X,Y,Z")]
    pub(crate) extra_anchors: Vec<String>,
}

impl AnchorArgs {
    /// The anchors these flags describe (the extra ones named `anchor_3`, `anchor_4`, …).
    pub(crate) fn anchors(&self) -> Result<Anchors, String> {
        if !(self.anchor_spacing > 0.2 && self.anchor_spacing.is_finite()) {
            return Err(format!(
                "--anchor-spacing must be more than 0.2 m, got {}",
                self.anchor_spacing
            ));
        }
        let mut anchors = match &self.anchors {
            None => Anchors::square(self.anchor_spacing),
            Some(text) => parse_anchor_triangle(text)?,
        };
        for (k, text) in self.extra_anchors.iter().enumerate() {
            let [x, y, z] = three_numbers(text, "--extra-anchor", "X,Y,Z")?;
            anchors = anchors
                .with_extra(format!("anchor_{}", k + 3), glam::DVec3::new(x, y, z))
                .map_err(|e| format!("--extra-anchor `{text}`: {e}"))?;
        }
        Ok(anchors)
    }
}

#[derive(Args, Clone)]
pub(crate) struct SetupArgs {
    /// Sensor layout: feet or knees (humans), or `quadruped` with optional `+pelvis`, `+tail`, `+knees`
    /// (animals: found on the motion's own skeleton; WiP-SI measures the six sites of plain `quadruped`).
    #[arg(long, default_value = "feet")]
    pub(crate) layout: String,
    /// Noise model: clean, paper, paper:SIGMA (metres), realistic, or realistic:KEY=VALUE,… with some of
    /// its parameters changed (offset, sigma_clear, sigma_blocked, nlos_bias, nlos_tail, outliers,
    /// dropout, burst_enter, burst_leave, rate, slot_jitter, latency, latency_jitter).
    #[arg(long, default_value = "paper")]
    pub(crate) noise: String,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[command(flatten)]
    pub(crate) anchors: AnchorArgs,
    /// `standard`: each clip's mean pelvis over the anchors' centroid; `wide`: its first pelvis there, the
    /// rest of its path as recorded (a roaming take leaves the anchors behind).
    #[arg(long, default_value = "standard")]
    pub(crate) area: String,
}

#[derive(Args, Clone)]
pub(crate) struct RuntimeArgs {
    /// WiP inference backend: auto (ONNX Runtime when found, else tract), onnxruntime, tract.
    #[arg(long, default_value = "auto")]
    pub(crate) backend: String,
    /// WiP pose smoothing: off; MIN_CUTOFF_HZ,BETA[,DERIVATIVE_CUTOFF_HZ] for the live One-Euro filter
    /// (beta in Hz per m/s); or fixed-lag[:DELAY_S] (default 0.2 s) to show each pose DELAY_S late as a
    /// smooth mean of the poses around it (smoother and more accurate; `eval` and `drive` measure each
    /// pose against the frame it shows). `--solver track` is fixed-lag the same way. Fixed-lag,
    /// quadrupeds' contacts look at both sides of each frame (a window centred on it, within the delay).
    #[arg(long, default_value = "1,3")]
    pub(crate) smoothing: String,
    /// Measured-site fusion: `adaptive`, `adaptive:FLOOR_M`, a fixed model site uncertainty in metres
    /// (e.g. 0.025), any of them followed by `+model`, or off; `adaptive` by default. Each pose's
    /// sensor sites are pulled towards where the ranges put them (`--fusion-measure`), weighed against
    /// the model's uncertainty: adaptive estimates it from how far the model's sites have lately been
    /// from the measurements (over 1 s, never below FLOOR_M, 0.025 by default); `+model` raises it to
    /// the model's own σ for each site and frame, for a model with a `sigma` output.
    #[arg(long)]
    pub(crate) site_fusion: Option<String>,
    /// Where site fusion's measurements come from: the site tracker (with `--tracker`'s settings) or
    /// each frame's own least squares.
    #[arg(long, value_enum, default_value_t = Geometry::Track)]
    pub(crate) fusion_measure: Geometry,
    /// Where WiP's measured prior (the geometry its pose corrects) comes from: the site tracker's causal
    /// estimates (where site fusion runs the tracker) or each frame's own least squares (as the
    /// contract's `measured_prior` block describes).
    #[arg(long, value_enum, default_value_t = Geometry::Track)]
    pub(crate) prior: Geometry,
    /// What WiP's network reads as the current frame's distances.
    #[arg(long, value_enum, default_value_t = NetworkRanges::Track)]
    pub(crate) network_ranges: NetworkRanges,
    /// Site tracker settings, as `KEY=VALUE,...` over the tracker's defaults (`--solver track`) or over
    /// site fusion's faster-following ones (`TrackerSettings::for_fusion`, with a WiP solver): anchor_sigma,
    /// site_sigma (metres), root_accel, site_accel (m/s²), huber, nlos_huber, gate (normalised
    /// innovations), quality_sigma (m per unit of link quality below 0.95), torso_sigma (m; 0 = off),
    /// max_range (m), lost_after, coast_decay (s), reinit_after (frames), adapt_max, adapt_tau (s),
    /// adapt_ref; the body in the paths: shadow (off, auto = where the radios report link quality, on),
    /// shadow_excess (m), shadow_per_m, shadow_torso, shadow_leg, shadow_clearance (m). `--solver track` is
    /// live unless `--smoothing fixed-lag[:S]`.
    #[arg(long, default_value = "")]
    pub(crate) tracker: String,
    /// The site tracker's stance test on the feet (`--solver track`, and WiP's site fusion): a planted foot
    /// is held still and on the floor. `auto` (a quadruped's paws always; a person's feet live, not under
    /// `--smoothing fixed-lag`, where they are placed better without it), `on`, `off`, or `KEY=VALUE,...`
    /// over the settings for the body: on, off (m/s), min_stance, min_swing (s), zero_sigma (m/s), accel
    /// (m/s²), floor, floor_sigma (m: a planted foot's height and its σ; `floor_sigma=0` where the ground
    /// is not level), slide (m; 0 turns the slide test off), check_height (1 or 0: whether a foot's height
    /// counts when it is checked against the frame's own multilateration; 0 for a quadruped's paws).
    #[arg(long, default_value = "auto")]
    pub(crate) stance: String,
}

/// Where a WiP solver's geometry (its site fusion's measurements, its measured prior) comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Geometry {
    /// The site tracker, with `--tracker`'s settings.
    Track,
    /// Each frame's own least-squares multilateration.
    Multilateration,
}

/// What WiP's network reads as the current frame's distances (`WipOptions::tracker_ranges`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum NetworkRanges {
    /// Those between the site tracker's causal estimates of each ranged pair's ends, where site fusion
    /// runs the tracker: a range lengthened by the body is not read as the body's shape.
    Track,
    /// The ranges as measured, as the network was trained.
    Measured,
}

/// The feet the site tracker tests for stance (site indices in layout order), and the stance settings for
/// the body they carry.
pub(crate) struct Feet {
    pub(crate) sites: Vec<usize>,
    pub(crate) stance: StanceSettings,
    /// Whether `--stance auto` tests them under fixed-lag smoothing too (a quadruped's; a person's are
    /// tested live only, [`wip_mocap::solve::person_stance`]).
    pub(crate) fixed_lag_too: bool,
}

impl Feet {
    /// A human layout's sites on the ankles or feet, with a person's settings
    /// ([`wip_mocap::solve::person_stance`]).
    pub(crate) fn human(layout: &SensorLayout) -> Self {
        let (sites, stance) = wip_mocap::solve::person_stance(layout, false)
            .unwrap_or_else(|| (Vec::new(), StanceSettings::for_person(0.9)));
        Self {
            sites,
            stance,
            // `person_stance` says where a person's feet are tested; `auto` follows it.
            fixed_lag_too: wip_mocap::solve::person_stance(layout, true).is_some(),
        }
    }

    /// A quadruped layout's four feet, the body's height measured as a field take's is: the withers over
    /// the feet ([`wip_mocap::animal::withers_height`]) in a first pass of per-frame multilateration over
    /// the ranges the solver will see (`cfg` simulates the same ones), never from the clip itself, which
    /// a solver is not to know.
    pub(crate) fn quadruped(clip: &Clip, cfg: &EvalConfig) -> Self {
        let mut first = MultilaterationSolver::new(cfg.layout.clone(), cfg.anchors.clone(), 8);
        let (_, poses) =
            wip_mocap::pipeline::eval::reconstruct_clip(clip, &mut first, 0, cfg, |_, _| {});
        let joints = cfg.layout.site_joints();
        let sites: Vec<Vec<glam::DVec3>> = poses
            .into_iter()
            .flatten()
            .map(|p| joints.iter().map(|&j| p.joints[j]).collect())
            .collect();
        Self::quadruped_measured(&sites)
    }

    /// A quadruped layout's four feet, the body's height from reconstructed sites (layout order: withers,
    /// head, feet).
    pub(crate) fn quadruped_measured(sites: &[Vec<glam::DVec3>]) -> Self {
        Self {
            sites: wip_mocap::animal::FOOT_SITES.to_vec(),
            stance: StanceSettings::for_height(wip_mocap::animal::withers_height(sites).max(0.1)),
            fixed_lag_too: true,
        }
    }

    /// No feet: for solvers without a stance test.
    pub(crate) fn none() -> Self {
        Self {
            sites: Vec::new(),
            stance: StanceSettings::for_height(1.0),
            fixed_lag_too: false,
        }
    }
}

/// An explicit skeleton or bone map file (`--map`), if one is given.
pub(crate) fn read_map(path: Option<&Path>) -> Result<Option<MapFile>, String> {
    path.map(MapFile::read)
        .transpose()
        .map_err(|e| e.to_string())
}

pub(crate) fn clip_options(c: &ConversionArgs) -> Result<ClipOptions, String> {
    if !(c.fps > 0.0 && c.fps.is_finite()) {
        return Err(format!("--fps must be positive, got {}", c.fps));
    }
    let map = read_map(c.map.as_deref())?;
    Ok(ClipOptions {
        fps: Some(c.fps),
        units: Units::parse(&c.units)?,
        up: UpAxis::parse(&c.up)?,
        map,
    })
}

pub(crate) fn parse_split(s: &str) -> Result<f64, String> {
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

pub(crate) fn setup(s: &SetupArgs) -> Result<EvalConfig, String> {
    let layout = LayoutRegistry::default().get(&s.layout)?.clone();
    let anchors = s.anchors.anchors()?;
    Ok(EvalConfig {
        layout,
        anchors,
        placement: wip_mocap::pipeline::eval::Placement::parse(&s.area)?,
        noise: NoiseModel::parse(&s.noise)?,
        seed: s.seed,
        pair_timeout_s: 0.2,
    })
}

/// `A,B,C` as three numbers (metres), or an error that names `flag` and the expected `shape`.
fn three_numbers(text: &str, flag: &str, shape: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{flag} must be three numbers `{shape}` (metres), got `{text}`"))?;
    <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
        format!(
            "{flag} must be three numbers `{shape}` (metres), got {} in `{text}`",
            v.len()
        )
    })
}

/// `--anchors X,ZX,ZZ`: a floor triangle with every side at least 0.2 m.
fn parse_anchor_triangle(text: &str) -> Result<Anchors, String> {
    let [x, zx, zz] = three_numbers(text, "--anchors", "X,ZX,ZZ")?;
    if !(x.is_finite() && zx.is_finite() && zz.is_finite()) {
        return Err(format!("--anchors: `{text}` is not finite"));
    }
    let a = Anchors::new(x, glam::DVec3::new(zx, 0.0, zz));
    a.validate()
        .map_err(|e| format!("--anchors `{text}`: {e}"))?;
    Ok(a)
}

/// The solver setup for measured ranges (a live source or a recorded take): the layout and anchors; nothing
/// is simulated, so placement and noise are unused.
pub(crate) fn measured_config(layout: SensorLayout, anchors: Anchors) -> EvalConfig {
    EvalConfig {
        layout,
        anchors,
        placement: wip_mocap::pipeline::eval::Placement::Centred,
        noise: wip_mocap::sim::NoiseModel::Clean,
        seed: 0,
        pair_timeout_s: 0.2,
    }
}

/// How late `--smoothing` shows each frame, as the site tracker reads it: `fixed-lag[:S]`, else live (the
/// One-Euro settings and `off` are WiP's alone).
fn tracker_mode(smoothing: &str) -> Result<TrackerMode, String> {
    if smoothing.trim().starts_with("fixed-lag") {
        Ok(TrackerMode::parse(smoothing)?)
    } else {
        Ok(TrackerMode::Live)
    }
}

pub(crate) fn make_solver(
    name: &str,
    cfg: &EvalConfig,
    rt: &RuntimeArgs,
    feet: &Feet,
) -> Result<Box<dyn Solver>, String> {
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
            settings.mode = tracker_mode(&rt.smoothing)?;
            let tracker = SiteTracker::new(cfg.layout.clone(), cfg.anchors.clone(), settings)?;
            Ok(Box::new(match stance_test(rt, feet)? {
                Some(stance) => tracker.with_feet(&feet.sites, stance)?,
                None => tracker,
            }))
        }
        "wip" | "wip-h" | "wip-si" => make_wip(name, cfg, rt, feet),
        other if other.ends_with(".onnx") => make_wip(name, cfg, rt, feet),
        other => Err(format!(
            "unknown solver `{other}`: expected `wip`, `wip-si`, `track`, `multilateration`, `mds` or a WiP model file `PATH.onnx`"
        )),
    }
}

/// Whether `solver` runs the site tracker, whose stance test a quadruped's paws get (alone, or in WiP's
/// site fusion); the others have no stance test, and need no first pass to measure the body's height.
pub(crate) fn runs_the_tracker(solver: &str) -> bool {
    solver == "track" || solver.starts_with("wip") || solver.ends_with(".onnx")
}

/// The stance test `--stance` asks for on `feet`, if any: `auto` (a quadruped's always, a person's where
/// the output is live), `on`, `off`, or overrides of the settings for the body.
fn stance_test(rt: &RuntimeArgs, feet: &Feet) -> Result<Option<StanceSettings>, String> {
    if feet.sites.is_empty() {
        return Ok(None);
    }
    let fixed_lag = tracker_mode(&rt.smoothing)? != TrackerMode::Live;
    Ok(match rt.stance.trim() {
        "auto" if fixed_lag && !feet.fixed_lag_too => None,
        "auto" | "on" => Some(feet.stance),
        "off" => None,
        overrides => Some(feet.stance.with_overrides(overrides)?),
    })
}

#[cfg(feature = "wip-runtime")]
pub(crate) fn make_wip(
    name: &str,
    cfg: &EvalConfig,
    rt: &RuntimeArgs,
    feet: &Feet,
) -> Result<Box<dyn Solver>, String> {
    use wip_mocap::solve::wip::{Backend, WipModel, WipOptions, WipSolver};
    let model = WipModel::open(name).map_err(|e| e.to_string())?;
    let mut opts = WipOptions::new(cfg.anchors.clone());
    opts.backend = Backend::parse(&rt.backend)?;
    opts.smoothing = wip_mocap::solve::smoothing::Smoothing::parse(&rt.smoothing)?;
    if let Some(fusion) = &rt.site_fusion {
        opts.site_fusion = wip_mocap::solve::site_fusion::SiteFusion::parse(fusion)?;
    }
    opts.site_tracker = match rt.fusion_measure {
        Geometry::Track => Some(TrackerSettings::for_fusion().with_overrides(&rt.tracker)?),
        Geometry::Multilateration => None,
    };
    opts.tracker_prior = rt.prior == Geometry::Track;
    opts.tracker_ranges = rt.network_ranges == NetworkRanges::Track;
    opts.tracker_feet = stance_test(rt, feet)?.map(|stance| (feet.sites.clone(), stance));
    let solver = WipSolver::new(&model, cfg.layout.clone(), opts).map_err(|e| e.to_string())?;
    eprintln!(
        "WiP model {} on {}",
        model.name(),
        solver.backend().describe()
    );
    Ok(Box::new(solver))
}

#[cfg(not(feature = "wip-runtime"))]
pub(crate) fn make_wip(
    name: &str,
    _: &EvalConfig,
    _: &RuntimeArgs,
    _: &Feet,
) -> Result<Box<dyn Solver>, String> {
    Err(format!(
        "--solver {name}: this build has no WiP runtime (build with the `wip-runtime` feature); use --solver mds"
    ))
}

pub(crate) fn demo_clip(opts: &ClipOptions) -> Clip {
    clip_from_bvh(&demo_bvh(60.0), "demo-walk", "<demo>", opts)
        .expect("the built-in demo motion converts")
}

pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} {{elapsed}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// A motion file that cannot be read is skipped with a warning (shown above `pb`), not fatal: a folder of
/// motion capture often holds a few broken files. The error names the file. `None` for a skipped one.
pub(crate) fn or_skip<T>(pb: &ProgressBar, loaded: Result<T, impl std::fmt::Display>) -> Option<T> {
    match loaded {
        Ok(v) => Some(v),
        Err(e) => {
            pb.suspend(|| eprintln!("warning: skipping {e}"));
            None
        }
    }
}

/// The capture setup for a layout found on a clip (quadrupeds): anchors, noise and seed from the flags.
pub(crate) fn setup_for_layout(s: &SetupArgs, layout: SensorLayout) -> Result<EvalConfig, String> {
    let mut cfg = setup(&SetupArgs {
        layout: "feet".into(),
        ..s.clone()
    })?;
    cfg.layout = layout;
    Ok(cfg)
}

/// Loads an animal clip (its own skeleton) with the conversion flags (`--map` does not apply).
pub(crate) fn animal_clip(path: &Path, c: &ConversionArgs) -> Result<Clip, String> {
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
