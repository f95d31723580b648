//! `wip-mocap drive`: motion → solver → retargeting onto a glTF rig → an animated `.glb`, a BVH, a report.

use clap::Args;
use std::path::PathBuf;
use wip_mocap::motion::load_clip;

use crate::args::{
    AnimalArgs, ConversionArgs, Feet, RuntimeArgs, SetupArgs, animal_clip, clip_options, demo_clip,
    make_solver, read_map, runs_the_tracker, setup, setup_for_layout,
};

#[derive(Args)]
pub(crate) struct DriveArgs {
    /// The rig (.glb with its buffer embedded).
    #[arg(long)]
    pub(crate) rig: PathBuf,
    /// A BVH file; the built-in demo walk when absent.
    #[arg(long, conflicts_with = "recording")]
    pub(crate) motion: Option<PathBuf>,
    /// A recorded take (`record`, `simulate`): its ranges, solved at `--fps`, drive the rig instead of a
    /// motion. Its header says which sites and anchors it holds: a human layout's drive a humanoid rig,
    /// an animal's six (withers, head, front left, front right, rear left, rear right foot) a quadruped.
    #[arg(long)]
    pub(crate) recording: Option<PathBuf>,
    /// Explicit bone map for the rig (TOML, the skeleton map format) where names are not recognised.
    #[arg(long)]
    pub(crate) map: Option<PathBuf>,
    /// `truth` (the motion's own joints straight to IK; the default with `--motion`), `wip` (the default
    /// with a human `--recording`), or a WiP-H model `PATH.onnx`; for a quadruped layout also `mds` or
    /// `wip-si`, and for an animal's take (six sites no human layout has) `track` (its default), `mds` or
    /// `wip-si`.
    #[arg(long)]
    pub(crate) solver: Option<String>,
    #[command(flatten)]
    pub(crate) runtime: RuntimeArgs,
    #[command(flatten)]
    pub(crate) setup: SetupArgs,
    #[command(flatten)]
    pub(crate) animal: AnimalArgs,
    /// Frame rate of the motion and the animation.
    #[arg(long, default_value_t = 30.0)]
    pub(crate) fps: f64,
    /// Output .glb (the rig with one animation).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Write the report as JSON here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
    /// Also write the motion as BVH here.
    #[arg(long)]
    pub(crate) bvh: Option<PathBuf>,
}

pub(crate) fn run_drive(a: DriveArgs) -> Result<(), String> {
    let conv = ConversionArgs {
        fps: a.fps,
        map: None,
        units: "auto".into(),
        up: "auto".into(),
    };
    let rig = std::fs::read(&a.rig).map_err(|e| format!("{}: {e}", a.rig.display()))?;
    let rig_name = a.rig.display().to_string();
    if let Some(path) = &a.recording {
        return drive_take(&a, path, &rig, &rig_name);
    }
    let solver_name = a.solver.clone().unwrap_or_else(|| "truth".into());
    if a.setup.layout.starts_with("quadruped") {
        use wip_mocap::animal::QuadrupedSetup;
        use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
        if a.map.is_some() {
            return Err(
                "--map applies to humanoid rigs; quadruped parts are found by shape".into(),
            );
        }
        let clip = match &a.motion {
            Some(p) => a.animal.resize(animal_clip(p, &conv)?)?,
            None => {
                // The project's own procedural trot, on the rig itself.
                let sk = wip_mocap::rig::RigSkeleton::from_gltf(&rig, &rig_name)
                    .map_err(|e| e.to_string())?;
                let rt = wip_mocap::animal::retarget::QuadrupedRetargeter::new(sk)?;
                procedural_clip(&rt, ProceduralGait::Trot, 10.0, a.fps)
            }
        };
        let opts = a.animal.options(&a.runtime.smoothing)?;
        let driven = if solver_name == "truth" {
            wip_mocap::pipeline::drive::drive_quadruped(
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
            let feet = if runs_the_tracker(&solver_name) {
                Feet::quadruped(&clip, &cfg)
            } else {
                Feet::none()
            };
            let mut solver = make_solver(&solver_name, &cfg, &a.runtime, &feet)?;
            wip_mocap::pipeline::drive::drive_quadruped(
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
    if a.animal.scale != 1.0 {
        return Err("--scale applies to quadruped layouts (--layout quadruped…)".into());
    }
    let opts = clip_options(&conv)?;
    let clip = match &a.motion {
        None => demo_clip(&opts),
        Some(p) => load_clip(p, &opts).map_err(|e| e.to_string())?,
    };
    let map = read_map(a.map.as_deref())?;
    let driven = if solver_name == "truth" {
        wip_mocap::pipeline::drive::drive(&rig, &rig_name, map.as_ref(), &clip, None)?
    } else {
        let cfg = setup(&a.setup)?;
        let mut solver = make_solver(&solver_name, &cfg, &a.runtime, &Feet::human(&cfg.layout))?;
        wip_mocap::pipeline::drive::drive(
            &rig,
            &rig_name,
            map.as_ref(),
            &clip,
            Some((solver.as_mut(), &cfg)),
        )?
    };
    write_driven(&a, driven)
}

/// `drive --recording`: a recorded take through a solver onto a humanoid rig.
fn drive_take(
    a: &DriveArgs,
    path: &std::path::Path,
    rig: &[u8],
    rig_name: &str,
) -> Result<(), String> {
    let human = a.setup.layout != "quadruped" && is_human_take(path)?;
    if !human {
        return drive_animal_take(a, path, rig, rig_name);
    }
    let solver_name = a.solver.clone().unwrap_or_else(|| "wip".into());
    if solver_name == "truth" {
        return Err(
            "a recording has no truth to drive with: use --solver wip or a WiP-H model file".into(),
        );
    }
    let map = read_map(a.map.as_deref())?;
    let exported = wip_mocap::pipeline::drive::export_take(
        path,
        rig,
        rig_name,
        map.as_ref(),
        |layout, anchors| {
            let cfg = crate::args::measured_config(layout.clone(), anchors.clone());
            make_solver(&solver_name, &cfg, &a.runtime, &Feet::human(&cfg.layout))
        },
        a.fps,
        &a.out,
        a.bvh.as_deref(),
    )?;
    if let Some(torn) = exported.torn_tail {
        eprintln!(
            "warning: {}:{}: the last row was cut off ({} bytes) and is left out",
            path.display(),
            torn.line,
            torn.bytes
        );
    }
    print_report(a, &exported.report)
}

/// Whether a take's sites are a human layout's (else it is an animal's six tags).
fn is_human_take(path: &std::path::Path) -> Result<bool, String> {
    let origin = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| format!("{origin}: {e}"))?;
    let rec = wip_mocap::recording::read_recording_header(std::io::BufReader::new(file), &origin)
        .map_err(|e| e.to_string())?;
    match rec.layout(&wip_mocap::skeleton::LayoutRegistry::default(), &origin) {
        Ok(_) => Ok(true),
        Err(e) if rec.sites == 0 => Err(e), // a raw take: which tag is where is not known
        Err(_) => Ok(false),
    }
}

/// `drive --recording` of an animal's take (sites no human layout has: withers, head, four feet): the
/// site tracker (or `--solver mds|wip-si`), the quadruped pipeline and quadruped IK. The tracker's stance
/// test scales with the body, which a first pass without it measures.
fn drive_animal_take(
    a: &DriveArgs,
    path: &std::path::Path,
    rig: &[u8],
    rig_name: &str,
) -> Result<(), String> {
    use wip_mocap::pipeline::drive::{drive_quadruped_recording, solve_recording};
    use wip_mocap::skeleton::SensorLayout;
    let origin = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| format!("{origin}: {e}"))?;
    let rec = wip_mocap::recording::read_recording(std::io::BufReader::new(file), &origin)
        .map_err(|e| e.to_string())?;
    if rec.sites != 6 {
        return Err(format!(
            "{origin}: its {} sites are no human layout's, and an animal's take has six (withers, head, front left, front right, rear left, rear right foot)",
            rec.sites
        ));
    }
    let layout = SensorLayout::sites_only("recorded", &rec.nodes[..rec.sites])?;
    let anchors = rec
        .anchors
        .clone()
        .ok_or_else(|| format!("{origin}: the recording has no `# anchors:` header"))?;
    let cfg = crate::args::measured_config(layout, anchors.clone());
    let remap: Vec<u16> = (0..rec.nodes.len() as u16).collect();
    let solver_name = a.solver.clone().unwrap_or_else(|| "track".into());
    if matches!(solver_name.as_str(), "truth" | "wip" | "wip-h") {
        return Err(format!(
            "an animal's take goes through a sites-only solver: track, mds or wip-si, not {solver_name}"
        ));
    }
    // The body's height for the stance test: the withers over the feet, from a first pass.
    let mut first = make_solver("multilateration", &cfg, &a.runtime, &Feet::none())?;
    let (poses, _) = solve_recording(&rec, &remap, &anchors, first.as_mut(), a.fps);
    let sites: Vec<Vec<glam::DVec3>> = poses.into_iter().flatten().map(|p| p.joints).collect();
    let feet = Feet::quadruped_measured(&sites);
    let mut solver = make_solver(&solver_name, &cfg, &a.runtime, &feet)?;
    let take = path
        .file_stem()
        .map_or_else(|| origin.clone(), |s| s.to_string_lossy().to_string());
    let driven = drive_quadruped_recording(
        rig,
        rig_name,
        &rec,
        &remap,
        &take,
        solver.as_mut(),
        a.fps,
        &a.animal.options(&a.runtime.smoothing)?,
    )?;
    write_driven(a, driven)
}

pub(crate) fn write_driven(
    a: &DriveArgs,
    driven: wip_mocap::pipeline::drive::Driven,
) -> Result<(), String> {
    std::fs::write(&a.out, &driven.glb).map_err(|e| format!("{}: {e}", a.out.display()))?;
    if let Some(p) = &a.bvh {
        driven.bvh?.write(p).map_err(|e| e.to_string())?;
    }
    print_report(a, &driven.report)
}

/// Prints the drive's report and writes it as JSON where `--json` asks.
fn print_report(
    a: &DriveArgs,
    report: &wip_mocap::pipeline::drive::DriveReport,
) -> Result<(), String> {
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
        let text = serde_json::to_string_pretty(report).map_err(|e| e.to_string())?;
        std::fs::write(out, text + "\n").map_err(|e| format!("{}: {e}", out.display()))?;
    }
    Ok(())
}
