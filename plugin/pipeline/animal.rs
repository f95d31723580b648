//! The quadruped pipeline on a clip, and its evaluation (`wip-mocap eval --layout quadruped`).
//!
//! sites (the truth, or simulated UWB → solver) → contacts → gait cycles and their average (a blend towards
//! the template at each frame's phase, filling unmeasured sites) → foot locking. Each stage's sites are kept
//! so the report can say what each one changed.

use super::eval::{EvalConfig, SiteError, reconstruct_clip};
use crate::animal::contact::{
    CentredContactParams, ContactDetector, ContactParams, FootLock, centred_contacts, foot_skate,
    true_contacts,
};
use crate::animal::gait::{GaitAnalysis, GaitParams, GaitTemplate, noise_variance};
use crate::animal::{
    BodyFrame, QuadrupedExtras, QuadrupedSetup, standing_withers_height, withers_height,
};
use crate::motion::Clip;
use crate::solve::Solver;
use glam::DVec3;
use serde::Serialize;

/// Settings of the pipeline after the solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AnimalOptions {
    /// Lock planted feet.
    pub lock: bool,
    /// Frames over which a lock blends in and out.
    pub blend_frames: usize,
    /// The most any frame moves towards the averaged cycle (0: no averaging, 1: up to the template); within
    /// it, each site moves by how noisy it is against how consistent its cycles are
    /// ([`GaitTemplate::weight`]).
    pub gait_weight: f64,
    /// Cycle analysis settings.
    pub gait: GaitParams,
    /// How far past each frame its contacts may look, seconds. 0 decides them causally, as live: the
    /// solver's own stance test where it has one, else [`ContactDetector`] on the positions. Above 0 (a
    /// take processed offline, or a fixed-lag output shown that late) each foot stands where it moves
    /// slowly across a window centred on the frame ([`centred_contacts`]), whatever the solver.
    pub contact_lookahead_s: f64,
}

impl Default for AnimalOptions {
    fn default() -> Self {
        Self {
            lock: true,
            blend_frames: 3,
            gait_weight: 1.0,
            gait: GaitParams::default(),
            contact_lookahead_s: 0.0,
        }
    }
}

/// Every stage of the pipeline for one clip (sites per frame, in layout order, world frame).
#[derive(Clone, Debug)]
pub struct AnimalTrack {
    /// Frame rate.
    pub fps: f64,
    /// The solver's name (`truth` without one).
    pub solver: String,
    /// True sites (the clip as placed over the anchors; empty for a recorded take, which has none).
    pub truth: Vec<Vec<DVec3>>,
    /// Reconstructed sites.
    pub raw: Vec<Vec<DVec3>>,
    /// Which sites were reconstructed.
    pub valid: Vec<Vec<bool>>,
    /// After gait averaging (the raw sites where a frame has no phase).
    pub averaged: Vec<Vec<DVec3>>,
    /// After foot locking: the pipeline's output.
    pub output: Vec<Vec<DVec3>>,
    /// Detected contacts per frame.
    pub contacts: Vec<[bool; 4]>,
    /// Phase per frame.
    pub phase: Vec<Option<f64>>,
    /// Strikes, cycles and pattern.
    pub gait: GaitAnalysis,
    /// The averaged cycle, when enough cycles were accepted.
    pub template: Option<GaitTemplate>,
    /// Frames the solver gave no pose for (the last one held).
    pub frames_without_pose: usize,
    /// The subject's withers height (median over the reconstruction), metres.
    pub withers_height: f64,
    /// What each site is (`withers`, `head`, `front_left`, …; [`QuadrupedExtras::site_roles`]), for
    /// reports; empty where the caller named none.
    pub site_roles: Vec<String>,
}

/// Runs the pipeline on `clip`. `solver` None takes the true sites.
pub fn track(
    clip: &Clip,
    setup: &QuadrupedSetup,
    solver: Option<(&mut dyn Solver, &EvalConfig)>,
    opts: &AnimalOptions,
) -> Result<AnimalTrack, String> {
    if clip.skeleton != setup.layout.joints {
        return Err(format!(
            "{}: the layout `{}` belongs to another skeleton",
            clip.source, setup.layout.name
        ));
    }
    let sites = setup.layout.site_joints();
    // Contacts the solver itself found (the site tracker's stance test), per frame and foot.
    let mut solver_contacts: Vec<Option<[bool; 4]>> = Vec::new();
    let (placed, raw, valid, missing, solver_name) = match solver {
        None => {
            let raw: Vec<Vec<DVec3>> = (0..clip.frame_count())
                .map(|f| sites.iter().map(|&j| clip.frame(f)[j]).collect())
                .collect();
            let valid = vec![vec![true; sites.len()]; raw.len()];
            (clip.clone(), raw, valid, 0, "truth".to_string())
        }
        Some((solver, cfg)) => {
            if cfg.layout != setup.layout {
                return Err("the evaluation's layout is not the setup's".into());
            }
            let name = solver.name();
            let (placed, results) = reconstruct_clip(clip, solver, 0, cfg, |_, _| {});
            let (mut raw, mut valid) = (Vec::new(), Vec::new());
            let mut missing = 0;
            for (f, r) in results.into_iter().enumerate() {
                match r {
                    Ok(p) => {
                        raw.push(sites.iter().map(|&j| p.joints[j]).collect());
                        valid.push(sites.iter().map(|&j| p.valid[j]).collect());
                        let foot = |k: usize| p.stance.get(2 + k).copied().flatten();
                        solver_contacts.push(
                            (0..4)
                                .all(|k| foot(k).is_some())
                                .then(|| [0, 1, 2, 3].map(|k| foot(k).is_some_and(|s| s.planted))),
                        );
                    }
                    Err(_) => {
                        missing += 1;
                        let held = raw
                            .last()
                            .cloned()
                            .unwrap_or_else(|| sites.iter().map(|&j| placed.frame(f)[j]).collect());
                        raw.push(held);
                        valid.push(vec![false; sites.len()]);
                        solver_contacts.push(None);
                    }
                }
            }
            (placed, raw, valid, missing, name)
        }
    };
    let truth: Vec<Vec<DVec3>> = (0..placed.frame_count())
        .map(|f| sites.iter().map(|&j| placed.frame(f)[j]).collect())
        .collect();
    let mut track = after_solver(raw, valid, &solver_contacts, clip.fps, opts);
    track.solver = solver_name;
    track.truth = truth;
    track.frames_without_pose = missing;
    track.site_roles = QuadrupedExtras::parse(&setup.layout.name)
        .map(|x| x.site_roles())
        .unwrap_or_else(|_| setup.layout.site_names());
    Ok(track)
}

/// The pipeline after the solver, on reconstructed sites (layout order: withers, head, four feet first),
/// which sites each frame measured, and the contacts the solver itself found (the site tracker's stance
/// test; `None` for a frame it said nothing about): contacts, gait cycles and their average, foot locking.
/// The result's `solver`, `truth` and `frames_without_pose` are left for the caller.
pub fn after_solver(
    raw: Vec<Vec<DVec3>>,
    valid: Vec<Vec<bool>>,
    solver_contacts: &[Option<[bool; 4]>],
    fps: f64,
    opts: &AnimalOptions,
) -> AnimalTrack {
    let h = withers_height(&raw).max(0.05);
    // With a lookahead, the centred window on the reconstructed feet (it sees a step's length, where a
    // causal test sees one noisy speed). Causally, the solver's own stance test where it has one (it sees
    // each foot's velocity and its uncertainty), else the detector on the reconstructed positions; a frame
    // the solver says nothing about keeps the previous frame's contacts.
    let contacts: Vec<[bool; 4]> = if opts.contact_lookahead_s > 0.0 {
        let p = CentredContactParams::for_height(h, opts.contact_lookahead_s);
        let feet: Vec<Vec<bool>> = (0..4)
            .map(|k| {
                let pos: Vec<DVec3> = raw.iter().map(|s| s[2 + k]).collect();
                let measured: Vec<bool> = valid.iter().map(|v| v[2 + k]).collect();
                centred_contacts(&pos, &measured, fps, &p)
            })
            .collect();
        (0..raw.len())
            .map(|f| [0, 1, 2, 3].map(|k| feet[k][f]))
            .collect()
    } else if solver_contacts.iter().any(Option::is_some) {
        let mut last = [false; 4];
        solver_contacts
            .iter()
            .map(|c| {
                last = c.unwrap_or(last);
                last
            })
            .collect()
    } else {
        let mut det = ContactDetector::new(ContactParams::for_height(h), 4);
        raw.iter()
            .zip(&valid)
            .enumerate()
            .map(|(f, (s, v))| {
                let feet: Vec<Option<DVec3>> =
                    (0..4).map(|k| v[2 + k].then_some(s[2 + k])).collect();
                let c = det.update(f as f64 / fps, &feet);
                [c[0], c[1], c[2], c[3]]
            })
            .collect()
    };
    let mut gait = GaitAnalysis::new(&contacts, fps, opts.gait);
    let frames_bf: Vec<BodyFrame> = raw.iter().map(|s| BodyFrame::from_sites(s)).collect();
    let body: Vec<Vec<DVec3>> = raw
        .iter()
        .zip(&frames_bf)
        .map(|(s, bf)| s.iter().map(|p| bf.to_body(*p)).collect())
        .collect();
    let template = if opts.gait_weight > 0.0 {
        gait.average(&body, &[])
    } else {
        None
    };
    let noise = noise_variance(&body, &valid);
    let phase: Vec<Option<f64>> = (0..raw.len()).map(|f| gait.phase(f)).collect();
    let averaged: Vec<Vec<DVec3>> = (0..raw.len())
        .map(|f| match (&template, phase[f]) {
            (Some(t), Some(ph)) => t
                .apply(
                    &body[f],
                    &valid[f],
                    ph,
                    &standing_still(&noise, &contacts[f]),
                    opts.gait_weight,
                )
                .into_iter()
                .map(|b| frames_bf[f].to_world(b))
                .collect(),
            _ => raw[f].clone(),
        })
        .collect();
    let mut lock = FootLock::new(4, opts.blend_frames);
    let output = averaged
        .iter()
        .zip(&contacts)
        .map(|(s, c)| {
            let mut out = s.clone();
            if opts.lock {
                let feet: Vec<DVec3> = s[2..6].to_vec();
                for (k, p) in lock.update(&feet, c).into_iter().enumerate() {
                    out[2 + k] = p;
                }
            }
            out
        })
        .collect();
    AnimalTrack {
        fps,
        solver: String::new(),
        truth: Vec::new(),
        raw,
        valid,
        averaged,
        output,
        contacts,
        phase,
        gait,
        template,
        frames_without_pose: 0,
        withers_height: h,
        site_roles: Vec::new(),
    }
}

/// The noise variances of one frame's sites with the planted feet's set to zero: a foot that stands is
/// not pulled towards the template (that would move it in the world; locking holds it instead).
fn standing_still(noise: &[f64], contacts: &[bool; 4]) -> Vec<f64> {
    let mut n = noise.to_vec();
    for (k, _) in contacts.iter().enumerate().filter(|(_, c)| **c) {
        if let Some(v) = n.get_mut(2 + k) {
            *v = 0.0;
        }
    }
    n
}

/// What the evaluation measured on one clip, or on several (frame-weighted means).
#[derive(Clone, Debug, Default, Serialize)]
pub struct AnimalReport {
    /// Clip name (or `all`).
    pub clip: String,
    /// Frames evaluated.
    pub frames: usize,
    /// Frames without a pose.
    pub frames_without_pose: usize,
    /// Mean site position error, reconstruction, cm.
    pub sensor_error_cm: f64,
    /// Mean site position error after gait averaging, cm.
    pub sensor_error_averaged_cm: f64,
    /// Foot skate of the true feet (the floor of what is reachable), cm/s.
    pub foot_skate_truth_cm_s: f64,
    /// Foot skate of the reconstructed feet, cm/s.
    pub foot_skate_raw_cm_s: f64,
    /// Foot skate after gait averaging, cm/s.
    pub foot_skate_averaged_cm_s: f64,
    /// Foot skate after averaging and locking (the output), cm/s.
    pub foot_skate_locked_cm_s: f64,
    /// Share of foot-frames whose detected contact equals the true one.
    pub contact_accuracy: f64,
    /// Detected contacts that are true.
    pub contact_precision: f64,
    /// True contacts that are detected.
    pub contact_recall: f64,
    /// Frames with a gait phase (in an accepted cycle).
    pub frames_with_phase: usize,
    /// Cycles accepted for the average / found.
    pub cycles_accepted: usize,
    /// Cycles found.
    pub cycles: usize,
    /// The gait pattern of the detected contacts.
    pub pattern: String,
    /// The gait pattern of the true contacts.
    pub pattern_truth: String,
    /// Each site's error in cm, in the layout's order (withers, head, the feet, …), the reconstruction
    /// before gait averaging: `aligned` with the withers on the true withers, `world`, its `vertical`
    /// part and the `height_bias` (where the error sits: floor anchors see a paw's height worst).
    pub sites: Vec<SiteError>,
}

/// Each site's mean errors (cm) of `pred` against `truth`, named by the layout's roles.
fn site_errors(pred: &[Vec<DVec3>], truth: &[Vec<DVec3>], roles: &[String]) -> Vec<SiteError> {
    let n = truth.len().max(1) as f64;
    let sites = truth.first().map_or(0, |f| f.len());
    (0..sites)
        .map(|i| {
            let mut e = SiteError {
                joint: roles.get(i).cloned().unwrap_or_else(|| format!("site {i}")),
                ..SiteError::default()
            };
            for (p, q) in pred.iter().zip(truth) {
                let d = p[i] - q[i];
                e.world += d.length();
                e.vertical += d.y.abs();
                e.height_bias += d.y;
                e.aligned += (d - (p[0] - q[0])).length();
            }
            for v in [
                &mut e.aligned,
                &mut e.world,
                &mut e.vertical,
                &mut e.height_bias,
            ] {
                *v *= 100.0 / n;
            }
            e
        })
        .collect()
}

fn site_error(a: &[Vec<DVec3>], b: &[Vec<DVec3>]) -> f64 {
    let (mut s, mut n) = (0.0, 0);
    for (x, y) in a.iter().zip(b) {
        for (p, q) in x.iter().zip(y) {
            s += (*p - *q).length();
            n += 1;
        }
    }
    s / n.max(1) as f64
}

impl AnimalReport {
    /// Measures a track against its truth.
    pub fn measure(name: &str, t: &AnimalTrack) -> Self {
        let n = t.truth.len();
        let h_truth = standing_withers_height(&t.truth).max(0.05);
        let truth_feet: Vec<Vec<bool>> = (0..4)
            .map(|k| {
                let p: Vec<DVec3> = t.truth.iter().map(|s| s[2 + k]).collect();
                true_contacts(&p, t.fps, h_truth)
            })
            .collect();
        let skate = |frames: &[Vec<DVec3>]| {
            let mut v = Vec::new();
            for (k, planted) in truth_feet.iter().enumerate() {
                let p: Vec<DVec3> = frames.iter().map(|s| s[2 + k]).collect();
                if let Some(s) = foot_skate(&p, planted, t.fps) {
                    v.push(s);
                }
            }
            100.0 * v.iter().sum::<f64>() / v.len().max(1) as f64
        };
        let (mut agree, mut tp, mut det, mut pos) = (0usize, 0usize, 0usize, 0usize);
        for f in 0..n {
            for (k, tf) in truth_feet.iter().enumerate() {
                let (d, tr) = (t.contacts[f][k], tf[f]);
                agree += (d == tr) as usize;
                tp += (d && tr) as usize;
                det += d as usize;
                pos += tr as usize;
            }
        }
        let truth_contacts: Vec<[bool; 4]> = (0..n)
            .map(|f| [0, 1, 2, 3].map(|k| truth_feet[k][f]))
            .collect();
        let truth_gait = GaitAnalysis::new(&truth_contacts, t.fps, GaitParams::default());
        Self {
            clip: name.into(),
            frames: n,
            frames_without_pose: t.frames_without_pose,
            sensor_error_cm: 100.0 * site_error(&t.raw, &t.truth),
            sensor_error_averaged_cm: 100.0 * site_error(&t.averaged, &t.truth),
            foot_skate_truth_cm_s: skate(&t.truth),
            foot_skate_raw_cm_s: skate(&t.raw),
            foot_skate_averaged_cm_s: skate(&t.averaged),
            foot_skate_locked_cm_s: skate(&t.output),
            contact_accuracy: agree as f64 / (4 * n).max(1) as f64,
            contact_precision: tp as f64 / det.max(1) as f64,
            contact_recall: tp as f64 / pos.max(1) as f64,
            frames_with_phase: t.phase.iter().filter(|p| p.is_some()).count(),
            cycles_accepted: t.gait.accepted(),
            cycles: t.gait.cycles.len(),
            pattern: t.gait.pattern.describe().into(),
            pattern_truth: truth_gait.pattern.describe().into(),
            sites: site_errors(&t.raw, &t.truth, &t.site_roles),
        }
    }

    /// Frame-weighted means of several clips' reports (counts summed; patterns not combined).
    pub fn combine(reports: &[AnimalReport]) -> Self {
        let n: usize = reports.iter().map(|r| r.frames).sum();
        let w = |f: fn(&AnimalReport) -> f64| {
            reports.iter().map(|r| f(r) * r.frames as f64).sum::<f64>() / n.max(1) as f64
        };
        Self {
            clip: "all".into(),
            frames: n,
            frames_without_pose: reports.iter().map(|r| r.frames_without_pose).sum(),
            sensor_error_cm: w(|r| r.sensor_error_cm),
            sensor_error_averaged_cm: w(|r| r.sensor_error_averaged_cm),
            foot_skate_truth_cm_s: w(|r| r.foot_skate_truth_cm_s),
            foot_skate_raw_cm_s: w(|r| r.foot_skate_raw_cm_s),
            foot_skate_averaged_cm_s: w(|r| r.foot_skate_averaged_cm_s),
            foot_skate_locked_cm_s: w(|r| r.foot_skate_locked_cm_s),
            contact_accuracy: w(|r| r.contact_accuracy),
            contact_precision: w(|r| r.contact_precision),
            contact_recall: w(|r| r.contact_recall),
            frames_with_phase: reports.iter().map(|r| r.frames_with_phase).sum(),
            cycles_accepted: reports.iter().map(|r| r.cycles_accepted).sum(),
            cycles: reports.iter().map(|r| r.cycles).sum(),
            pattern: String::new(),
            pattern_truth: String::new(),
            sites: reports
                .first()
                .map(|first| {
                    let mut all = first.sites.clone();
                    for (i, e) in all.iter_mut().enumerate() {
                        let mean = |f: fn(&SiteError) -> f64| {
                            reports
                                .iter()
                                .filter_map(|r| r.sites.get(i).map(|s| f(s) * r.frames as f64))
                                .sum::<f64>()
                                / n.max(1) as f64
                        };
                        e.aligned = mean(|s| s.aligned);
                        e.world = mean(|s| s.world);
                        e.vertical = mean(|s| s.vertical);
                        e.height_bias = mean(|s| s.height_bias);
                    }
                    all
                })
                .unwrap_or_default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::animal::procedural::{ProceduralGait, procedural_clip};
    use crate::animal::retarget::QuadrupedRetargeter;
    use crate::rig::{RigSkeleton, generate};
    use crate::sim::NoiseModel;
    use crate::skeleton::Anchors;
    use crate::solve::MdsProcrustes;

    fn camel_walk(seconds: f64) -> Clip {
        let spec = generate::camel();
        let rig = QuadrupedRetargeter::new(
            RigSkeleton::from_gltf(&spec.to_glb().unwrap(), "camel").unwrap(),
        )
        .unwrap();
        procedural_clip(&rig, ProceduralGait::Trot, seconds, 30.0)
    }

    /// The trot's true sites and contacts, frame by frame.
    fn trot_sites(seconds: f64) -> (Vec<Vec<DVec3>>, Vec<[bool; 4]>) {
        let clip = camel_walk(seconds);
        let setup = QuadrupedSetup::for_clip(&clip, "quadruped").unwrap();
        let joints = setup.layout.site_joints();
        let sites: Vec<Vec<DVec3>> = (0..clip.frame_count())
            .map(|f| joints.iter().map(|&j| clip.frame(f)[j]).collect())
            .collect();
        let h = standing_withers_height(&sites);
        let per_foot: Vec<Vec<bool>> = (0..4)
            .map(|k| {
                let p: Vec<DVec3> = sites.iter().map(|s| s[2 + k]).collect();
                true_contacts(&p, 30.0, h)
            })
            .collect();
        let contacts = (0..sites.len())
            .map(|f| [0, 1, 2, 3].map(|k| per_foot[k][f]))
            .collect();
        (sites, contacts)
    }

    #[test]
    fn online_gait_averaging_leaves_true_sites_and_removes_noise_once_the_trot_is_steady() {
        use crate::animal::gait::{GaitParams, OnlineGaitAverage};
        let (sites, contacts) = trot_sites(24.0);
        let valid = vec![true; 6];
        let mean_error = |out: &[Vec<DVec3>], from: usize| -> f64 {
            let (mut s, mut n) = (0.0, 0);
            for (o, t) in out.iter().zip(&sites).skip(from) {
                for (p, q) in o.iter().zip(t) {
                    s += (*p - *q).length();
                    n += 1;
                }
            }
            s / n as f64
        };
        // True sites: nothing measurable changes.
        let mut avg = OnlineGaitAverage::new(30.0, 10.0, 1.0, GaitParams::default(), 1.0);
        let out: Vec<Vec<DVec3>> = (0..sites.len())
            .map(|f| avg.push(f as f64 / 30.0, &sites[f], &valid, contacts[f]))
            .collect();
        assert!(avg.cycles() >= 3, "no template from a steady trot");
        assert!(mean_error(&out, 0) < 0.003, "{}", mean_error(&out, 0));
        // 5 cm of white noise per axis: the averaged sites are nearer the truth than the noisy ones.
        let mut rng = crate::sim::rng::Rng::new(3);
        let noisy: Vec<Vec<DVec3>> = sites
            .iter()
            .map(|s| {
                s.iter()
                    .map(|p| *p + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05)
                    .collect()
            })
            .collect();
        let mut avg = OnlineGaitAverage::new(30.0, 10.0, 1.0, GaitParams::default(), 1.0);
        let mut weights = Vec::new();
        let out: Vec<Vec<DVec3>> = (0..noisy.len())
            .map(|f| {
                let o = avg.push(f as f64 / 30.0, &noisy[f], &valid, contacts[f]);
                weights.push(avg.weight());
                o
            })
            .collect();
        let from = 12 * 30; // once the window holds a steady run
        assert!(weights[from..].iter().any(|w| *w > 0.1), "never averaged");
        let (raw, averaged) = (mean_error(&noisy, from), mean_error(&out, from));
        assert!(averaged < 0.97 * raw, "averaged {averaged} vs raw {raw}");
        // Off: the frames pass through.
        let mut off = OnlineGaitAverage::new(30.0, 10.0, 1.0, GaitParams::default(), 0.0);
        for f in 0..noisy.len() {
            assert_eq!(
                off.push(f as f64 / 30.0, &noisy[f], &valid, contacts[f]),
                noisy[f]
            );
        }
    }

    #[test]
    fn the_truth_pipeline_finds_the_trot_and_locking_removes_skate() {
        let clip = camel_walk(20.0);
        let setup = QuadrupedSetup::for_clip(&clip, "quadruped").unwrap();
        let t = track(&clip, &setup, None, &AnimalOptions::default()).unwrap();
        let r = AnimalReport::measure("trot", &t);
        assert!(r.contact_accuracy > 0.85, "{r:?}");
        assert!(r.pattern.starts_with("trot"), "{r:?}");
        assert!(r.cycles_accepted >= 15, "{r:?}");
        // Averaging leaves true sites (almost) where they are: their noise estimate is near zero, and a
        // planted foot is not pulled at all, so the feet that do not slide still do not.
        assert!(r.sensor_error_averaged_cm < 0.3, "{r:?}");
        assert!(r.foot_skate_averaged_cm_s < 0.5, "{r:?}");
        assert!(r.foot_skate_locked_cm_s < 0.5, "{r:?}");
    }

    #[test]
    fn with_a_lookahead_contacts_come_from_the_centred_window_and_not_the_solver() {
        let (sites, truth) = trot_sites(20.0);
        let valid = vec![vec![true; 6]; sites.len()];
        // A solver that calls every foot planted at every frame.
        let planted = vec![Some([true; 4]); sites.len()];
        let agree = |c: &[[bool; 4]]| {
            let n = c
                .iter()
                .zip(&truth)
                .map(|(a, b)| (0..4).filter(|&k| a[k] == b[k]).count());
            n.sum::<usize>() as f64 / (4 * c.len()) as f64
        };
        let causal = after_solver(
            sites.clone(),
            valid.clone(),
            &planted,
            30.0,
            &Default::default(),
        );
        assert!(
            causal.contacts.iter().all(|c| *c == [true; 4]),
            "the solver's own"
        );
        let opts = AnimalOptions {
            contact_lookahead_s: 0.2,
            ..Default::default()
        };
        let centred = after_solver(sites, valid, &planted, 30.0, &opts);
        assert!(
            agree(&centred.contacts) > 0.8
                && agree(&centred.contacts) > agree(&causal.contacts) + 0.2,
            "centred {} vs the solver's {}",
            agree(&centred.contacts),
            agree(&causal.contacts)
        );
    }

    #[test]
    fn noisy_sites_come_back_and_the_stages_help() {
        let clip = camel_walk(30.0);
        let setup = QuadrupedSetup::for_clip(&clip, "quadruped").unwrap();
        let cfg = EvalConfig {
            layout: setup.layout.clone(),
            anchors: Anchors::square(5.0),
            placement: crate::pipeline::eval::Placement::Centred,
            noise: NoiseModel::paper(),
            seed: 1,
            pair_timeout_s: 0.2,
        };
        let mut mds = MdsProcrustes::new(cfg.layout.clone(), cfg.anchors.clone());
        let t = track(
            &clip,
            &setup,
            Some((&mut mds, &cfg)),
            &AnimalOptions::default(),
        )
        .unwrap();
        let r = AnimalReport::measure("trot", &t);
        assert!(r.sensor_error_cm < 40.0, "{r:?}");
        assert!(r.sensor_error_averaged_cm < r.sensor_error_cm, "{r:?}");
        assert!(
            r.foot_skate_locked_cm_s < 0.5 * r.foot_skate_raw_cm_s,
            "{r:?}"
        );
        assert!(r.contact_accuracy > 0.65, "{r:?}");
        assert!(r.pattern.starts_with("trot"), "{r:?}");
        // Each site's error, named by its role; their world errors average to the site error, the
        // withers' aligned error is zero, and the clips' report combines them frame-weighted.
        let names: Vec<&str> = r.sites.iter().map(|e| e.joint.as_str()).collect();
        assert_eq!(
            names,
            [
                "withers",
                "head",
                "front_left",
                "front_right",
                "rear_left",
                "rear_right"
            ]
        );
        let mean_world = r.sites.iter().map(|e| e.world).sum::<f64>() / 6.0;
        assert!((mean_world - r.sensor_error_cm).abs() < 1e-9, "{r:?}");
        assert!(r.sites[0].aligned == 0.0 && r.sites.iter().all(|e| e.vertical <= e.world));
        let both = AnimalReport::combine(&[r.clone(), r.clone()]);
        assert!((both.sites[3].height_bias - r.sites[3].height_bias).abs() < 1e-9);
    }
}
