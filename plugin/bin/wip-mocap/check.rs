//! `wip-mocap check`: a standing check of a subject's tags (swapped pairs, a tag off its place, a loose tag,
//! dead links); or, with `--simulate`, how often it flags simulated faults and how often a clean check.

use crate::args::{SetupArgs, setup};
use crate::read_source::read_for;
use clap::Args;
use std::path::PathBuf;
use wip_mocap::calibrate::placement::{PlacementCheck, PlacementOptions};
use wip_mocap::device::{self, setup::CaptureSetup};
use wip_mocap::pipeline::calibrate::{PlacementFault, evaluate_placement};
use wip_mocap::skeleton::LayoutRegistry;

/// Flags of `wip-mocap check`.
#[derive(Args)]
pub(crate) struct CheckArgs {
    /// Source URI of the subject's tags and the anchors.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    source: Option<String>,
    /// The capture setup naming which tag sits on which site and where the anchors stand.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    setup: Option<PathBuf>,
    /// The subject's `name` in the setup (the first when absent).
    #[arg(long)]
    subject: Option<String>,
    /// Seconds of standing still to check.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Instead of a source, simulate `--trials` standing checks of bodies drawn at random with the fault
    /// `--fault` (none, swapped, moved, loose, dead-link, or all of them in turn) and report how often the
    /// check flags it and names it.
    #[arg(long)]
    simulate: bool,
    /// With `--simulate`: the fault.
    #[arg(long, default_value = "all")]
    fault: String,
    /// With `--simulate`: checks per fault (body seeds `--seed` onwards).
    #[arg(long, default_value_t = 100)]
    trials: u64,
    #[command(flatten)]
    sim: SetupArgs,
}

pub(crate) fn run_check(a: CheckArgs) -> Result<(), String> {
    if !(a.seconds > 0.0 && a.seconds.is_finite()) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    if a.simulate {
        return run_simulated(&a);
    }
    let (Some(uri), Some(path)) = (a.source.as_deref(), a.setup.as_deref()) else {
        return Err("check needs --source and --setup (or --simulate)".into());
    };
    let setup = CaptureSetup::read(path, &LayoutRegistry::default()).map_err(|e| e.to_string())?;
    let subject = match &a.subject {
        None => setup.subjects.first(),
        Some(name) => setup.subjects.iter().find(|s| &s.name == name),
    }
    .ok_or_else(|| format!("{}: no such [[subject]]", path.display()))?;
    let mut check = PlacementCheck::new(
        &subject.layout,
        &subject.site_ids,
        setup.anchors.clone(),
        &setup.anchor_ids,
    )
    .map_err(|e| e.to_string())?;
    let source = device::open_source(uri, device::DEFAULT_CAPACITY)?;
    eprintln!(
        "stand still, upright, arms hanging at your sides, feet hip-width apart: reading {} s of {uri}",
        a.seconds
    );
    read_for(&source, a.seconds, |s| {
        check.add(s.t, &s.a, &s.b, s.distance_m, s.quality)
    });
    let report = check
        .check(&PlacementOptions::default())
        .map_err(|e| format!("{uri}: {e}"))?;
    println!(
        "checked {:.1} s of `{}` ({} layout)",
        report.seconds, subject.name, subject.layout.name
    );
    for (site, p) in subject.layout.site_names().iter().zip(&report.sites) {
        println!("  {site:<8} at ({:.2}, {:.2}, {:.2}) m", p.x, p.y, p.z);
    }
    if report.findings.is_empty() {
        println!("the tags sit where the setup says");
        Ok(())
    } else {
        for f in &report.findings {
            println!("  problem: {f}");
        }
        Err(format!(
            "{} problem(s) with the placement of `{}`",
            report.findings.len(),
            subject.name
        ))
    }
}

fn run_simulated(a: &CheckArgs) -> Result<(), String> {
    let cfg = setup(&a.sim)?;
    let faults = match a.fault.as_str() {
        "all" => vec![
            PlacementFault::None,
            PlacementFault::Swapped,
            PlacementFault::Moved,
            PlacementFault::Loose,
            PlacementFault::DeadLink,
        ],
        other => vec![PlacementFault::parse(other)?],
    };
    println!(
        "{} standing checks of {} s per fault, layout {}, noise {}, anchors {:.1} m",
        a.trials,
        a.seconds,
        cfg.layout.name,
        a.sim.noise,
        (cfg.anchors.reference()[1] - cfg.anchors.reference()[0]).length()
    );
    println!("| fault | flagged | named |");
    println!("|---|---|---|");
    for fault in faults {
        let (mut flagged, mut named) = (0u64, 0u64);
        let mut example = None;
        for k in 0..a.trials {
            let o = evaluate_placement(&cfg, a.seconds, fault, a.sim.seed + k);
            flagged += u64::from(o.flagged);
            named += u64::from(o.named);
            if !o.named && example.is_none() {
                example = Some(o.note);
            }
        }
        println!(
            "| {fault:?} | {flagged} of {} | {named} of {} |",
            a.trials, a.trials
        );
        if let Some(e) = example {
            eprintln!(
                "  {fault:?}, a miss: {}",
                if e.is_empty() { "nothing flagged" } else { &e }
            );
        }
    }
    println!(
        "(flagged: the check found a problem; named: for a fault, a finding that names it; for none, nothing flagged)"
    );
    Ok(())
}
