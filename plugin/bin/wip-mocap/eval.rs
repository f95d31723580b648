//! `wip-mocap eval`: motion → simulated UWB → solver → metrics, for humans and quadrupeds.

use clap::Args;
use std::path::PathBuf;
use wip_mocap::motion::dataset::{find_bvh_files, relative_paths, split_files};
use wip_mocap::motion::load_clip;
use wip_mocap::pipeline::eval::{ReportBuilder, evaluate_clip, joints_evaluated};

use crate::args::{
    AnimalArgs, ConversionArgs, Feet, RuntimeArgs, SetupArgs, animal_clip, bar, clip_options,
    demo_clip, make_solver, or_skip, parse_split, runs_the_tracker, setup, setup_for_layout,
};

#[derive(Args)]
pub(crate) struct EvalArgs {
    /// A BVH file or a directory of them; the built-in demo walk when absent.
    #[arg(long)]
    pub(crate) motion: Option<PathBuf>,
    /// Solver: `wip` (the built-in WiP-H model), `wip-si` (built-in WiP-SI), `track` (the site tracker,
    /// geometry only), `multilateration` (per-frame least squares), `mds`, or a WiP model file
    /// `PATH.onnx`; with a quadruped layout also `truth` (the true sites, to measure the pipeline after
    /// the solver alone).
    #[arg(long, default_value = "wip")]
    pub(crate) solver: String,
    #[command(flatten)]
    pub(crate) runtime: RuntimeArgs,
    #[command(flatten)]
    pub(crate) conv: ConversionArgs,
    #[command(flatten)]
    pub(crate) setup: SetupArgs,
    #[command(flatten)]
    pub(crate) animal: AnimalArgs,
    /// Evaluate only one side of the dataset split (`val` or `train`), chosen by the same rule as
    /// `dataset build --split val=F --seed S`.
    #[arg(long)]
    pub(crate) only_split: Option<String>,
    /// Validation share for `--only-split`, as `val=0.1`.
    #[arg(long, default_value = "val=0.1")]
    pub(crate) split: String,
    /// Seed of the split for `--only-split`.
    #[arg(long, default_value_t = 0)]
    pub(crate) split_seed: u64,
    /// Write the report as JSON here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
}

pub(crate) fn run_eval(a: EvalArgs) -> Result<(), String> {
    if a.setup.layout.starts_with("quadruped") {
        return run_eval_quadruped(a);
    }
    if a.animal.scale != 1.0 {
        return Err("--scale applies to quadruped layouts (--layout quadruped…)".into());
    }
    let opts = clip_options(&a.conv)?;
    let cfg = setup(&a.setup)?;
    let mut solver = make_solver(&a.solver, &cfg, &a.runtime, &Feet::human(&cfg.layout))?;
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
            let files = split_side(&a, path)?;
            source = format!("{} ({} files)", path.display(), files.len());
            let pb = bar(files.len(), "files");
            for (k, f) in files.iter().enumerate() {
                pb.set_message(
                    f.file_name()
                        .map(|n| n.to_string_lossy().to_string())
                        .unwrap_or_default(),
                );
                if let Some(clip) = or_skip(&pb, load_clip(f, &opts)) {
                    let mut c = cfg.clone();
                    c.seed = cfg.seed.wrapping_add(k as u64);
                    report.add(evaluate_clip(&clip, solver.as_mut(), 0, &c), clip.fps);
                } else {
                    skipped += 1;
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

/// The BVH files under `path`, only those on the `--only-split` side when it is given (the rule of
/// `dataset build --split val=F --seed S`).
fn split_side(a: &EvalArgs, path: &std::path::Path) -> Result<Vec<PathBuf>, String> {
    let files = find_bvh_files(path).map_err(|e| e.to_string())?;
    let Some(which) = &a.only_split else {
        return Ok(files);
    };
    let want_val = match which.as_str() {
        "val" => true,
        "train" => false,
        other => {
            return Err(format!(
                "--only-split must be `val` or `train`, got `{other}`"
            ));
        }
    };
    let val = split_files(
        &relative_paths(path, &files),
        parse_split(&a.split)?,
        a.split_seed,
    );
    let files: Vec<PathBuf> = files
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
    Ok(files)
}

/// `eval --layout quadruped…`: the animal pipeline on each clip (sites, contacts, gait, locking).
pub(crate) fn run_eval_quadruped(a: EvalArgs) -> Result<(), String> {
    use wip_mocap::animal::QuadrupedSetup;
    use wip_mocap::pipeline::animal::{AnimalReport, track};
    let path = a
        .motion
        .as_ref()
        .ok_or("--layout quadruped needs --motion (a quadruped BVH file or a directory of them)")?;
    let files = split_side(&a, path)?;
    let opts = a.animal.options(&a.runtime.smoothing)?;
    let mut reports = Vec::new();
    let pb = bar(files.len(), "files");
    for (k, f) in files.iter().enumerate() {
        let Some(clip) = or_skip(
            &pb,
            animal_clip(f, &a.conv).and_then(|c| a.animal.resize(c)),
        ) else {
            continue;
        };
        let setup = QuadrupedSetup::for_clip(&clip, &a.setup.layout)?;
        let mut cfg = setup_for_layout(&a.setup, setup.layout.clone())?;
        cfg.seed = cfg.seed.wrapping_add(k as u64);
        let t = if a.solver == "truth" {
            track(&clip, &setup, None, &opts)?
        } else {
            // The site tracker tests the paws for stance, alone or under WiP; a first pass measures the
            // body's height.
            let feet = if runs_the_tracker(&a.solver) {
                Feet::quadruped(&clip, &cfg)
            } else {
                Feet::none()
            };
            let mut solver = make_solver(&a.solver, &cfg, &a.runtime, &feet)?;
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
    println!(
        "by site      {} (withers-aligned/world/height/height bias cm)",
        all.sites
            .iter()
            .map(|e| format!(
                "{} {:.1}/{:.1}/{:.1}/{:+.1}",
                e.joint, e.aligned, e.world, e.vertical, e.height_bias
            ))
            .collect::<Vec<_>>()
            .join(", ")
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

pub(crate) fn print_report(r: &wip_mocap::pipeline::eval::Report, source: &str) {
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
    if !r.sites_cm.is_empty() {
        let sites: Vec<String> = r
            .sites_cm
            .iter()
            .map(|e| {
                format!(
                    "{} {:.1}/{:.1}/{:.1}/{:+.1}",
                    e.joint, e.aligned, e.world, e.vertical, e.height_bias
                )
            })
            .collect();
        println!(
            "by site      {} (aligned/world/height/height bias cm)",
            sites.join(", ")
        );
    }
    if !r.joints_cm.is_empty() {
        let joints: Vec<String> = r
            .joints_cm
            .iter()
            .map(|e| format!("{} {:.1}", e.joint, e.aligned))
            .collect();
        println!("by joint     {} (aligned cm)", joints.join(", "));
    }
    println!(
        "input PWD    CEV {}  TIS {}",
        f(r.input_cev, "", 3),
        f(r.input_tis, "", 3)
    );
}
