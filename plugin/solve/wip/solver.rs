//! [`WipSolver`]: the autoregressive loop of the module docs on an `ort` session.

use super::backend::{self, ActiveBackend};
use super::contract::{Contract, Variant};
use super::{WipError, WipModel, WipOptions};
use crate::pwd::{PwdFrame, plausible_range};
use crate::skeleton::{Anchors, SMPL24_NAMES, SensorLayout};
use crate::solve::multilateration::{Multilateration, place_sites};
use crate::solve::site_fusion::{MeasuredSite, NetworkError, SiteLimb, measure_sites};
use crate::solve::site_tracker::{SiteEstimate, SiteStatus, SiteTracker, TrackerMode};
use crate::solve::smoothing::PoseSmoother;
use crate::solve::{Pose, Reconstructs, SolveError, Solver, SubjectId};
use glam::{DMat3, DVec3};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Timing of the last batched step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepTiming {
    /// Subjects in the batch that ran the model.
    pub batch: usize,
    /// The whole `step_many` call: preparation, inference, post-processing.
    pub total: Duration,
    /// The `Session::run` call alone.
    pub inference: Duration,
}

/// Two poses less than this apart show the same frame (half a frame at 30 Hz), seconds.
const SAME_FRAME_S: f64 = 1.0 / 60.0;

/// The first pelvis–head range that can start a subject's scale is shorter than this, metres.
const MAX_FIRST_SCALE_M: f64 = 5.0;
/// Later pelvis–head ranges join the running scale only within this share of it.
const SCALE_TOLERANCE: f64 = 0.5;
/// The runtime error of a model output that is NaN or infinite.
const NON_FINITE_OUTPUT: &str = "the model returned a non-finite output";

/// One subject's live state.
struct SubjectState {
    scale_sum: f64,
    scale_count: u64,
    /// W × N × N predicted PWDs (normalised), oldest first; empty before start-up.
    prev: Vec<f32>,
    /// W × M × M measurements (normalised, masked entries 0), oldest first.
    meas: Vec<f32>,
    /// W × M × M masks (1 valid, 0 masked).
    mask: Vec<f32>,
    /// W × M × 3 measured-prior positions (normalised), each computed once, when its frame arrived.
    pos: Vec<f32>,
    /// W × M measured-prior availability (1: all three anchor ranges; anchors 1).
    avail: Vec<f32>,
    /// The pose smoother's state (anchor frame, metres).
    smoother: PoseSmoother,
    /// Site fusion's running estimate of the model's site error.
    network_error: NetworkError,
    /// The model's own σ per output node (metres) of its recent raw poses, oldest first, by frame time:
    /// fusion of a smoothed pose takes the σ of the frame it shows (models with a `sigma` output).
    sigmas: std::collections::VecDeque<(f64, Vec<f64>)>,
    last: Option<Pose>,
    last_t: Option<f64>,
}

impl SubjectState {
    fn new() -> Self {
        Self {
            scale_sum: 0.0,
            scale_count: 0,
            prev: Vec::new(),
            meas: Vec::new(),
            mask: Vec::new(),
            pos: Vec::new(),
            avail: Vec::new(),
            smoother: PoseSmoother::default(),
            network_error: NetworkError::default(),
            sigmas: std::collections::VecDeque::new(),
            last: None,
            last_t: None,
        }
    }

    fn scale(&self) -> f64 {
        self.scale_sum / self.scale_count as f64
    }
}

/// The sites one frame's ranges place, in measured order (`None`: not placed).
type MeasuredSites = Vec<Option<MeasuredSite>>;

/// A prepared frame waiting for the batched run.
struct Prepared {
    slot: usize,
    subject: SubjectId,
    t: f64,
    confidence: f32,
    /// The sites placed from this frame's ranges, or the site tracker's estimates (empty without site
    /// fusion).
    measured: MeasuredSites,
    /// The time the site tracker's estimates show (fixed-lag: `delay_s` before the frame).
    measured_t: f64,
}

/// The WiP model as a [`Solver`] for any number of subjects.
pub struct WipSolver {
    contract: Contract,
    model_name: String,
    session: Session,
    backend: ActiveBackend,
    layout: SensorLayout,
    opts: WipOptions,
    /// Anchor-frame → world rotation (columns: the anchors' x, up, z axes) and origin.
    to_world: (DMat3, DVec3),
    /// Rig anchor–anchor distances, metres (3 × 3).
    anchor_pwd: [[f64; 3]; 3],
    /// The anchors in their own frame, where the model works (`o` at the origin, `x` on +X).
    frame_anchors: Anchors,
    /// Output node of each measured site, root first.
    site_nodes: Vec<usize>,
    /// How each site's fusion correction spreads over the body (empty for WiP-SI, which outputs sites).
    site_limbs: Vec<SiteLimb>,
    subjects: HashMap<SubjectId, SubjectState>,
    /// The site tracker that measures the sites for fusion, in the anchors' own frame (see
    /// [`WipOptions::site_tracker`]).
    tracker: Option<SiteTracker>,
    rejected: u64,
    rejected_scale: u64,
    timing: StepTiming,
    // Reused batch buffers.
    in_prev: Vec<f32>,
    in_meas: Vec<f32>,
    in_mask: Vec<f32>,
    in_pos: Vec<f32>,
    in_avail: Vec<f32>,
}

impl WipSolver {
    /// Starts (or joins) the process's backend and loads the model for `layout`.
    pub fn new(model: &WipModel, layout: SensorLayout, opts: WipOptions) -> Result<Self, WipError> {
        let c = &model.contract;
        let source = model.source.clone();
        let layout_err = |message: String| WipError::Layout {
            model: source.clone(),
            message,
        };
        if layout.sites.len() != c.sites() {
            return Err(layout_err(format!(
                "the model measures {} sites, layout `{}` has {}",
                c.sites(),
                layout.name,
                layout.sites.len()
            )));
        }
        if c.variant == Variant::Human {
            if c.node_names[..c.body_nodes()] != SMPL24_NAMES.map(String::from)[..] {
                return Err(layout_err(
                    "a WiP-H model must output the 24 SMPL joints in SMPL order".into(),
                ));
            }
            if layout.joints.len() != c.body_nodes()
                || layout.site_names() != c.measured_nodes[..c.sites()]
            {
                return Err(layout_err(format!(
                    "the model was trained on sites {:?}; layout `{}` has {:?}",
                    &c.measured_nodes[..c.sites()],
                    layout.name,
                    layout.site_names()
                )));
            }
        }
        if let Some(smoothing) = &opts.smoothing {
            smoothing.validate()?;
        }
        if let Some(fusion) = &opts.site_fusion {
            fusion.validate()?;
        }
        if opts.reset_after_s.is_nan() || opts.reset_after_s <= 0.0 {
            return Err(WipError::Options(
                format!(
                    "reset_after_s must be more than 0, got {}",
                    opts.reset_after_s
                )
                .into(),
            ));
        }
        let rt = backend::runtime(opts.backend)?;
        let session_err = |message: String| WipError::Session {
            model: source.clone(),
            backend: rt.backend.describe(),
            message,
        };
        let session = Session::builder(&rt.env)
            .map_err(|e| session_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| session_err(e.to_string()))?
            .with_intra_threads(opts.threads.max(1))
            .map_err(|e| session_err(e.to_string()))?
            .commit_from_memory(model.bytes())
            .map_err(|e| session_err(e.to_string()))?;

        let a = &opts.anchors.positions;
        let ex = (a[1] - a[0]).normalize_or(DVec3::X);
        let toward_z = a[2] - a[0];
        let ez = (toward_z - ex * toward_z.dot(ex)).normalize_or(DVec3::Z);
        let ey = ez.cross(ex);
        let mut anchor_pwd = [[0.0; 3]; 3];
        for (i, row) in anchor_pwd.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (a[i] - a[j]).length();
            }
        }
        if anchor_pwd[0][1] < 0.2 || anchor_pwd[0][2] < 0.2 || anchor_pwd[1][2] < 0.2 {
            return Err(WipError::Options(
                "the three anchors must be at least 0.2 m apart".into(),
            ));
        }
        let rot = DMat3::from_cols(ex, ey, ez);
        let in_frame = |p: DVec3| rot.transpose() * (p - a[0]);
        // The model sees the reference anchors; the tracker ranges against every anchor.
        let mut frame_anchors = Anchors::new(in_frame(a[1]).x, in_frame(a[2]));
        for (name, &p) in opts.anchors.names.iter().zip(a).skip(3) {
            frame_anchors.names.push(name.clone());
            frame_anchors.positions.push(in_frame(p));
        }
        let (site_nodes, site_limbs) = match c.variant {
            Variant::Human => (layout.site_joints(), SiteLimb::of_layout(&layout)),
            Variant::ShapeInvariant => (c.measured_to_node[..c.sites()].to_vec(), Vec::new()),
        };
        let tracker = match (&opts.site_fusion, opts.site_tracker) {
            (Some(_), Some(mut settings)) => {
                settings.mode = match opts.smoothing.map(|s| s.delay_s()) {
                    Some(delay_s) if delay_s > 0.0 => TrackerMode::FixedLag { delay_s },
                    _ => TrackerMode::Live,
                };
                let t = SiteTracker::new(layout.clone(), frame_anchors.clone(), settings)?;
                Some(match &opts.tracker_feet {
                    Some((feet, stance)) => t.with_feet(feet, *stance)?,
                    None => t,
                })
            }
            _ => None,
        };
        let mut solver = Self {
            tracker,
            contract: c.clone(),
            model_name: model.name(),
            session,
            backend: rt.backend.clone(),
            layout,
            to_world: (rot, a[0]),
            anchor_pwd,
            frame_anchors,
            site_nodes,
            site_limbs,
            opts,
            subjects: HashMap::new(),
            rejected: 0,
            rejected_scale: 0,
            timing: StepTiming::default(),
            in_prev: Vec::new(),
            in_meas: Vec::new(),
            in_mask: Vec::new(),
            in_pos: Vec::new(),
            in_avail: Vec::new(),
        };
        solver.probe().map_err(|()| WipError::Probe {
            model: source.clone(),
        })?;
        Ok(solver)
    }

    /// Runs the model once on a made-up subject standing among the anchors (exact ranges) and forgets it:
    /// `Err` when the answer is not finite. A model with one NaN weight otherwise loads and then gives no
    /// pose for any frame.
    fn probe(&mut self) -> Result<(), ()> {
        const PROBE: SubjectId = SubjectId::MAX;
        let ns = self.layout.sites.len();
        let centre = self.opts.anchors.centroid();
        let sites: Vec<DVec3> = (0..ns)
            .map(|k| {
                let angle = k as f64 * std::f64::consts::TAU / ns as f64;
                let height = 1.6 - 1.5 * k as f64 / (ns.max(2) - 1) as f64;
                centre + DVec3::new(0.3 * angle.cos(), height, 0.3 * angle.sin())
            })
            .collect();
        let frame = PwdFrame::from_positions(0.0, &sites, &self.opts.anchors);
        let result = self.step(PROBE, &frame);
        self.reset(PROBE);
        self.rejected = 0;
        self.rejected_scale = 0;
        self.timing = StepTiming::default();
        match result {
            Err(SolveError::Runtime(m)) if m == NON_FINITE_OUTPUT => Err(()),
            _ => Ok(()),
        }
    }

    /// The backend running the model.
    pub fn backend(&self) -> &ActiveBackend {
        &self.backend
    }

    /// The model's contract.
    pub fn contract(&self) -> &Contract {
        &self.contract
    }

    /// Timing of the last `step`/`step_many`.
    pub fn last_timing(&self) -> StepTiming {
        self.timing
    }

    /// Distances rejected so far (NaN, infinite, negative or beyond 300 m), each counted once per frame.
    pub fn rejected_distances(&self) -> u64 {
        self.rejected
    }

    /// Pelvis–head ranges kept out of the running scale so far: a first one of 5 m or more, or a later
    /// one more than 50 % from the scale.
    pub fn rejected_scale_ranges(&self) -> u64 {
        self.rejected_scale
    }

    /// The site tracker that measures the sites for fusion, if [`WipOptions::site_tracker`] set one
    /// (its [`SiteTracker::stats`] say what it did with each subject's ranges).
    pub fn site_tracker(&self) -> Option<&SiteTracker> {
        self.tracker.as_ref()
    }

    /// The underlying session, for benchmarks that time the bare `Session::run`.
    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    fn measured_pairs_total(&self) -> usize {
        let ns = self.contract.sites();
        ns * (ns - 1) / 2 + ns * 3
    }

    /// Steps 1–4 of the loop for one subject: the frame's confidence and its measured sites (for site
    /// fusion); `Ok(None)` means "hold the last pose".
    fn prepare(
        &mut self,
        subject: SubjectId,
        frame: &PwdFrame,
    ) -> Result<Option<(f32, MeasuredSites, f64)>, SolveError> {
        let (m, ns, w) = (
            self.contract.measured(),
            self.contract.sites(),
            self.contract.window,
        );
        let n = frame.nodes();
        if frame.sites != ns
            || frame.anchors < 3
            || frame.distances.len() != n * n
            || frame.mask.len() != n * n
        {
            return Err(SolveError::WrongShape {
                expected: ns,
                got: frame.sites,
            });
        }
        let reset_after = self.opts.reset_after_s;
        let state = self
            .subjects
            .entry(subject)
            .or_insert_with(SubjectState::new);
        if let Some(t0) = state.last_t {
            let gap = frame.t - t0;
            if !(0.0..=reset_after).contains(&gap) {
                *state = SubjectState::new();
            }
        }
        state.last_t = Some(frame.t);

        // The tracker sees every frame, so its timeline has no holes; its estimates replace the frame's
        // own multilateration as fusion's measurements.
        let mut live_sites: Option<Vec<SiteEstimate>> = None;
        let wants_live = self.opts.tracker_prior || self.opts.tracker_ranges;
        let tracked: Option<(MeasuredSites, f64)> = self.tracker.as_mut().map(|t| {
            let shown = t.step(subject, frame).map(|p| p.t);
            live_sites = wants_live.then(|| t.newest_estimates(subject)).flatten();
            // The tracker's estimates are already smooth: they fuse with the smoothed pose (live: of
            // this frame; fixed-lag: of the frame both show), so smoothing adds no lag to them.
            match (t.estimates(subject), shown) {
                (Some(e), Ok(shown_t)) => (
                    e.iter().map(SiteEstimate::as_measurement).collect(),
                    shown_t,
                ),
                _ => (Vec::new(), frame.t),
            }
        });

        // 1. Sanitise, keeping the reference anchors (the model's input); `frame` has `n` nodes, the model
        // `m`, and both number the sites and the reference anchors alike.
        let mut d = vec![0.0f64; m * m];
        let mut ok = vec![false; m * m];
        let mut rejected = 0;
        for i in 0..m {
            for j in 0..m {
                let (k, fk) = (i * m + j, i * n + j);
                let (v, valid) = (frame.distances[fk], frame.mask[fk] && frame.mask[j * n + i]);
                if i == j {
                    ok[k] = true;
                } else if i >= ns && j >= ns {
                    d[k] = self.anchor_pwd[i - ns][j - ns];
                    ok[k] = true;
                } else if valid && plausible_range(v) {
                    let other = frame.distances[j * n + i];
                    if plausible_range(other) {
                        d[k] = v;
                        ok[k] = true;
                    } else if i < j {
                        rejected += 1;
                    }
                } else if valid && i < j {
                    rejected += 1;
                }
            }
        }
        self.rejected += rejected;
        // The network reads the tracker's distances in place of the ranges (`WipOptions::tracker_ranges`).
        if self.opts.tracker_ranges
            && let Some(live) = &live_sites
        {
            ranges_from_tracker(&mut d, &ok, live, &self.frame_anchors.positions[..3]);
        }
        let measured = (0..ns)
            .map(|i| (i + 1..m).filter(|&j| ok[i * m + j]).count())
            .sum::<usize>();

        // 2. Scale: a pelvis–head range no body has, or one far from the scale so far, is not averaged in
        // (one bogus range would otherwise rescale every later pose of the take).
        let mut scale_rejected = false;
        if ok[1] && d[1] > 0.0 {
            let plausible = if state.scale_count == 0 {
                d[1] < MAX_FIRST_SCALE_M
            } else {
                let mean = state.scale();
                (mean * (1.0 - SCALE_TOLERANCE)..=mean * (1.0 + SCALE_TOLERANCE)).contains(&d[1])
            };
            if plausible {
                state.scale_sum += d[1];
                state.scale_count += 1;
            } else {
                scale_rejected = true;
            }
        }
        if state.scale_count == 0 {
            return Err(SolveError::NotEnoughData {
                subject,
                measured,
                t: frame.t,
            });
        }
        // 3. Nothing measured: hold.
        if measured == 0 {
            return match state.last {
                Some(_) => Ok(None),
                None => Err(SolveError::NotEnoughData {
                    subject,
                    measured,
                    t: frame.t,
                }),
            };
        }
        let s = state.scale();
        let cur: Vec<f32> = d.iter().map(|v| (v / s) as f32).collect();
        let cur_mask: Vec<f32> = ok.iter().map(|&v| f32::from(u8::from(v))).collect();

        // 4. Start-up or shift.
        let needs_seed = state.prev.is_empty();
        let seed = needs_seed.then(|| self.seed(&cur, &ok, s));
        let (mut pos, avail, sites) = self.measured_prior(&cur, &ok, s);
        if self.opts.tracker_prior
            && let Some(live) = &live_sites
        {
            prior_from_tracker(&mut pos, &avail, live, s);
        }
        let state = self.subjects.get_mut(&subject).expect("inserted above");
        if let Some(seed) = seed {
            state.prev = seed.repeat(w);
            state.meas = cur.repeat(w);
            state.mask = cur_mask.repeat(w);
            state.pos = pos.repeat(w);
            state.avail = avail.repeat(w);
        } else {
            shift_in(&mut state.meas, &cur);
            shift_in(&mut state.mask, &cur_mask);
            shift_in(&mut state.pos, &pos);
            shift_in(&mut state.avail, &avail);
        }
        let confidence = (measured as f32 / self.measured_pairs_total() as f32).min(1.0);
        self.rejected_scale += u64::from(scale_rejected);
        Ok(Some(match tracked {
            Some((tracked, shown_t)) => (confidence, tracked, shown_t),
            None => (confidence, sites, frame.t),
        }))
    }

    /// The graph's measured-prior inputs for one normalised measurement `cur` (M × 3 positions and M
    /// availabilities, the contract's `measured_prior`), and, with site fusion on, the sites that the
    /// fusion's own placement measures (`s`: metres per normalised unit).
    fn measured_prior(
        &self,
        cur: &[f32],
        ok: &[bool],
        s: f64,
    ) -> (Vec<f32>, Vec<f32>, MeasuredSites) {
        let ns = self.contract.sites();
        let d: Vec<f64> = cur.iter().map(|&v| f64::from(v)).collect();
        let a = &self.frame_anchors.positions;
        let anchors = Anchors::new(a[1].x / s, a[2] / s);
        let placement = place_sites(&d, ok, ns, &anchors, &self.contract.prior);
        let mut pos = Vec::with_capacity((ns + 3) * 3);
        for p in placement.sites.iter().chain(&placement.anchors) {
            pos.extend([p.x as f32, p.y as f32, p.z as f32]);
        }
        let avail: Vec<f32> = placement
            .ranged
            .iter()
            .map(|&r| f32::from(u8::from(r)))
            .chain([1.0; 3])
            .collect();
        let measured = match (self.opts.site_fusion, &self.tracker) {
            // No fusion, or the tracker measures the sites.
            (None, _) | (_, Some(_)) => Vec::new(),
            (Some(_), None) => {
                let fusion = Multilateration::default();
                let any_unranged = placement.ranged.contains(&false);
                if self
                    .contract
                    .prior
                    .places_ranged_sites_like(&fusion, any_unranged)
                {
                    measure_sites(&placement, s)
                } else {
                    measure_sites(&place_sites(&d, ok, ns, &anchors, &fusion), s)
                }
            }
        };
        (pos, avail, measured)
    }

    /// The start-up PWD (N × N, normalised) from the first measurement.
    fn seed(&self, cur: &[f32], ok: &[bool], s: f64) -> Vec<f32> {
        let c = &self.contract;
        if c.variant == Variant::ShapeInvariant {
            return cur.to_vec();
        }
        let (n, m, ns, nb) = (c.nodes(), c.measured(), c.sites(), c.body_nodes());
        let mut d = vec![0.0f32; n * n];
        for i in 0..nb {
            d[i * n..i * n + nb].copy_from_slice(&c.seed_body_pwd[i * nb..(i + 1) * nb]);
        }
        let centroid = self.opts.anchors.centroid();
        for a in 0..3 {
            let col = |site: usize| (ok[site * m + ns + a]).then(|| cur[site * m + ns + a]);
            let valid: Vec<f64> = (0..ns).filter_map(col).map(f64::from).collect();
            let fallback = if valid.is_empty() {
                ((self.opts.anchors.positions[a] - centroid).length() / s) as f32
            } else {
                (valid.iter().sum::<f64>() / valid.len() as f64) as f32
            };
            for j in 0..nb {
                let v = col(c.nearest_site[j]).unwrap_or(fallback);
                d[j * n + nb + a] = v;
                d[(nb + a) * n + j] = v;
            }
        }
        for a in 0..3 {
            for b in 0..3 {
                d[(nb + a) * n + nb + b] = cur[(ns + a) * m + ns + b];
            }
        }
        d
    }

    /// The time a pose solved at `t` shows: earlier by the smoothing's delay, if it has one.
    fn shown_t(&self, t: f64) -> f64 {
        t - self.opts.smoothing.map_or(0.0, |s| s.delay_s())
    }

    /// Builds a pose from anchor-frame node positions (metres).
    fn make_pose(&self, nodes: &[DVec3], t: f64, confidence: f32) -> Pose {
        let (rot, origin) = self.to_world;
        let world = |p: DVec3| origin + rot * p;
        let nj = self.layout.joints.len();
        match self.contract.variant {
            Variant::Human => Pose {
                t,
                joints: nodes[..nj].iter().map(|&p| world(p)).collect(),
                valid: vec![true; nj],
                confidence,
                world_anchored: true,
                stance: Vec::new(),
            },
            Variant::ShapeInvariant => {
                let site_joints = self.layout.site_joints();
                let root = world(nodes[0]);
                let mut joints = vec![root; nj];
                let mut valid = vec![false; nj];
                for (k, &j) in site_joints.iter().enumerate() {
                    joints[j] = world(nodes[self.contract.measured_to_node[k]]);
                    valid[j] = true;
                }
                Pose {
                    t,
                    joints,
                    valid,
                    confidence,
                    world_anchored: true,
                    stance: Vec::new(),
                }
            }
        }
    }
}

/// Puts the site tracker's causal estimates (anchor frame, metres; lost ones are skipped) into the graph's
/// measured-prior positions `pos` (normalised by `scale`), for every site the frame's own placement
/// ranged (`avail`): the tracker has weighed the ranges robustly and over time, so the network starts
/// from steadier geometry than one frame's least squares (live jerk about halved on the training lab and
/// a third lower on another; the model card). A site the placement left unranged
/// stays unranged, as the network was trained.
fn prior_from_tracker(pos: &mut [f32], avail: &[f32], live: &[SiteEstimate], scale: f64) {
    for (k, e) in live.iter().enumerate() {
        if e.status != SiteStatus::Lost && avail.get(k).is_some_and(|&a| a > 0.5) {
            let n = e.position / scale;
            pos[k * 3..k * 3 + 3].copy_from_slice(&[n.x as f32, n.y as f32, n.z as f32]);
        }
    }
}

/// Replaces each accepted site–site and site–anchor range of the sanitised `d` (M × M, metres; `ok` says
/// which are accepted) by the distance between the site tracker's causal estimates of its two ends
/// (`anchors`: the reference anchors in the model's frame); a pair with a lost site keeps its range. The
/// network was trained on unbiased range noise, and a range through the body (NLoS) is always longer:
/// read raw, it is taken for the body's shape (the whole body too high); the tracker has weighed it down.
fn ranges_from_tracker(d: &mut [f64], ok: &[bool], live: &[SiteEstimate], anchors: &[DVec3]) {
    let m = d.len().isqrt();
    let ns = m.saturating_sub(anchors.len());
    let node = |j: usize| match j.checked_sub(ns) {
        None => live
            .get(j)
            .filter(|e| e.status != SiteStatus::Lost)
            .map(|e| e.position),
        Some(a) => Some(anchors[a]),
    };
    for i in 0..ns {
        let Some(a) = node(i) else { continue };
        for j in i + 1..m {
            let k = i * m + j;
            if let (true, Some(b)) = (ok[k], node(j)) {
                let v = (a - b).length();
                d[k] = v;
                d[j * m + i] = v;
            }
        }
    }
}

/// Drops the oldest slot of a window and appends `newest` (one slot's worth).
fn shift_in(window: &mut [f32], newest: &[f32]) {
    let k = newest.len();
    window.copy_within(k.., 0);
    let len = window.len();
    window[len - k..].copy_from_slice(newest);
}

impl Solver for WipSolver {
    fn name(&self) -> String {
        format!("wip:{} ({})", self.model_name, self.backend.name())
    }

    fn reconstructs(&self) -> Reconstructs {
        match self.contract.variant {
            Variant::Human => Reconstructs::FullBody,
            Variant::ShapeInvariant => Reconstructs::SitesOnly,
        }
    }

    fn reset(&mut self, subject: SubjectId) {
        self.subjects.remove(&subject);
        if let Some(t) = &mut self.tracker {
            t.reset(subject);
        }
    }

    fn flush(&mut self, subject: SubjectId) -> Vec<Pose> {
        let held: Vec<(f64, Vec<SiteEstimate>)> = self
            .tracker
            .as_mut()
            .map(|t| t.flush_estimates(subject))
            .unwrap_or_default();
        let (Some(mut state), Some(settings)) =
            (self.subjects.remove(&subject), self.opts.smoothing)
        else {
            return Vec::new();
        };
        state
            .smoother
            .drain(&settings)
            .into_iter()
            .map(|mut p| {
                // The tracker's held-back frames fuse with the smoother's, frame by frame.
                if let Some((_, e)) = held.iter().find(|(t, _)| (t - p.t).abs() < SAME_FRAME_S) {
                    let measured: MeasuredSites =
                        e.iter().map(SiteEstimate::as_measurement).collect();
                    let sigmas = sigmas_at(&state.sigmas, p.t);
                    self.fuse(
                        &mut p.joints,
                        &measured,
                        &mut state.network_error,
                        p.t,
                        sigmas,
                    );
                }
                self.make_pose(&p.joints, p.t, p.confidence)
            })
            .collect()
    }

    fn step(&mut self, subject: SubjectId, frame: &PwdFrame) -> Result<Pose, SolveError> {
        self.step_many(&[(subject, frame)])
            .pop()
            .unwrap_or(Err(SolveError::Runtime("no result".into())))
    }

    fn step_many(&mut self, frames: &[(SubjectId, &PwdFrame)]) -> Vec<Result<Pose, SolveError>> {
        let started = Instant::now();
        let (w, n, m) = (
            self.contract.window,
            self.contract.nodes(),
            self.contract.measured(),
        );
        let mut results: Vec<Option<Result<Pose, SolveError>>> = vec![None; frames.len()];
        let mut batch: Vec<Prepared> = Vec::new();
        self.in_prev.clear();
        self.in_meas.clear();
        self.in_mask.clear();
        self.in_pos.clear();
        self.in_avail.clear();
        for (slot, (subject, frame)) in frames.iter().enumerate() {
            if batch.iter().any(|p| p.subject == *subject) {
                results[slot] = Some(Err(SolveError::Runtime(format!(
                    "subject {subject} appears twice in one batch"
                ))));
                continue;
            }
            match self.prepare(*subject, frame) {
                Err(e) => results[slot] = Some(Err(e)),
                Ok(None) => {
                    let shown_t = self.shown_t(frame.t);
                    let held = self.subjects[subject].last.clone().map(|mut p| {
                        p.t = shown_t;
                        p.confidence = 0.0;
                        p
                    });
                    results[slot] = Some(held.ok_or(SolveError::NotEnoughData {
                        subject: *subject,
                        measured: 0,
                        t: frame.t,
                    }));
                }
                Ok(Some((confidence, measured, measured_t))) => {
                    let st = &self.subjects[subject];
                    self.in_prev.extend_from_slice(&st.prev);
                    self.in_meas.extend_from_slice(&st.meas);
                    self.in_mask.extend_from_slice(&st.mask);
                    self.in_pos.extend_from_slice(&st.pos);
                    self.in_avail.extend_from_slice(&st.avail);
                    batch.push(Prepared {
                        slot,
                        subject: *subject,
                        t: frame.t,
                        confidence,
                        measured,
                        measured_t,
                    });
                }
            }
        }
        let mut inference = Duration::ZERO;
        if !batch.is_empty() {
            let b = batch.len();
            let t0 = Instant::now();
            let out = run_session(
                &mut self.session,
                self.contract.has_sigma,
                b,
                [w, n, m],
                [
                    &self.in_prev,
                    &self.in_meas,
                    &self.in_mask,
                    &self.in_pos,
                    &self.in_avail,
                ],
            );
            inference = t0.elapsed();
            match out {
                Err(message) => {
                    for p in &batch {
                        self.subjects.remove(&p.subject);
                        results[p.slot] = Some(Err(SolveError::Runtime(message.clone())));
                    }
                }
                Ok((poses, pwds, sigmas)) => {
                    for (k, p) in batch.iter().enumerate() {
                        let pose = &poses[k * n * 3..(k + 1) * n * 3];
                        let pwd = &pwds[k * n * n..(k + 1) * n * n];
                        let sigma = sigmas.as_ref().map(|v| &v[k * n..(k + 1) * n]);
                        results[p.slot] = Some(self.finish(p, pose, pwd, sigma));
                    }
                }
            }
        }
        self.timing = StepTiming {
            batch: batch.len(),
            total: started.elapsed(),
            inference,
        };
        results
            .into_iter()
            .map(|r| r.unwrap_or(Err(SolveError::Runtime("internal: no result".into()))))
            .collect()
    }
}

impl WipSolver {
    /// Site fusion of anchor-frame nodes (metres, showing time `t`) with `measured`, when fusion is on;
    /// `error` is the subject's running estimate of the model's site error, `node_sigmas` the model's own
    /// σ per output node for the frame shown (metres; `None` for a model without a `sigma` output).
    fn fuse(
        &self,
        nodes: &mut [DVec3],
        measured: &[Option<MeasuredSite>],
        error: &mut NetworkError,
        t: f64,
        node_sigmas: Option<&[f64]>,
    ) {
        if let Some(fusion) = &self.opts.site_fusion {
            let body = self.contract.body_nodes();
            let site_sigmas: Option<Vec<f64>> =
                node_sigmas.map(|s| self.site_nodes.iter().map(|&n| s[n]).collect());
            fusion.fuse(
                nodes,
                body,
                &self.site_nodes,
                measured,
                &self.site_limbs,
                error,
                t,
                site_sigmas.as_deref(),
            );
        }
    }

    /// The model's σ per output node (metres, one standard deviation per axis) for the subject's most
    /// recent raw pose: how far the model itself expects each joint to be off. `None` for a model without
    /// a `sigma` output (contract version 2) or a subject with no pose yet.
    pub fn node_sigmas(&self, subject: SubjectId) -> Option<&[f64]> {
        self.subjects
            .get(&subject)?
            .sigmas
            .back()
            .map(|(_, s)| s.as_slice())
    }

    /// Step 5 for one subject of the batch (`sigma`: the model's normalised σ per node, if it has them).
    fn finish(
        &mut self,
        p: &Prepared,
        pose: &[f32],
        pwd: &[f32],
        sigma: Option<&[f32]>,
    ) -> Result<Pose, SolveError> {
        let n = self.contract.nodes();
        let shown_t = self.shown_t(p.t);
        let state = self.subjects.get_mut(&p.subject).expect("prepared subject");
        let sigma_ok = sigma.is_none_or(|s| s.iter().all(|v| v.is_finite() && *v > 0.0));
        if !sigma_ok || pose.iter().chain(pwd).any(|v| !v.is_finite()) {
            // Never feed a NaN back: start this subject afresh and hold its last pose.
            let last = state.last.take();
            *state = SubjectState::new();
            return last
                .map(|mut l| {
                    l.t = shown_t;
                    l.confidence = 0.0;
                    l
                })
                .ok_or_else(|| SolveError::Runtime(NON_FINITE_OUTPUT.into()));
        }
        shift_in(&mut state.prev, pwd);
        let s = state.scale();
        if let Some(sigma) = sigma {
            // Kept as long as a fixed-lag pose can lag behind its frame, plus a margin.
            let keep_s = self.opts.smoothing.map_or(0.0, |m| m.delay_s()) + 0.5;
            while state.sigmas.front().is_some_and(|(t, _)| *t < p.t - keep_s) {
                state.sigmas.pop_front();
            }
            let metres = sigma.iter().map(|&v| f64::from(v) * s).collect();
            state.sigmas.push_back((p.t, metres));
        }
        let mut raw: Vec<DVec3> = (0..n)
            .map(|i| {
                DVec3::new(
                    f64::from(pose[i * 3]),
                    f64::from(pose[i * 3 + 1]),
                    f64::from(pose[i * 3 + 2]),
                ) * s
            })
            .collect();
        // Each frame's multilateration fuses with the raw pose, before smoothing; the tracker's estimates,
        // smooth already, with the pose that smoothing shows, when they show the same frame (always, with
        // regular frames; fixed-lag, both show the frame `delay_s` old).
        let mut error = std::mem::take(&mut state.network_error);
        let sigmas = std::mem::take(&mut state.sigmas);
        let tracked = self.tracker.is_some();
        if !tracked {
            self.fuse(
                &mut raw,
                &p.measured,
                &mut error,
                p.t,
                sigmas_at(&sigmas, p.t),
            );
        }
        let state = self.subjects.get_mut(&p.subject).expect("prepared subject");
        let mut shown = match self.opts.smoothing {
            None => Ok((raw, p.t, p.confidence)),
            Some(settings) => state
                .smoother
                .filter(&settings, p.t, &raw, p.confidence)
                .map(|s| (s.joints, s.t, s.confidence))
                .ok_or(SolveError::Delayed {
                    subject: p.subject,
                    t: p.t,
                    delay_s: settings.delay_s(),
                }),
        };
        if let Ok((nodes, t, _)) = &mut shown
            && tracked
            && (*t - p.measured_t).abs() < SAME_FRAME_S
        {
            self.fuse(nodes, &p.measured, &mut error, *t, sigmas_at(&sigmas, *t));
        }
        let out = shown.map(|(nodes, t, confidence)| self.make_pose(&nodes, t, confidence));
        let state = self.subjects.get_mut(&p.subject).expect("prepared subject");
        state.network_error = error;
        state.sigmas = sigmas;
        let out = out?;
        state.last = Some(out.clone());
        Ok(out)
    }
}

/// The model's σ per node for the frame at time `t`, from a subject's recent ones.
fn sigmas_at(history: &std::collections::VecDeque<(f64, Vec<f64>)>, t: f64) -> Option<&[f64]> {
    history
        .iter()
        .rev()
        .find(|(at, _)| (at - t).abs() < SAME_FRAME_S)
        .map(|(_, s)| s.as_slice())
}

/// Pose [B·N·3], pwd [B·N·N] and, for a graph that has it, sigma [B·N].
type SessionOutputs = (Vec<f32>, Vec<f32>, Option<Vec<f32>>);

/// One batched `Session::run` over the contract's five inputs (prev_pwd, meas_pwd, meas_mask, meas_pos,
/// meas_avail); returns pose, pwd and (with `has_sigma`) sigma.
fn run_session(
    session: &mut Session,
    has_sigma: bool,
    b: usize,
    [w, n, m]: [usize; 3],
    [prev, meas, mask, pos, avail]: [&[f32]; 5],
) -> Result<SessionOutputs, String> {
    let e = |x: ort::Error| format!("inference failed: {x}");
    let inputs = ort::inputs![
        "prev_pwd" => TensorRef::from_array_view(([b, w, n, n], prev)).map_err(e)?,
        "meas_pwd" => TensorRef::from_array_view(([b, w, m, m], meas)).map_err(e)?,
        "meas_mask" => TensorRef::from_array_view(([b, w, m, m], mask)).map_err(e)?,
        "meas_pos" => TensorRef::from_array_view(([b, w, m, 3], pos)).map_err(e)?,
        "meas_avail" => TensorRef::from_array_view(([b, w, m], avail)).map_err(e)?,
    ];
    let outputs = session.run(inputs).map_err(e)?;
    let take = |name: &str, len: usize| -> Result<Vec<f32>, String> {
        let v = outputs
            .get(name)
            .ok_or_else(|| format!("the model returned no `{name}`"))?;
        let (_, data) = v.try_extract_tensor::<f32>().map_err(e)?;
        if data.len() != len {
            return Err(format!(
                "`{name}` has {} values, expected {len}",
                data.len()
            ));
        }
        Ok(data.to_vec())
    };
    let sigma = if has_sigma {
        Some(take("sigma", b * n)?)
    } else {
        None
    };
    Ok((take("pose", b * n * 3)?, take("pwd", b * n * n)?, sigma))
}
