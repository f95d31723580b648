//! End-to-end evaluation: clip → simulated UWB → frame assembly → solver → metrics.
//!
//! [`evaluate_clip`] runs one clip; [`Report`] aggregates clips (each metric is averaged over clips weighted
//! by their frame counts) and serialises to the CLI's JSON. A metric a solver cannot produce is `None`
//! (JSON `null`): PE needs all 24 joints, foot contact needs ankles and feet.

use crate::assemble::FrameAssembler;
use crate::metrics::{self, Track};
use crate::motion::Clip;
use crate::sim::{NoiseModel, RangeSample, SimConfig, simulate};
use crate::skeleton::{Anchors, SMPL24_NAMES, SensorLayout, smpl};
use crate::solve::{Reconstructs, Solver, SubjectId};
use serde::Serialize;

/// The capture setup of an evaluation.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// Sensor layout.
    pub layout: SensorLayout,
    /// Anchors.
    pub anchors: Anchors,
    /// Where the clip is put relative to the anchors.
    pub placement: Placement,
    /// Noise model.
    pub noise: NoiseModel,
    /// Seed (each clip gets its own stream derived from it).
    pub seed: u64,
    /// Pairs older than this are masked, seconds.
    pub pair_timeout_s: f64,
}

impl EvalConfig {
    /// `clip` moved to where [`EvalConfig::placement`] puts it relative to the anchors.
    pub fn place(&self, clip: &Clip) -> Clip {
        let mut clip = clip.clone();
        let c = self.anchors.centroid();
        match self.placement {
            Placement::Centred => clip.center_at(c.x, c.z),
            Placement::Start => clip.start_at(c.x, c.z),
        }
        clip
    }

    /// The simulator's settings for this setup.
    pub fn sim_config(&self) -> SimConfig {
        SimConfig {
            layout: self.layout.clone(),
            anchors: self.anchors.clone(),
            noise: self.noise.clone(),
            seed: self.seed,
        }
    }
}

/// Where [`reconstruct_clip`] puts a clip relative to the anchors. The clip's own path is kept either way;
/// only its offset differs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Placement {
    /// The clip's mean pelvis over the anchors' centroid: the take stays as close to the anchors as its
    /// path allows.
    #[default]
    Centred,
    /// The clip's first pelvis over the anchors' centroid: a take that roams leaves the anchors behind, as a
    /// performer on a floor larger than the anchors' triangle does (the wide-area evaluation).
    Start,
}

impl Placement {
    /// Parses the CLI's `--area` value: `standard` ([`Placement::Centred`]) or `wide` ([`Placement::Start`]).
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        match s {
            "standard" => Ok(Self::Centred),
            "wide" => Ok(Self::Start),
            other => Err(format!("--area must be `standard` or `wide`, got `{other}`").into()),
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Centred => "standard",
            Self::Start => "wide",
        }
    }
}

/// Metrics of one clip (metres and seconds; `None` where not computable).
#[derive(Clone, Debug, Default)]
pub struct ClipMetrics {
    /// Frames evaluated (frames with a pose).
    pub frames: usize,
    /// Frames for which the solver gave no pose (not enough data yet).
    pub frames_without_pose: usize,
    /// PE over all 24 joints.
    pub pe: Option<f64>,
    /// End-effector error.
    pub eee: Option<f64>,
    /// Global translation error.
    pub gte: Option<f64>,
    /// Geometric structure error over the evaluated joints.
    pub gse: Option<f64>,
    /// Predicted jerk over the evaluated joints.
    pub jerk: Option<f64>,
    /// True jerk over the same joints.
    pub jerk_truth: Option<f64>,
    /// Foot contact accuracy.
    pub foot_contact: Option<f64>,
    /// Foot skate.
    pub foot_skate: Option<f64>,
    /// Mean CEV(3) of the input PWD frames (fully measured frames, every 10th).
    pub input_cev: Option<f64>,
    /// Mean TIS of the input PWD frames.
    pub input_tis: Option<f64>,
    /// Mean horizontal distance of the true pelvis from the anchors' centroid, metres.
    pub pelvis_from_anchors_mean: f64,
    /// Largest horizontal distance of the true pelvis from the anchors' centroid, metres.
    pub pelvis_from_anchors_max: f64,
    /// Each evaluated sensor site's error, in layout order (where the error sits).
    pub sites: Vec<SiteError>,
    /// Each of the 24 joints' error, in SMPL order, for a solver that reconstructs the full body (empty
    /// otherwise): where PE sits.
    pub joints: Vec<SiteError>,
}

/// One sensor site's (or joint's) mean error over a clip or a report, metres.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SiteError {
    /// The site's joint, or the joint (SMPL name).
    pub joint: String,
    /// With the root aligned, as EEE measures it (0 for the root itself).
    pub aligned: f64,
    /// In the anchor frame, without alignment.
    pub world: f64,
    /// The vertical part of the world error (the height, which floor anchors observe worst).
    pub vertical: f64,
    /// The mean signed height error: above zero, the site is placed too high.
    pub height_bias: f64,
}

/// Runs one clip through the simulator, frame assembly and `solver`: the clip as placed by
/// [`EvalConfig::placement`], and one result per clip frame. `on_frame` sees every assembled frame (for input statistics).
///
/// Each pose goes to the frame whose time it shows (`Pose::t`), so a solver that shows poses late
/// (fixed-lag smoothing) is measured against the frame it reconstructs; at the clip's end the solver is
/// flushed for the poses it still holds back. A frame no pose shows keeps that step's error.
pub fn reconstruct_clip(
    clip: &Clip,
    solver: &mut dyn Solver,
    subject: SubjectId,
    cfg: &EvalConfig,
    on_frame: impl FnMut(usize, &crate::pwd::PwdFrame),
) -> (
    Clip,
    Vec<Result<crate::solve::Pose, crate::solve::SolveError>>,
) {
    let clip = cfg.place(clip);
    let samples = simulate(&clip, &cfg.sim_config());
    let mut asm = FrameAssembler::new(
        cfg.layout.sites.len(),
        cfg.anchors.clone(),
        cfg.pair_timeout_s,
    );
    // The assembler may reject a simulated sample as a real one would be: a gross outlier (the realistic
    // noise adds up to 3 m) that makes a pair on the body longer than a body can span.
    let (out, _rejected) = solve_frames(
        &samples,
        &mut asm,
        0.0,
        clip.fps,
        clip.frame_count(),
        solver,
        subject,
        on_frame,
    );
    let skipped = |f: usize| {
        crate::solve::SolveError::Runtime(format!(
            "no pose shows frame {f}: the solver's poses skipped it"
        ))
    };
    let out = out
        .into_iter()
        .enumerate()
        .map(|(f, r)| r.unwrap_or_else(|| Err(skipped(f))))
        .collect();
    (clip, out)
}

/// Assembles time-ordered `samples` into `frames` frames at `fps` from `t0` (each frame holds the samples up
/// to its time) and solves them with `solver`; `on_frame` sees every assembled frame. Each pose goes to the
/// frame whose time it shows (`Pose::t`; later poses must show later frames), so a solver that shows poses
/// late (fixed-lag smoothing) lands on the frame it reconstructs; at the end the solver is flushed for the
/// poses it still holds back. A frame no pose shows keeps that step's error, or `None`. The second value
/// counts the samples the assembler rejected.
#[allow(clippy::too_many_arguments)]
pub fn solve_frames(
    samples: &[RangeSample],
    asm: &mut FrameAssembler,
    t0: f64,
    fps: f64,
    frames: usize,
    solver: &mut dyn Solver,
    subject: SubjectId,
    mut on_frame: impl FnMut(usize, &crate::pwd::PwdFrame),
) -> (
    Vec<Option<Result<crate::solve::Pose, crate::solve::SolveError>>>,
    u64,
) {
    solver.reset(subject);
    let mut next = 0;
    let mut rejected = 0;
    let mut out: Vec<Option<Result<crate::solve::Pose, crate::solve::SolveError>>> =
        vec![None; frames];
    // The latest frame a pose was placed on: later poses must show later frames.
    let mut placed: Option<usize> = None;
    let mut place = |out: &mut Vec<Option<_>>, pose: crate::solve::Pose| {
        let g = ((pose.t - t0) * fps).round();
        if g >= 0.0 && (g as usize) < frames && placed.is_none_or(|p| g as usize > p) {
            placed = Some(g as usize);
            out[g as usize] = Some(Ok(pose));
        }
    };
    for f in 0..frames {
        let t = t0 + f as f64 / fps;
        while next < samples.len() && samples[next].t <= t + 1e-9 {
            if asm.push(&samples[next]).is_err() {
                rejected += 1;
            }
            next += 1;
        }
        let frame = asm.frame_at(t + 1e-9);
        on_frame(f, &frame);
        match solver.step(subject, &frame) {
            Ok(pose) => place(&mut out, pose),
            Err(e) => {
                out[f].get_or_insert(Err(e));
            }
        }
    }
    for pose in solver.flush(subject) {
        place(&mut out, pose);
    }
    (out, rejected)
}

/// Runs one clip through the simulator and `solver` and measures it against the clip.
pub fn evaluate_clip(
    clip: &Clip,
    solver: &mut dyn Solver,
    subject: SubjectId,
    cfg: &EvalConfig,
) -> ClipMetrics {
    let nj = smpl::COUNT;
    let (mut cev_sum, mut tis_sum, mut q_n) = (0.0, 0.0, 0usize);
    let (clip, results) = reconstruct_clip(clip, solver, subject, cfg, |f, frame| {
        if f % 10 == 0 && frame.mask.iter().all(|m| *m) {
            cev_sum += metrics::cev3(&frame.distances, frame.nodes());
            tis_sum += metrics::tis(&frame.distances, frame.nodes());
            q_n += 1;
        }
    });
    let mut truth = Vec::with_capacity(clip.joints.len());
    let mut pred = Vec::with_capacity(clip.joints.len());
    let mut valid: Option<Vec<bool>> = None;
    let mut out = ClipMetrics::default();
    for (f, r) in results.into_iter().enumerate() {
        match r {
            Ok(pose) => {
                valid.get_or_insert_with(|| pose.valid.clone());
                truth.extend_from_slice(clip.frame(f));
                pred.extend_from_slice(&pose.joints);
            }
            Err(_) => out.frames_without_pose += 1,
        }
    }
    out.frames = truth.len() / nj;
    let centroid = cfg.anchors.centroid();
    let from_anchors: Vec<f64> = (0..clip.frame_count())
        .map(|f| {
            let p = clip.frame(f)[0] - centroid;
            p.x.hypot(p.z)
        })
        .collect();
    if !from_anchors.is_empty() {
        out.pelvis_from_anchors_mean = from_anchors.iter().sum::<f64>() / from_anchors.len() as f64;
        out.pelvis_from_anchors_max = from_anchors.iter().copied().fold(0.0, f64::max);
    }
    if q_n > 0 {
        out.input_cev = Some(cev_sum / q_n as f64);
        out.input_tis = Some(tis_sum / q_n as f64);
    }
    let Some(valid) = valid else { return out };
    let (p, tr) = (Track::new(&pred, nj), Track::new(&truth, nj));
    let evaluated: Vec<usize> = (0..nj).filter(|&j| valid[j]).collect();
    let full = solver.reconstructs() == Reconstructs::FullBody && evaluated.len() == nj;
    let root = cfg.layout.sites[0].joint;
    let ee: Vec<usize> = cfg
        .layout
        .end_effectors()
        .into_iter()
        .filter(|j| valid[*j])
        .collect();
    out.pe = full.then(|| metrics::pe(p, tr, &evaluated, root));
    out.eee = (!ee.is_empty() && valid[root]).then(|| metrics::pe(p, tr, &ee, root));
    out.gte = valid[root].then(|| metrics::gte(p, tr, root));
    out.gse = (evaluated.len() >= 2).then(|| metrics::gse(p, tr, &evaluated));
    out.sites = joint_errors(p, tr, &cfg.layout.site_joints(), &valid, root);
    if full {
        out.joints = joint_errors(p, tr, &evaluated, &valid, root);
    }
    out.jerk = metrics::jerk(p, &evaluated, clip.fps);
    out.jerk_truth = metrics::jerk(tr, &evaluated, clip.fps);
    let has = |js: &[usize]| js.iter().all(|&j| valid[j]);
    out.foot_contact = has(&[smpl::L_ANKLE, smpl::R_ANKLE, smpl::L_FOOT, smpl::R_FOOT])
        .then(|| metrics::foot_contact_accuracy(p, tr, clip.fps));
    out.foot_skate = if has(&[smpl::L_FOOT, smpl::R_FOOT]) {
        metrics::foot_skate(p, tr, clip.fps)
    } else {
        None
    };
    out
}

/// The CLI's JSON report (metrics in cm, km/s³ and cm/s).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Frames evaluated in all.
    pub frames: usize,
    /// Seconds of motion evaluated.
    pub seconds: f64,
    /// Clips evaluated.
    pub clips: usize,
    /// Files skipped because they could not be read or mapped.
    pub skipped_files: usize,
    /// Frames without a pose (solver had too little data).
    pub frames_without_pose: usize,
    /// The joints the metrics were computed over.
    pub joints_evaluated: Vec<String>,
    /// PE (all 24 joints), cm.
    pub pe_cm: Option<f64>,
    /// EEE, cm.
    pub eee_cm: Option<f64>,
    /// GTE, cm.
    pub gte_cm: Option<f64>,
    /// GSE over the evaluated joints, cm.
    pub gse_cm: Option<f64>,
    /// Predicted jerk over the evaluated joints, km/s³.
    pub jerk_km_s3: Option<f64>,
    /// True jerk over the same joints, km/s³.
    pub jerk_truth_km_s3: Option<f64>,
    /// AJE, km/s³.
    pub aje_km_s3: Option<f64>,
    /// Foot contact accuracy, 0–1.
    pub foot_contact: Option<f64>,
    /// Foot skate, cm/s.
    pub foot_skate_cm_s: Option<f64>,
    /// Each sensor site's error, cm, frame-weighted over the clips that evaluate it.
    pub sites_cm: Vec<SiteError>,
    /// Each joint's error, cm, frame-weighted, for a full-body solver (empty otherwise).
    pub joints_cm: Vec<SiteError>,
    /// Mean CEV(3) of the solver's input PWDs.
    pub input_cev: Option<f64>,
    /// Mean TIS of the solver's input PWDs.
    pub input_tis: Option<f64>,
    /// `standard` (clips centred over the anchors) or `wide` (clips start over them and roam).
    pub area: String,
    /// Mean horizontal distance of the true pelvis from the anchors' centroid, metres.
    pub pelvis_from_anchors_mean_m: f64,
    /// Largest horizontal distance of the true pelvis from the anchors' centroid, metres.
    pub pelvis_from_anchors_max_m: f64,
    /// Solver name.
    pub solver: String,
    /// `sites` or `full_body`.
    pub solver_output: String,
    /// Noise model.
    pub noise: String,
    /// Layout.
    pub layout: String,
    /// Seed.
    pub seed: u64,
    /// Evaluation frame rate.
    pub fps: f64,
}

/// Accumulates clip results into a [`Report`].
#[derive(Default)]
pub struct ReportBuilder {
    clips: Vec<ClipMetrics>,
    fps: f64,
}

impl ReportBuilder {
    /// Adds one clip's metrics.
    pub fn add(&mut self, m: ClipMetrics, fps: f64) {
        self.fps = fps;
        self.clips.push(m);
    }

    /// Frame-weighted mean of a metric over the clips that have it (a clip may lack one for a reason of its
    /// own, e.g. foot skate in a clip whose feet never touch the floor); `None` when no clip has it.
    fn weighted(&self, get: impl Fn(&ClipMetrics) -> Option<f64>) -> Option<f64> {
        let mut s = 0.0;
        let mut w = 0.0;
        for c in self.clips.iter().filter(|c| c.frames > 0) {
            let Some(v) = get(c) else { continue };
            s += v * c.frames as f64;
            w += c.frames as f64;
        }
        (w > 0.0).then(|| s / w)
    }

    /// Each site's (or joint's, as `of` picks) error over every clip that evaluates it, frame-weighted, in
    /// centimetres.
    fn errors_cm(&self, of: impl Fn(&ClipMetrics) -> &[SiteError]) -> Vec<SiteError> {
        let mut out: Vec<(SiteError, f64)> = Vec::new();
        for c in self.clips.iter().filter(|c| c.frames > 0) {
            let w = c.frames as f64;
            for e in of(c) {
                let at = match out.iter().position(|(o, _)| o.joint == e.joint) {
                    Some(k) => k,
                    None => {
                        out.push((
                            SiteError {
                                joint: e.joint.clone(),
                                ..SiteError::default()
                            },
                            0.0,
                        ));
                        out.len() - 1
                    }
                };
                let (o, total) = &mut out[at];
                o.aligned += e.aligned * w;
                o.world += e.world * w;
                o.vertical += e.vertical * w;
                o.height_bias += e.height_bias * w;
                *total += w;
            }
        }
        out.into_iter()
            .map(|(mut e, w)| {
                let k = 100.0 / w;
                e.aligned *= k;
                e.world *= k;
                e.vertical *= k;
                e.height_bias *= k;
                e
            })
            .collect()
    }

    /// Builds the report.
    pub fn finish(
        &self,
        solver: &dyn Solver,
        cfg: &EvalConfig,
        skipped_files: usize,
        joints_evaluated: Vec<usize>,
    ) -> Report {
        let frames: usize = self.clips.iter().map(|c| c.frames).sum();
        let jerk = self.weighted(|c| c.jerk);
        let jerk_truth = self.weighted(|c| c.jerk_truth);
        Report {
            frames,
            seconds: frames as f64 / self.fps.max(1e-9),
            clips: self.clips.len(),
            skipped_files,
            frames_without_pose: self.clips.iter().map(|c| c.frames_without_pose).sum(),
            joints_evaluated: joints_evaluated
                .iter()
                .map(|&j| SMPL24_NAMES[j].to_string())
                .collect(),
            pe_cm: self.weighted(|c| c.pe).map(|v| v * 100.0),
            eee_cm: self.weighted(|c| c.eee).map(|v| v * 100.0),
            gte_cm: self.weighted(|c| c.gte).map(|v| v * 100.0),
            gse_cm: self.weighted(|c| c.gse).map(|v| v * 100.0),
            jerk_km_s3: jerk.map(|v| v / 1000.0),
            jerk_truth_km_s3: jerk_truth.map(|v| v / 1000.0),
            aje_km_s3: jerk.zip(jerk_truth).map(|(a, b)| (a - b).abs() / 1000.0),
            foot_contact: self.weighted(|c| c.foot_contact),
            foot_skate_cm_s: self.weighted(|c| c.foot_skate).map(|v| v * 100.0),
            sites_cm: self.errors_cm(|c| &c.sites),
            joints_cm: self.errors_cm(|c| &c.joints),
            input_cev: self.weighted(|c| c.input_cev),
            input_tis: self.weighted(|c| c.input_tis),
            area: cfg.placement.name().into(),
            pelvis_from_anchors_mean_m: self
                .weighted(|c| Some(c.pelvis_from_anchors_mean))
                .unwrap_or(0.0),
            pelvis_from_anchors_max_m: self
                .clips
                .iter()
                .map(|c| c.pelvis_from_anchors_max)
                .fold(0.0, f64::max),
            solver: solver.name(),
            solver_output: match solver.reconstructs() {
                Reconstructs::FullBody => "full_body".into(),
                Reconstructs::SitesOnly => "sites".into(),
            },
            noise: cfg.noise.describe(),
            layout: cfg.layout.name.clone(),
            seed: cfg.seed,
            fps: self.fps,
        }
    }
}

/// Each valid joint of `joints`' mean aligned, world and vertical error over the frames of `pred` and
/// `truth`.
fn joint_errors(
    pred: Track,
    truth: Track,
    joints: &[usize],
    valid: &[bool],
    root: usize,
) -> Vec<SiteError> {
    let n = truth.frames().max(1) as f64;
    joints
        .iter()
        .copied()
        .filter(|&j| valid[j])
        .map(|j| {
            let mut e = SiteError {
                joint: SMPL24_NAMES[j].to_string(),
                ..SiteError::default()
            };
            for f in 0..truth.frames() {
                let d = pred.at(f, j) - truth.at(f, j);
                e.world += d.length();
                e.vertical += d.y.abs();
                e.height_bias += d.y;
                if valid[root] {
                    e.aligned += (d - (pred.at(f, root) - truth.at(f, root))).length();
                }
            }
            e.aligned /= n;
            e.world /= n;
            e.vertical /= n;
            e.height_bias /= n;
            e
        })
        .collect()
}

/// The joints a solver's poses cover for a layout (all 24, or the sites).
pub fn joints_evaluated(solver: &dyn Solver, layout: &SensorLayout) -> Vec<usize> {
    match solver.reconstructs() {
        Reconstructs::FullBody => (0..layout.joints.len()).collect(),
        Reconstructs::SitesOnly => {
            let mut v = layout.site_joints();
            v.sort();
            v
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh};
    use crate::solve::MdsProcrustes;

    fn cfg(noise: NoiseModel) -> EvalConfig {
        EvalConfig {
            layout: SensorLayout::feet(),
            anchors: Anchors::square(3.0),
            placement: Placement::Centred,
            noise,
            seed: 0,
            pair_timeout_s: 0.2,
        }
    }

    #[test]
    fn mds_on_clean_ranges_is_exact_at_the_sites_and_degrades_with_noise() {
        let clip =
            clip_from_bvh(&demo_bvh(10.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        let layout = SensorLayout::feet();
        let mut mds = MdsProcrustes::new(layout.clone(), Anchors::square(3.0));
        let clean = evaluate_clip(&clip, &mut mds, 0, &cfg(NoiseModel::Clean));
        assert_eq!(clean.frames, clip.frame_count());
        assert!(clean.pe.is_none(), "MDS has no full body");
        assert!(clean.foot_contact.is_none(), "no ankles");
        // Not exactly zero: a foot a few mm below the estimated floor trilaterates to its mirror image above it.
        assert!(
            clean.eee.unwrap() < 1e-4 && clean.gte.unwrap() < 1e-4,
            "{clean:?}"
        );
        assert!(
            (clean.jerk.unwrap() - clean.jerk_truth.unwrap()).abs()
                < 0.05 * clean.jerk_truth.unwrap()
        );
        assert!((clean.input_cev.unwrap() - 1.0).abs() < 1e-9 && clean.input_tis.unwrap() == 1.0);
        let noisy = evaluate_clip(&clip, &mut mds, 0, &cfg(NoiseModel::paper()));
        assert!(noisy.eee.unwrap() > 0.03, "{noisy:?}");
        assert!(noisy.input_cev.unwrap() < 1.0);
        let mut b = ReportBuilder::default();
        b.add(noisy.clone(), 30.0);
        let r = b.finish(
            &mds,
            &cfg(NoiseModel::paper()),
            0,
            joints_evaluated(&mds, &layout),
        );
        assert_eq!(
            r.joints_evaluated,
            ["pelvis", "l_foot", "r_foot", "head", "l_wrist", "r_wrist"]
        );
        assert!((r.eee_cm.unwrap() - noisy.eee.unwrap() * 100.0).abs() < 1e-9);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["pe_cm"].is_null() && json["foot_contact"].is_null());
    }
}
