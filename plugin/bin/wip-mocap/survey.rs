//! `wip-mocap survey`: the anchors' positions from the ranges they measure to each other, written into a
//! capture setup; or, with `--simulate`, how well that works on simulated anchors.

use crate::args::{AnchorArgs, demo_clip, or_skip};
use crate::read_source::read_for;
use clap::Args;
use indicatif::ProgressBar;
use std::path::PathBuf;
use wip_mocap::calibrate::survey::{
    AnchorSurvey, SurveyOptions, SurveyResult, WalkOutcome, WalkSummary,
};
use wip_mocap::device;
use wip_mocap::device::setup_file::{SetupCheck, SetupFile};
use wip_mocap::motion::dataset::find_bvh_files;
use wip_mocap::motion::{Clip, ClipOptions, load_clip};
use wip_mocap::sim::{NoiseModel, SimConfig, simulate, simulate_anchor_ranges};
use wip_mocap::skeleton::{Anchors, SensorLayout};

/// Flags of `wip-mocap survey`.
#[derive(Args)]
pub(crate) struct SurveyArgs {
    /// Source URI whose anchors range each other, e.g. `cdp://239.255.76.67:7667` or
    /// `sim://demo?anchor_ranges=1&speed=max`.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    source: Option<String>,
    /// The capture setup to survey: its `[anchors]` name the anchors' device ids (positions may be missing);
    /// the surveyed positions replace theirs in this file, everything else in it is kept as written.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    out: Option<PathBuf>,
    /// Seconds of ranges to collect (by the samples' time stamps).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print the survey without writing `--out`.
    #[arg(long)]
    dry_run: bool,
    /// Instead of a source, simulate the anchors given by the anchor flags ranging each other for
    /// `--seconds`, `--trials` times, and report the error of the survey against the truth.
    #[arg(long)]
    simulate: bool,
    /// With `--simulate`: how many independent takes (noise seeds `--seed` onwards).
    #[arg(long, default_value_t = 100)]
    trials: u64,
    /// With `--simulate`: noise model, clean, paper, paper:SIGMA, realistic or realistic:KEY=VALUE,… (as `eval`'s).
    #[arg(long, default_value = "paper")]
    noise: String,
    /// With `--simulate`: seed of the first take.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// With `--simulate`: a performer wearing the six `feet` tags walks through the capture area during
    /// each take, and the tags' ranges refine the survey: the built-in demo's figure of eight (each take
    /// from another point of it), or `--motion`'s clips in turn.
    #[arg(long, requires = "simulate")]
    walk: bool,
    /// With `--walk`: BVH file or folder of files walked instead of the demo (each take the first
    /// `--seconds` of the next file, centred on the anchors).
    #[arg(long, requires = "walk")]
    motion: Option<PathBuf>,
    #[command(flatten)]
    anchors: AnchorArgs,
}

pub(crate) fn run_survey(a: SurveyArgs) -> Result<(), String> {
    if !(a.seconds > 0.0 && a.seconds.is_finite()) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    if a.simulate {
        return run_simulated(&a);
    }
    let (Some(uri), Some(out)) = (a.source.as_deref(), a.out.as_deref()) else {
        return Err("survey needs --source and --out (or --simulate)".into());
    };
    let mut setup = SetupFile::read(out).map_err(|e| e.to_string())?;
    let anchors = setup.anchor_ids().map_err(|e| e.to_string())?;
    let mut survey = AnchorSurvey::new(anchors.iter().map(|(_, id)| id.clone()).collect());

    let source = device::open_source(uri, device::DEFAULT_CAPACITY)?;
    eprintln!(
        "surveying {} anchors from {uri} for {} s of ranges",
        anchors.len(),
        a.seconds
    );
    let samples = read_for(&source, a.seconds, |s| {
        survey.add(s.t, &s.a, &s.b, s.distance_m);
    });
    eprintln!(
        "{samples} samples read, {} of them not between two of the setup's anchors",
        survey.ignored()
    );
    let result = survey
        .solve(&SurveyOptions::default())
        .map_err(|e| format!("{uri}: {e} (anchor ids as named in {})", out.display()))?;
    let names: Vec<&str> = anchors.iter().map(|(n, _)| n.as_str()).collect();
    print_result(&result, &names);
    if a.dry_run {
        return Ok(());
    }
    setup
        .set_anchor_positions(&result)
        .and_then(|()| setup.save("surveyed", SetupCheck::Anchors))
        .map_err(|e| e.to_string())?;
    eprintln!("wrote the surveyed anchor positions to {}", out.display());
    Ok(())
}

fn print_result(r: &SurveyResult, names: &[&str]) {
    println!("anchor     position (m)                 residual cm  pairs");
    for (a, name) in r.anchors.iter().zip(names) {
        println!(
            "{name:<10} [{:7.3}, {:7.3}, {:7.3}]   {:6.2}       {}",
            a.position.x,
            a.position.y,
            a.position.z,
            a.residual_m * 100.0,
            a.pairs
        );
    }
    if r.redundancy <= 0 {
        println!(
            "{} pairs fix {} anchors exactly: the residuals cannot show an error (a further anchor would)",
            r.pairs_used,
            r.anchors.len()
        );
    }
    match &r.walk {
        WalkOutcome::NoTags => {}
        WalkOutcome::TooShort { seconds } => println!(
            "tags ranged the anchors, but three at once for only {seconds:.1} s: the anchors' own ranges placed them"
        ),
        WalkOutcome::Refined(w) => print_walk(w, names),
        WalkOutcome::Kept(w) => println!(
            "a walk of {} tags across {:.1} m called for no offsets between the three anchors, whose own ranges fix their triangle: their places were kept",
            w.tags, w.extent_m
        ),
    }
    for o in &r.outliers {
        let name = |id: &str| {
            r.anchors
                .iter()
                .position(|a| a.name == id)
                .map_or(id.to_string(), |k| names[k].to_string())
        };
        println!(
            "outlier: {} – {} measured {:.3} m, the fit puts them {:.3} m apart (a reflection, or a moved anchor?)",
            name(&o.a),
            name(&o.b),
            o.measured_m,
            o.fitted_m
        );
    }
}

fn print_walk(w: &WalkSummary, names: &[&str]) {
    println!(
        "refined by a walk: {} tags, {} frames, {} ranges ({:.1} % down-weighted), range σ {:.1} cm, offsets σ {:.1} cm between anchors, {:.1} cm with tags, walked across {:.1} m",
        w.tags,
        w.frames,
        w.ranges,
        w.downweighted_share * 100.0,
        w.range_sigma_m * 100.0,
        w.anchor_offset_sigma_m * 100.0,
        w.tag_offset_sigma_m * 100.0,
        w.extent_m
    );
    for ((name, moved), residual) in names.iter().zip(&w.moved_m).zip(&w.anchor_residuals_m) {
        match residual {
            Some(r) => println!(
                "  {name:<10} moved {:5.1} cm by the walk; its tag ranges' residual {:.1} cm",
                moved * 100.0,
                r * 100.0
            ),
            None => println!("  {name:<10} no tag ranged it"),
        }
    }
    if w.extent_m < 1.0 {
        println!(
            "the tags stayed within {:.1} m: walk across the capture area (a few metres) to refine the anchors more",
            w.extent_m
        );
    }
}

/// `--simulate`: the survey against the truth over many simulated takes.
fn run_simulated(a: &SurveyArgs) -> Result<(), String> {
    let anchors = a.anchors.anchors()?;
    let noise = NoiseModel::parse(&a.noise)?;
    if a.trials == 0 {
        return Err("--trials must be at least 1".into());
    }
    let n = anchors.len();
    let walks = if a.walk { walk_clips(a)? } else { Vec::new() };
    let layout = SensorLayout::feet();
    let sites = layout.sites.len();
    // The simulator's nodes: the tags, then the anchors.
    let node_names: Vec<String> = (0..sites)
        .map(|k| format!("tag-{k}"))
        .chain(anchors.names.iter().cloned())
        .collect();
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut height_errors: Vec<Vec<f64>> = vec![Vec::new(); n];
    let (mut flagged, mut failed, mut unrefined, mut kept) = (0u64, 0u64, 0u64, 0u64);
    let mut offset_sigmas = Vec::new();
    for trial in 0..a.trials {
        let seed = a.seed + trial;
        let mut samples =
            simulate_anchor_ranges(&anchors, &noise, seed, a.seconds, 30.0, sites as u16);
        if !walks.is_empty() {
            let clip = walk_take(&walks, trial, a.seconds, &anchors);
            let cfg = SimConfig {
                layout: layout.clone(),
                anchors: anchors.clone(),
                noise: noise.clone(),
                seed,
            };
            samples.extend(
                simulate(&clip, &cfg)
                    .into_iter()
                    .filter(|s| s.t <= a.seconds),
            );
        }
        let mut survey = AnchorSurvey::new(anchors.names.clone());
        for s in &samples {
            survey.add(
                s.t,
                &node_names[s.node_a as usize],
                &node_names[s.node_b as usize],
                s.distance_m,
            );
        }
        match survey.solve(&SurveyOptions::default()) {
            Ok(r) => {
                flagged += u64::from(!r.outliers.is_empty());
                match &r.walk {
                    WalkOutcome::Refined(w) => offset_sigmas.push(w.anchor_offset_sigma_m),
                    WalkOutcome::Kept(_) => kept += 1,
                    _ if a.walk => unrefined += 1,
                    _ => {}
                }
                for (k, got) in r.anchors.iter().enumerate() {
                    let truth = anchors.positions[k];
                    errors[k].push((got.position - truth).length());
                    height_errors[k].push((got.position.y - truth.y).abs());
                }
            }
            Err(e) => {
                failed += 1;
                eprintln!("take {seed}: {e}");
            }
        }
    }
    println!(
        "{} simulated takes of {} s, {} noise, {n} anchors: error of the surveyed position, cm",
        a.trials,
        a.seconds,
        noise.describe()
    );
    println!(
        "anchor     truth (m)                    median    p95     max   height median / p95 / max"
    );
    for k in 0..n {
        let p = anchors.positions[k];
        let (e, h) = (quantiles(&errors[k]), quantiles(&height_errors[k]));
        println!(
            "{:<10} [{:6.2}, {:6.2}, {:6.2}]   {:6.2}  {:6.2}  {:6.2}   {:6.2} / {:.2} / {:.2}",
            anchors.names[k],
            p.x,
            p.y,
            p.z,
            e[0] * 100.0,
            e[1] * 100.0,
            e[2] * 100.0,
            h[0] * 100.0,
            h[1] * 100.0,
            h[2] * 100.0
        );
    }
    println!(
        "takes with a pair named an outlier: {flagged}; takes the survey could not solve: {failed}"
    );
    if a.walk {
        let q = quantiles(&offset_sigmas);
        println!(
            "walks that refined the survey: {} (too short: {unrefined}; three anchors kept, no offsets in their ranges: {kept}); the anchor pairs' offsets' fitted σ, cm: median {:.2}, max {:.2}",
            offset_sigmas.len(),
            q[0] * 100.0,
            q[2] * 100.0
        );
    }
    Ok(())
}

/// The clips `--walk` walks: `--motion`'s files, or the built-in demo (two minutes of its figure of eight).
fn walk_clips(a: &SurveyArgs) -> Result<Vec<Clip>, String> {
    let opts = ClipOptions::default();
    let Some(path) = &a.motion else {
        return Ok(vec![demo_clip(&opts)]);
    };
    let files = find_bvh_files(path).map_err(|e| e.to_string())?;
    let quiet = ProgressBar::hidden();
    let clips: Vec<Clip> = files
        .iter()
        .filter_map(|f| or_skip(&quiet, load_clip(f, &opts)))
        .collect();
    if clips.is_empty() {
        return Err(format!(
            "--motion {}: no BVH file could be read",
            path.display()
        ));
    }
    Ok(clips)
}

/// Take `trial`'s walk: `seconds` of one clip (the demo from a point 7.3 s further on each take; files in
/// turn, from their start), centred on the anchors.
fn walk_take(clips: &[Clip], trial: u64, seconds: f64, anchors: &Anchors) -> Clip {
    let clip = &clips[trial as usize % clips.len()];
    let frames = ((seconds * clip.fps).ceil() as usize + 1).min(clip.frame_count());
    let spare = clip.frame_count() - frames;
    let first = if clips.len() == 1 && spare > 0 {
        ((trial as f64 * 7.3 * clip.fps) as usize) % spare
    } else {
        0
    };
    let nj = clip.skeleton.len();
    let mut take = Clip {
        joints: clip.joints[first * nj..(first + frames) * nj].to_vec(),
        ..clip.clone()
    };
    let c = anchors.centroid();
    take.center_at(c.x, c.z);
    take
}

/// Median, 95th percentile and maximum (0 for none).
fn quantiles(v: &[f64]) -> [f64; 3] {
    if v.is_empty() {
        return [0.0; 3];
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
    [at(0.5), at(0.95), s[s.len() - 1]]
}
