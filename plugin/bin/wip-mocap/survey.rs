//! `wip-mocap survey`: the anchors' positions from the ranges they measure to each other, written into a
//! capture setup; or, with `--simulate`, how well that works on simulated anchors.

use crate::args::AnchorArgs;
use crate::read_source::read_for;
use clap::Args;
use std::path::PathBuf;
use wip_mocap::calibrate::survey::{AnchorSurvey, SurveyOptions, SurveyResult};
use wip_mocap::device;
use wip_mocap::device::setup_file::{SetupCheck, SetupFile};
use wip_mocap::sim::{NoiseModel, simulate_anchor_ranges};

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
        survey.add(&s.a, &s.b, s.distance_m);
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

/// `--simulate`: the survey against the truth over many simulated takes.
fn run_simulated(a: &SurveyArgs) -> Result<(), String> {
    let anchors = a.anchors.anchors()?;
    let noise = NoiseModel::parse(&a.noise)?;
    if a.trials == 0 {
        return Err("--trials must be at least 1".into());
    }
    let n = anchors.len();
    let mut errors: Vec<Vec<f64>> = vec![Vec::new(); n];
    let mut height_errors: Vec<Vec<f64>> = vec![Vec::new(); n];
    let (mut flagged, mut failed) = (0u64, 0u64);
    for trial in 0..a.trials {
        let samples = simulate_anchor_ranges(&anchors, &noise, a.seed + trial, a.seconds, 30.0, 0);
        let mut survey = AnchorSurvey::new(anchors.names.clone());
        for s in &samples {
            survey.add(
                &anchors.names[s.node_a as usize],
                &anchors.names[s.node_b as usize],
                s.distance_m,
            );
        }
        match survey.solve(&SurveyOptions::default()) {
            Ok(r) => {
                flagged += u64::from(!r.outliers.is_empty());
                for (k, got) in r.anchors.iter().enumerate() {
                    let truth = anchors.positions[k];
                    errors[k].push((got.position - truth).length());
                    height_errors[k].push((got.position.y - truth.y).abs());
                }
            }
            Err(e) => {
                failed += 1;
                eprintln!("take {}: {e}", a.seed + trial);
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
    Ok(())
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
