//! The offline pipeline behind `wip-mocap drive`: motion → (simulated UWB → solver, or the truth) →
//! retargeting with limb IK on a rig → the rig with a glTF animation, and a report. Humanoids go through
//! [`drive`], recorded takes through [`drive_recording`] (from their file, writing glTF and BVH:
//! [`export_take`]); quadrupeds through [`drive_quadruped`]
//! (effectors: the four feet and the head).

use super::animal::{self as animal_eval, AnimalOptions};
use super::eval::{EvalConfig, reconstruct_clip, solve_frames};
use crate::animal::QuadrupedSetup;
use crate::animal::contact::{foot_skate, true_contacts};
use crate::animal::retarget::{QuadrupedRetargeter, SiteMapping};
use crate::assemble::FrameAssembler;
use crate::metrics::{self, Track};
use crate::motion::{Clip, MapFile};
use crate::recording::Recording;
use crate::rig::RigSkeleton;
use crate::rig::animate::animated_glb;
use crate::rig::retarget::{HumanoidMap, Retargeter};
use crate::sim::RangeSample;
use crate::skeleton::Anchors;
use crate::skeleton::smpl;
use crate::solve::{Pose, Reconstructs, Solver};
use glam::DVec3;
use serde::Serialize;
use std::time::Instant;

/// What `drive` measured (the JSON of `--json`).
#[derive(Clone, Debug, Serialize)]
pub struct DriveReport {
    /// The glTF rig file.
    pub rig: String,
    /// The naming family the bone matcher recognised.
    pub rig_family: String,
    /// The solver (`truth` feeds the ground-truth joints straight to IK).
    pub solver: String,
    /// Frames written.
    pub frames: usize,
    /// Frames the solver gave no pose for (the previous pose is held in the animation).
    pub frames_without_pose: usize,
    /// Mean distance between the rig's driven hands and feet and their (scaled) targets, cm.
    pub effector_error_cm: f64,
    /// The largest such distance, cm.
    pub effector_error_max_cm: f64,
    /// Humanoids: mean distance the rig's proportions moved the hand and foot targets from the scaled
    /// motion (limb targets follow the rig's shoulders and hips). Quadrupeds: mean distance the body was
    /// moved so the (locked) feet stay reachable. cm.
    pub effector_shift_cm: f64,
    /// Largest relative change of a bone's length (bones whose translation is driven excluded), %.
    pub bone_length_change_pct: f64,
    /// Horizontal speed of the rig's feet while the (scaled) truth's feet are planted, cm/s.
    pub foot_skate_cm_s: Option<f64>,
    /// Median retargeting + IK time per frame, ms.
    pub ik_ms_per_frame: f64,
    /// Scale applied to the motion (rig leg length / subject leg length; quadrupeds: withers heights).
    pub scale: f64,
    /// The rig's size, to read the errors against: its rest height (humanoids) or withers height above the
    /// feet (quadrupeds), in the file's units (glTF says metres; some files use centimetres).
    pub rig_height_m: f64,
}

/// What `drive` produces.
pub struct Driven {
    /// The rig with the motion as one glTF animation.
    pub glb: Vec<u8>,
    /// The same motion as BVH.
    pub bvh: Result<crate::motion::bvh::Bvh, String>,
    /// The report.
    pub report: DriveReport,
}

/// Drives `rig` (GLB bytes) with `clip`. `solver` None uses the ground-truth joints.
pub fn drive(
    rig: &[u8],
    rig_name: &str,
    map_file: Option<&MapFile>,
    clip: &Clip,
    solver: Option<(&mut dyn Solver, &EvalConfig)>,
) -> Result<Driven, String> {
    let sk = RigSkeleton::from_gltf(rig, rig_name).map_err(|e| e.to_string())?;
    let map = HumanoidMap::for_rig(&sk, map_file, rig_name)?;
    let rt = Retargeter::new(sk.clone(), map.clone());
    // The joints to retarget, per frame, and the truth they are compared with (both placed alike).
    let (truth_clip, joints, missing, solver_name) = match solver {
        None => (
            clip.clone(),
            (0..clip.frame_count())
                .map(|f| clip.frame(f).to_vec())
                .collect::<Vec<_>>(),
            0,
            "truth".to_string(),
        ),
        Some((solver, cfg)) => {
            if solver.reconstructs() != Reconstructs::FullBody {
                return Err(format!(
                    "{} reconstructs the sensor sites only; driving a humanoid needs all 24 joints (use --solver truth or a WiP-H model)",
                    solver.name()
                ));
            }
            let name = solver.name();
            let (placed, results) = reconstruct_clip(clip, solver, 0, cfg, |_, _| {});
            let mut held: Option<Vec<DVec3>> = None;
            let mut missing = 0;
            let mut out = Vec::with_capacity(results.len());
            for (f, r) in results.into_iter().enumerate() {
                let j = match r {
                    Ok(p) => p.joints,
                    Err(_) => {
                        missing += 1;
                        held.clone().unwrap_or_else(|| placed.frame(f).to_vec())
                    }
                };
                held = Some(j.clone());
                out.push(j);
            }
            (placed, out, missing, name)
        }
    };
    retarget_and_export(
        rig,
        rig_name,
        &sk,
        &rt,
        &joints,
        Some(&truth_clip),
        missing,
        clip.fps,
        &clip.name,
        solver_name,
    )
}

/// The poses of a recorded take, one per frame at `fps` from its first sample: the samples (nodes
/// remapped by `remap`, see [`Recording::layout`]) assembled as they arrived and solved by `solver`
/// ([`solve_frames`]). A frame the solver gave no pose for is `None`; the second value counts the samples
/// the assembler rejected.
pub fn solve_recording(
    rec: &Recording,
    remap: &[u16],
    anchors: &Anchors,
    solver: &mut dyn Solver,
    fps: f64,
) -> (Vec<Option<Pose>>, u64) {
    let mut samples: Vec<RangeSample> = rec
        .samples
        .iter()
        .map(|s| RangeSample {
            node_a: remap[s.node_a as usize],
            node_b: remap[s.node_b as usize],
            ..*s
        })
        .collect();
    samples.sort_by(|a, b| a.t.total_cmp(&b.t));
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return (Vec::new(), 0);
    };
    let (t0, t1) = (first.t, last.t);
    let count = ((t1 - t0) * fps).floor() as usize + 1;
    let mut asm = FrameAssembler::new(rec.sites, anchors.clone(), 0.2);
    let (poses, rejected) = solve_frames(&samples, &mut asm, t0, fps, count, solver, 0, |_, _| {});
    (
        poses.into_iter().map(|p| p.and_then(Result::ok)).collect(),
        rejected,
    )
}

/// A take's poses ([`solve_recording`] at its header's anchors) and its first pose; errors say that the
/// take has no anchors, or that the solver gave no pose at all. `take` names it.
fn solve_take(
    rec: &Recording,
    remap: &[u16],
    take: &str,
    solver: &mut dyn Solver,
    fps: f64,
) -> Result<(Vec<Option<Pose>>, Pose), String> {
    let anchors = rec.anchors.clone().ok_or_else(|| {
        format!("{take}: the recording has no `# anchors:` header, so its ranges cannot be placed")
    })?;
    let name = solver.name();
    let (poses, _) = solve_recording(rec, remap, &anchors, solver, fps);
    let first = poses
        .iter()
        .flatten()
        .next()
        .cloned()
        .ok_or_else(|| format!("{take}: {name} gave no pose for any frame"))?;
    Ok((poses, first))
}

/// Drives a humanoid `rig` (GLB bytes) with a recorded take: [`solve_recording`] through `solver` (a
/// full-body solver built for the take's layout and anchors, see [`Recording::layout`]), then retargeting as
/// in [`drive`]. A frame without a pose holds the nearest earlier one (the first pose before it, at the
/// start). There is no truth, so the report has no foot skate.
#[allow(clippy::too_many_arguments)]
pub fn drive_recording(
    rig: &[u8],
    rig_name: &str,
    map_file: Option<&MapFile>,
    rec: &Recording,
    remap: &[u16],
    take: &str,
    solver: &mut dyn Solver,
    fps: f64,
) -> Result<Driven, String> {
    if solver.reconstructs() != Reconstructs::FullBody {
        return Err(format!(
            "{} reconstructs the sensor sites only; driving a humanoid needs all 24 joints (use a WiP-H model)",
            solver.name()
        ));
    }
    let sk = RigSkeleton::from_gltf(rig, rig_name).map_err(|e| e.to_string())?;
    let map = HumanoidMap::for_rig(&sk, map_file, rig_name)?;
    let rt = Retargeter::new(sk.clone(), map);
    let name = solver.name();
    let (poses, first) = solve_take(rec, remap, take, solver, fps)?;
    let first = first.joints;
    let missing = poses.iter().filter(|p| p.is_none()).count();
    let mut held = first;
    let joints: Vec<Vec<DVec3>> = poses
        .into_iter()
        .map(|p| {
            if let Some(p) = p {
                held = p.joints;
            }
            held.clone()
        })
        .collect();
    retarget_and_export(
        rig, rig_name, &sk, &rt, &joints, None, missing, fps, take, name,
    )
}

/// A recorded take exported from its file: what [`export_take`] wrote and measured.
#[derive(Clone, Debug)]
pub struct ExportedTake {
    /// The report of the drive.
    pub report: DriveReport,
    /// The last data row, cut off before its newline (a recorder killed while writing), which was left out.
    pub torn_tail: Option<crate::recording::TornTail>,
}

/// Exports the take recorded at `take` (a recording with a `# sites:` and an `# anchors:` header, as
/// `wip-mocap record --setup` and `UwbDevices::start_recording` write) onto a humanoid `rig` (GLB bytes):
/// the rig with the motion as one glTF animation at `glb_out`, and the motion as BVH at `bvh_out` if given.
/// `solver` is built for the take's layout and anchors (a full-body solver, e.g. WiP-H with fixed-lag
/// smoothing: the take is complete, so waiting for later frames costs nothing). Errors name the file.
#[allow(clippy::too_many_arguments)]
pub fn export_take(
    take: &std::path::Path,
    rig: &[u8],
    rig_name: &str,
    map_file: Option<&MapFile>,
    solver: impl FnOnce(&crate::skeleton::SensorLayout, &Anchors) -> Result<Box<dyn Solver>, String>,
    fps: f64,
    glb_out: &std::path::Path,
    bvh_out: Option<&std::path::Path>,
) -> Result<ExportedTake, String> {
    let origin = take.display().to_string();
    let file = std::fs::File::open(take).map_err(|e| format!("{origin}: {e}"))?;
    let rec = crate::recording::read_recording(std::io::BufReader::new(file), &origin)
        .map_err(|e| e.to_string())?;
    let (layout, remap) = rec.layout(&crate::skeleton::LayoutRegistry::default(), &origin)?;
    let anchors = rec
        .anchors
        .clone()
        .ok_or_else(|| format!("{origin}: the recording has no `# anchors:` header"))?;
    let mut solver = solver(&layout, &anchors)?;
    let name = take
        .file_stem()
        .map_or_else(|| origin.clone(), |s| s.to_string_lossy().to_string());
    let driven = drive_recording(
        rig,
        rig_name,
        map_file,
        &rec,
        &remap,
        &name,
        solver.as_mut(),
        fps,
    )?;
    std::fs::write(glb_out, &driven.glb).map_err(|e| format!("{}: {e}", glb_out.display()))?;
    if let Some(path) = bvh_out {
        driven.bvh?.write(path).map_err(|e| e.to_string())?;
    }
    Ok(ExportedTake {
        report: driven.report,
        torn_tail: rec.torn_tail,
    })
}

/// Retargets per-frame SMPL joints onto a humanoid rig and writes the animation; `truth` (the same frames'
/// true joints) gives the foot skate, which is `None` without it.
#[allow(clippy::too_many_arguments)]
fn retarget_and_export(
    rig: &[u8],
    rig_name: &str,
    sk: &RigSkeleton,
    rt: &Retargeter,
    joints: &[Vec<DVec3>],
    truth: Option<&Clip>,
    missing: usize,
    fps: f64,
    take: &str,
    solver_name: String,
) -> Result<Driven, String> {
    let map = rt.map();
    let scale = rt.scale_for(&joints[0]);
    let effectors = [smpl::L_WRIST, smpl::R_WRIST, smpl::L_ANKLE, smpl::R_ANKLE];
    let (mut frames, mut times) = (Vec::new(), Vec::new());
    let (mut sum_e, mut n_e, mut max_e, mut max_l) = (0.0f64, 0usize, 0.0f64, 0.0f64);
    let mut sum_shift = 0.0f64;
    let (mut rig_track, mut truth_track) = (Vec::new(), Vec::new());
    for (f, j) in joints.iter().enumerate() {
        let t0 = Instant::now();
        let p = rt.retarget(j, scale);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        // Effector error against the retargeting's own targets (the scaled reconstruction).
        for &e in &effectors {
            let b = map.bone[e].expect("required");
            let d = f64::from((p.world[b] - p.targets[e]).length()) * 100.0;
            sum_e += d;
            n_e += 1;
            sum_shift += f64::from((p.targets[e] - p.scaled[e]).length()) * 100.0;
            max_e = max_e.max(d);
        }
        max_l = max_l.max(f64::from(rt.bone_length_change_pct(&p.world)));
        // Foot skate: the rig's feet (mapped toe, else ankle) against the scaled truth's contacts.
        if let Some(truth) = truth {
            let scaled = |q: DVec3| q * f64::from(scale);
            let tp = truth.frame(f);
            let mut rig24: Vec<DVec3> = tp.iter().map(|q| scaled(*q)).collect();
            for (jj, b) in map.bone.iter().enumerate() {
                if let Some(b) = b {
                    rig24[jj] = p.world[*b].as_dvec3();
                }
            }
            for (foot, ankle) in [(smpl::L_FOOT, smpl::L_ANKLE), (smpl::R_FOOT, smpl::R_ANKLE)] {
                if map.bone[foot].is_none() {
                    rig24[foot] = p.world[map.bone[ankle].expect("required")].as_dvec3();
                }
            }
            rig_track.extend(rig24);
            truth_track.extend(tp.iter().map(|q| scaled(*q)));
        }
        frames.push(p.local);
    }
    let translated: Vec<bool> = (0..sk.len()).map(|k| rt.moves_translation(k)).collect();
    let (glb, bvh) = export(
        rig,
        rig_name,
        sk,
        &frames,
        &translated,
        fps,
        take,
        &solver_name,
    )?;
    let report = DriveReport {
        rig: rig_name.into(),
        rig_family: map.family.clone(),
        solver: solver_name,
        frames: frames.len(),
        frames_without_pose: missing,
        effector_error_cm: sum_e / n_e.max(1) as f64,
        effector_error_max_cm: max_e,
        effector_shift_cm: sum_shift / n_e.max(1) as f64,
        bone_length_change_pct: max_l,
        foot_skate_cm_s: truth
            .and_then(|_| {
                metrics::foot_skate(
                    Track::new(&rig_track, smpl::COUNT),
                    Track::new(&truth_track, smpl::COUNT),
                    fps,
                )
            })
            .map(|v| v * 100.0),
        ik_ms_per_frame: median(times),
        scale: f64::from(scale),
        rig_height_m: {
            let rest = sk.rest_positions();
            let (lo, hi) = rest
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), p| {
                    (l.min(p.y), h.max(p.y))
                });
            f64::from(hi - lo)
        },
    };
    Ok(Driven { glb, bvh, report })
}

/// Drives a quadruped `rig` (GLB bytes) with an animal `clip` through the quadruped pipeline
/// ([`crate::pipeline::animal::track`]: sites, contacts, gait averaging, foot locking) and
/// [`QuadrupedRetargeter`]. `layout` is a quadruped layout name (`quadruped`, `quadruped+tail`, …);
/// `solver` None uses the true sites.
pub fn drive_quadruped(
    rig: &[u8],
    rig_name: &str,
    clip: &Clip,
    layout: &str,
    solver: Option<(&mut dyn Solver, &EvalConfig)>,
    opts: &AnimalOptions,
) -> Result<Driven, String> {
    let sk = RigSkeleton::from_gltf(rig, rig_name).map_err(|e| e.to_string())?;
    let rt = QuadrupedRetargeter::new(sk.clone()).map_err(|e| format!("{rig_name}: {e}"))?;
    let setup = QuadrupedSetup::for_clip(clip, layout)?;
    let track = animal_eval::track(clip, &setup, solver, opts)?;
    // The layout's pelvis and tail-tip tags, when it has them (`+pelvis`, `+tail`).
    let site_of = |joint: usize| setup.layout.sites.iter().position(|s| s.joint == joint);
    let pelvis_site = site_of(setup.parts.pelvis());
    let tail_site = setup.parts.tail.last().and_then(|&t| site_of(t));
    animate_quadruped(
        rig,
        rig_name,
        &rt,
        &track,
        (pelvis_site, tail_site),
        &clip.name,
        &format!("quadruped, layout {layout}"),
    )
}

/// Drives a quadruped `rig` (GLB bytes) with a recorded take of an animal's six tags (withers, head, then
/// the front left, front right, rear left and rear right feet, in the take's site order): the take through
/// `solver` (a sites-only solver built for its layout and anchors: the site tracker, MDS or WiP-SI), then
/// the quadruped pipeline after the solver ([`animal_eval::after_solver`]: contacts, gait averaging, foot
/// locking) and [`QuadrupedRetargeter`]. There is no truth, so the report has no foot skate.
#[allow(clippy::too_many_arguments)]
pub fn drive_quadruped_recording(
    rig: &[u8],
    rig_name: &str,
    rec: &Recording,
    remap: &[u16],
    take: &str,
    solver: &mut dyn Solver,
    fps: f64,
    opts: &AnimalOptions,
) -> Result<Driven, String> {
    if rec.sites < 6 {
        return Err(format!(
            "{take}: a quadruped take needs six sites (withers, head, four feet), it has {}",
            rec.sites
        ));
    }
    let sk = RigSkeleton::from_gltf(rig, rig_name).map_err(|e| e.to_string())?;
    let rt = QuadrupedRetargeter::new(sk).map_err(|e| format!("{rig_name}: {e}"))?;
    let name = solver.name();
    let (poses, first) = solve_take(rec, remap, take, solver, fps)?;
    // Sites in the take's order (the pose's first joints); a frame without a pose holds the last one.
    let (mut raw, mut valid, mut contacts) = (Vec::new(), Vec::new(), Vec::new());
    let mut held = first;
    let mut missing = 0;
    for p in poses {
        let measured = p.is_some();
        if let Some(p) = p {
            held = p;
        } else {
            missing += 1;
        }
        let sites: Vec<usize> = (0..rec.sites).collect();
        raw.push(sites.iter().map(|&j| held.joints[j]).collect());
        valid.push(sites.iter().map(|&j| measured && held.valid[j]).collect());
        let foot = |k: usize| held.stance.get(2 + k).copied().flatten();
        contacts.push(
            (measured && (0..4).all(|k| foot(k).is_some()))
                .then(|| [0, 1, 2, 3].map(|k| foot(k).is_some_and(|s| s.planted))),
        );
    }
    let mut track = animal_eval::after_solver(raw, valid, &contacts, fps, opts);
    track.solver = name;
    track.frames_without_pose = missing;
    animate_quadruped(
        rig,
        rig_name,
        &rt,
        &track,
        (None, None),
        take,
        "quadruped, recorded take",
    )
}

/// A quadruped pipeline's output sites onto the rig (mapped at its proportions, solved by quadruped IK),
/// exported, with the report; foot skate where the track has its truth. `extra_sites` are the pelvis and
/// tail-tip sites' indices, when the layout has them.
fn animate_quadruped(
    rig: &[u8],
    rig_name: &str,
    rt: &QuadrupedRetargeter,
    track: &animal_eval::AnimalTrack,
    (pelvis_site, tail_site): (Option<usize>, Option<usize>),
    take: &str,
    family: &str,
) -> Result<Driven, String> {
    let sk = rt.skeleton();
    let mapping = SiteMapping::new(rt, &track.output, pelvis_site, tail_site);
    let truth_mapping = (!track.truth.is_empty())
        .then(|| SiteMapping::new(rt, &track.truth, pelvis_site, tail_site));
    let feet = rt.parts().feet();
    let (mut frames, mut times) = (Vec::new(), Vec::new());
    let (mut sum_e, mut n_e, mut max_e, mut max_l, mut sum_shift) =
        (0.0f64, 0usize, 0.0f64, 0.0f64, 0.0f64);
    let mut rig_feet: [Vec<DVec3>; 4] = Default::default();
    let mut truth_feet: [Vec<DVec3>; 4] = Default::default();
    for (f, sites) in track.output.iter().enumerate() {
        let targets = mapping.targets(sites);
        let t0 = Instant::now();
        let pose = rt.solve(&targets);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        let mut effectors: Vec<(usize, glam::Vec3)> =
            feet.iter().copied().zip(targets.feet).collect();
        effectors.push((rt.parts().head(), targets.head));
        for (j, goal) in effectors {
            let d = f64::from((pose.world[j] - goal).length()) * 100.0;
            sum_e += d;
            n_e += 1;
            max_e = max_e.max(d);
        }
        sum_shift += f64::from(pose.root_shift) * 100.0;
        max_l = max_l.max(f64::from(rt.bone_length_change_pct(&pose.world)));
        if let Some(tm) = &truth_mapping {
            let truth_targets = tm.targets(&track.truth[f]);
            for k in 0..4 {
                rig_feet[k].push(pose.world[feet[k]].as_dvec3());
                truth_feet[k].push(truth_targets.feet[k].as_dvec3());
            }
        }
        frames.push(pose.local);
    }
    // Foot skate of the rig's feet over the frames where the (mapped) true feet are planted.
    let h = f64::from(rt.withers_height);
    let skate: Vec<f64> = (0..4)
        .filter_map(|k| {
            let planted = true_contacts(&truth_feet[k], track.fps, h);
            foot_skate(&rig_feet[k], &planted, track.fps)
        })
        .collect();
    let translated: Vec<bool> = (0..sk.len()).map(|k| rt.moves_translation(k)).collect();
    let solver_name = track.solver.clone();
    let (glb, bvh) = export(
        rig,
        rig_name,
        sk,
        &frames,
        &translated,
        track.fps,
        take,
        &solver_name,
    )?;
    let report = DriveReport {
        rig: rig_name.into(),
        rig_family: family.into(),
        solver: solver_name,
        frames: frames.len(),
        frames_without_pose: track.frames_without_pose,
        effector_error_cm: sum_e / n_e.max(1) as f64,
        effector_error_max_cm: max_e,
        effector_shift_cm: sum_shift / frames.len().max(1) as f64,
        bone_length_change_pct: max_l,
        foot_skate_cm_s: (!skate.is_empty())
            .then(|| 100.0 * skate.iter().sum::<f64>() / skate.len() as f64),
        ik_ms_per_frame: median(times),
        scale: mapping.scale,
        rig_height_m: f64::from(rt.withers_height),
    };
    Ok(Driven { glb, bvh, report })
}

/// The driven frames as the rig with one glTF animation, and as BVH.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn export(
    rig: &[u8],
    rig_name: &str,
    sk: &RigSkeleton,
    frames: &[Vec<crate::rig::LocalTransform>],
    translated: &[bool],
    fps: f64,
    take: &str,
    solver_name: &str,
) -> Result<(Vec<u8>, Result<crate::motion::bvh::Bvh, String>), String> {
    let title = format!("{take} ({solver_name})");
    let glb = animated_glb(rig, rig_name, sk, frames, translated, fps, &title)?;
    let bvh = crate::rig::bvh_export::to_bvh(sk, frames, translated, fps);
    Ok((glb, bvh))
}

/// Median of per-frame times, ms (0 without frames).
fn median(mut times: Vec<f64>) -> f64 {
    times.sort_by(f64::total_cmp);
    times.get(times.len() / 2).copied().unwrap_or(0.0)
}
