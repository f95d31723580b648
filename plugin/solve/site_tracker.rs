//! The site tracker: where every sensor site is and how fast it moves, from the ranges alone.
//!
//! A motion-agnostic, probabilistic estimate that knows nothing of any lab's motion, so it holds up on
//! people and motion no model was trained on. Each site carries a constant-velocity state (position and
//! velocity, anchor frame, metres) with its 6 × 6 covariance, predicted with white-acceleration process
//! noise (raised while the site's ranges keep surprising the filter: [`TrackerSettings::adapt_max`]) and
//! corrected by every new range that reaches it, against every anchor, one scalar extended-Kalman update
//! per range:
//!
//! - **site–anchor ranges** with the configured range σ;
//! - **site–site ranges** against the other site's current estimate, with that site's position uncertainty
//!   along the range added to the range σ (each site keeps its own filter; the pair couples them through
//!   the measurement, which is what keeps the cost per subject-frame in microseconds);
//! - **robust weighting**: a range whose normalised innovation exceeds [`TrackerSettings::huber`] is
//!   down-weighted as a Huber loss would (its variance grows with the innovation) — a range longer than
//!   predicted already beyond [`TrackerSettings::nlos_huber`], because a path through the body only ever
//!   lengthens a range — and one beyond [`TrackerSettings::gate`] is rejected and counted. Values that no radio can produce (not finite,
//!   negative, beyond [`TrackerSettings::max_range_m`]) are rejected before they reach the filter, so one
//!   bogus range never skews a later frame;
//! - **the body in the paths** ([`TrackerSettings::shadow`], [`super::body_shadow`]): on a person's
//!   layout, each range is first reduced by the excess a path crossing the body is expected to carry, the
//!   body sketched from the sites' predicted places (the torso for every range, the legs too for the
//!   anchors' ranges);
//! - **held values**: a frame assembler repeats a pair's latest sample until it times out; a value equal to
//!   the previous frame's, bit for bit, is not a new measurement and is not used again (a stuck radio that
//!   keeps sending one value adds nothing either).
//!
//! A site is first placed by least-squares multilateration ([`super::multilateration`]) once three
//! frames in a row place it within 30 cm of each other (one frame's solution can be a wrong one that no
//! later range corrects). A site that nothing reaches coasts with its velocity decaying, its covariance
//! (and so its confidence) growing, and is reported lost after [`TrackerSettings::lost_after_s`]; it is
//! never extrapolated beyond that. A site that is suspect for [`TrackerSettings::reinit_after_frames`]
//! frames in a row — most of its ranges rejected, or its place far from the frame's own multilateration
//! (a wrong solution the ranges cannot tell apart: a head mirrored below the pelvis, a height the floor
//! anchors barely see) — is placed afresh.
//!
//! **Feet that stand** ([`SiteTracker::with_feet`]): a declared foot is tested for stance on its tracked
//! horizontal speed ([`super::stance`]); while it stands, its process noise drops to
//! [`StanceSettings::stance_accel_m_s2`] and its velocity is measured as zero, so its position averages
//! every range since it landed and the sites ranged against it gain from that. An unconstrained twin of
//! its filter takes the same ranges meanwhile: its speed is what tells when the foot lifts (the
//! constrained one's is held at zero), and the lifting foot leaves with the twin's velocity — or, where
//! the twin has slid away from it ([`StanceSettings::slide_m`]), with the twin's whole state.
//!
//! Two modes ([`TrackerMode`]): live (causal, the filter's own estimate at each frame) and fixed-lag (a
//! Rauch–Tung–Striebel smoother over the last `delay_s` of filter steps, showing each frame `delay_s`
//! late).
//!
//! The ranges carry correlated errors (the paper's noise is a moving average over five frames): a causal
//! filter can only trade them for lag, so the live mode's gain is smoothness at equal accuracy; the
//! fixed-lag mode sees both sides of each frame and removes more of the noise.

use super::body_shadow::{BodyShadow, ShadowSites};
use super::multilateration::{Multilateration, place_sites};
use super::stance::{Stance, StanceDetector, StanceSettings};
use super::{Pose, Reconstructs, SolveError, Solver, SubjectId};
use crate::pwd::PwdFrame;
use crate::skeleton::{Anchors, SensorLayout};
use glam::{DMat3, DVec3};
use std::collections::{HashMap, VecDeque};

/// A site's position σ (metres) at which its confidence is one half.
const CONFIDENCE_SIGMA_M: f64 = 0.10;
/// Horizontal and vertical position σ of a freshly placed site, metres: one frame's multilateration under
/// UWB noise fixes the height worst (the anchors lie on the floor).
const INIT_POSITION_SIGMA_M: [f64; 2] = [0.3, 0.6];
/// Frames after a site is placed during which no range is gated out, only down-weighted: a placement can be
/// far off, and a gate would then reject exactly the ranges that correct it.
const SETTLE_FRAMES: usize = 10;
/// Velocity σ of a freshly placed site, m/s.
const INIT_VELOCITY_SIGMA_M_S: f64 = 5.0;
/// How new sites are placed: more Gauss-Newton steps than the per-frame prior takes, from a trilateration
/// height of at least 10 cm (at the floor's height the anchors' ranges have no vertical gradient, and a
/// site started there stays there).
const PLACEMENT: Multilateration = Multilateration {
    steps: 20,
    site_weight: 0.5,
    damping: 1e-2,
    levenberg: 0.1,
    min_height: 0.1,
    root_weight: 100.0,
    partial_sites: false,
};
/// A tracked site further than this (plus three times its own σ) from the frame's multilateration is
/// suspect, metres; suspect for `reinit_after_frames` frames in a row, it is placed afresh.
const DIVERGED_M: f64 = 0.4;
/// A site is first placed once this many frames that range it (frames without its ranges do not count)
/// place it within [`CONFIRM_M`] of each other: one frame's multilateration can be a wrong solution that
/// no later range corrects.
const CONFIRM_FRAMES: usize = 3;
/// How close the confirming placements must lie, metres.
const CONFIRM_M: f64 = 0.3;
/// A subject's first pose waits until every site is placed, or this long after its first frame (seconds):
/// a pose that lacks a site only because the tracker has not placed it yet says less than no pose.
const STARTUP_S: f64 = 1.0;
/// Link quality at and above which a range counts as clear ([`TrackerSettings::quality_sigma_m`]): radios
/// report a little below 1 even on an open path.
pub const QUALITY_CLEAR: f32 = 0.95;
/// Clear root–head ranges (pelvis or withers to head) the torso's length is the median of (10 s at 30 Hz).
const TORSO_WINDOW: usize = 300;
/// A gap between frames longer than this restarts every site (seconds).
const MAX_FRAME_GAP_S: f64 = 1.0;

/// Live or fixed-lag estimates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TrackerMode {
    /// Causal: each frame's estimate uses that frame and the ones before it.
    Live,
    /// Each frame is shown `delay_s` late, smoothed with the frames up to `delay_s` after it.
    FixedLag {
        /// The delay, seconds.
        delay_s: f64,
    },
}

impl TrackerMode {
    /// Reads `live`, `fixed-lag` (0.2 s) or `fixed-lag:DELAY_S`.
    pub fn parse(text: &str) -> Result<Self, crate::SettingError> {
        let text = text.trim();
        match text {
            "live" => return Ok(Self::Live),
            "fixed-lag" => return Ok(Self::FixedLag { delay_s: 0.2 }),
            _ => {}
        }
        let Some(delay) = text.strip_prefix("fixed-lag:") else {
            return Err(format!(
                "tracker mode `{text}`: expected `live`, `fixed-lag` or `fixed-lag:DELAY_S`"
            )
            .into());
        };
        let delay_s: f64 = delay
            .parse()
            .map_err(|e| format!("tracker mode `{text}`: delay `{delay}`: {e}"))?;
        if !(delay_s.is_finite() && (0.0..=5.0).contains(&delay_s)) {
            return Err(
                format!("tracker mode `{text}`: the delay must be between 0 and 5 s").into(),
            );
        }
        Ok(Self::FixedLag { delay_s })
    }

    /// How late poses are shown, seconds.
    pub fn delay_s(&self) -> f64 {
        match self {
            Self::Live => 0.0,
            Self::FixedLag { delay_s } => *delay_s,
        }
    }
}

/// The tracker's settings. The defaults were swept on simulated Bandai Namco dataset 1 (the WiP models'
/// training lab) under the paper's and the realistic noise (`shadow` and `quality_sigma_m` too: realistic,
/// live EEE 15.80 cm without the shadow, 12.78 with it; `quality_sigma_m` 1 / 1.25 / 1.5 / 2 m with it
/// 12.72 / 12.71 / 12.78 / 13.05, 1.5 for the better global position); `nlos_huber` and the adaptive process noise
/// (`site_accel`, `adapt_max`, `adapt_ref`) were then set between what that lab's walks and CMU's dances
/// favoured. The range σ exceed the paper noise's per-frame 6.7 cm because its errors are correlated over
/// five frames: each frame carries less new information than an independent range would.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerSettings {
    /// σ of a site–anchor range, metres.
    pub anchor_range_sigma_m: f64,
    /// σ of a site–site range, metres (its path often crosses the body).
    pub site_range_sigma_m: f64,
    /// White-acceleration process noise of the root site (the pelvis), m/s² per √Hz.
    pub root_accel_m_s2: f64,
    /// White-acceleration process noise of every other site (head, wrists, feet), m/s² per √Hz.
    pub site_accel_m_s2: f64,
    /// Normalised innovation beyond which a range shorter than predicted is down-weighted (Huber).
    pub huber: f64,
    /// The same for a range longer than predicted, which a path through the body (NLoS) makes.
    pub nlos_huber: f64,
    /// Normalised innovation beyond which a range is rejected.
    pub gate: f64,
    /// How much a weak link (the radios' reported quality below [`QUALITY_CLEAR`]: a weak first path, the
    /// signal likely through the body) loses weight: its range σ grows by this many metres per unit of
    /// quality below that, added in quadrature (0 turns it off; links without a reported quality read as
    /// clear).
    pub quality_sigma_m: f64,
    /// A human's pelvis–head distance barely changes (the spine's length), nor a quadruped's withers–head
    /// distance (the neck's): with this σ (metres; 0 turns it off) it is held near the median of its clear
    /// measured ranges (quality at least [`QUALITY_CLEAR`]) over the last 300, one more range between the
    /// two sites each frame. For layouts on the SMPL skeleton with a head site, and quadruped layouts
    /// (`quadruped…`: withers first, head second).
    pub torso_sigma_m: f64,
    /// The excess each range is expected to carry where its path crosses the wearer's body, taken from it
    /// before it updates a site (a person's layouts only: [`ShadowSites::of`]).
    pub shadow: BodyShadow,
    /// Longest range any radio reports, metres; longer ones are rejected as corrupt.
    pub max_range_m: f64,
    /// A site no accepted range has reached for this long is reported lost, seconds.
    pub lost_after_s: f64,
    /// Time constant of the velocity's decay while a site coasts without ranges, seconds.
    pub coast_decay_s: f64,
    /// Frames in a row in which a site is suspect (most of its ranges rejected, or its place far from the
    /// frame's own multilateration) before it is placed afresh.
    pub reinit_after_frames: usize,
    /// Largest factor by which a site's process noise grows while its ranges keep surprising the filter
    /// (1 turns the adaptation off). Motion is what no fixed process noise fits: a calm walk wants a stiff
    /// pelvis, a salsa a nimble one; each site's mean normalised innovation squared over the last
    /// `adapt_tau_s` scales its acceleration σ by its square root, between 1 and this factor.
    pub adapt_max: f64,
    /// Time constant of that mean, seconds.
    pub adapt_tau_s: f64,
    /// The mean normalised innovation squared of motion the process noise fits (below 1: the range σ
    /// are set above the noise's per-frame σ).
    pub adapt_ref: f64,
    /// Live or fixed-lag.
    pub mode: TrackerMode,
}

impl Default for TrackerSettings {
    fn default() -> Self {
        Self {
            anchor_range_sigma_m: 0.10,
            site_range_sigma_m: 0.10,
            root_accel_m_s2: 0.5,
            site_accel_m_s2: 2.0,
            huber: 1.5,
            nlos_huber: 1.0,
            gate: 4.0,
            quality_sigma_m: 1.5,
            torso_sigma_m: 0.05,
            shadow: BodyShadow::default(),
            max_range_m: crate::pwd::MAX_RANGE_M,
            lost_after_s: 0.5,
            coast_decay_s: 0.3,
            reinit_after_frames: 8,
            adapt_max: 8.0,
            adapt_tau_s: 0.5,
            adapt_ref: 0.1,
            mode: TrackerMode::Live,
        }
    }
}

impl TrackerSettings {
    /// The settings WiP's site fusion measures with: the defaults, but following faster (process noise
    /// 2 m/s² at the root, 12 m/s² elsewhere). Under a learned model the network's pose and its smoothing
    /// supply the smoothness; fusion's measurements must above all not lag. (Chosen over the defaults on
    /// CMU motion, where live fusion with them lost to per-frame fusion.) Weak links are weighed down
    /// (`quality_sigma_m`) as by default; fusion tells that from the tracker's own uncertainty by each
    /// estimate's [`SiteEstimate::clear_share`]. The torso's length is held as by default
    /// (`torso_sigma_m`): 0.2 cm of EEE on labs the network never saw, the training lab's fixed-lag EEE
    /// under 7 cm (the model card's stage table).
    pub fn for_fusion() -> Self {
        Self {
            root_accel_m_s2: 2.0,
            site_accel_m_s2: 12.0,
            adapt_max: 1.0,
            ..Self::default()
        }
    }

    /// These settings with `KEY=VALUE` overrides separated by commas (the CLI's `--tracker`):
    /// `anchor_sigma`, `site_sigma`, `root_accel`, `site_accel`, `huber`, `nlos_huber`, `gate`,
    /// `quality_sigma`, `torso_sigma`, `max_range`, `lost_after`, `coast_decay`, `reinit_after`, `adapt_max`,
    /// `adapt_tau`, `adapt_ref`; the body's shadow ([`BodyShadow`]): `shadow=off|auto|on`, `shadow_excess`,
    /// `shadow_per_m`, `shadow_torso`, `shadow_leg`, `shadow_clearance`. An empty text changes nothing.
    pub fn with_overrides(self, text: &str) -> Result<Self, crate::SettingError> {
        let mut s = self;
        // The one setting that is a word; the rest are numbers.
        let mut numeric = Vec::new();
        for item in text.split(',') {
            match item.split_once('=') {
                Some((key, value)) if key.trim() == "shadow" => {
                    s.shadow.when = super::ShadowUse::parse(value)
                        .map_err(|e| format!("tracker setting `{}`: {e}", item.trim()))?;
                }
                _ => numeric.push(item),
            }
        }
        for (item, key, v) in crate::error::numeric_overrides(&numeric.join(","), "tracker")? {
            let slot = match key {
                "anchor_sigma" => &mut s.anchor_range_sigma_m,
                "site_sigma" => &mut s.site_range_sigma_m,
                "root_accel" => &mut s.root_accel_m_s2,
                "site_accel" => &mut s.site_accel_m_s2,
                "huber" => &mut s.huber,
                "nlos_huber" => &mut s.nlos_huber,
                "gate" => &mut s.gate,
                "quality_sigma" => &mut s.quality_sigma_m,
                "torso_sigma" => &mut s.torso_sigma_m,
                "max_range" => &mut s.max_range_m,
                "lost_after" => &mut s.lost_after_s,
                "coast_decay" => &mut s.coast_decay_s,
                "adapt_max" => &mut s.adapt_max,
                "adapt_tau" => &mut s.adapt_tau_s,
                "adapt_ref" => &mut s.adapt_ref,
                "shadow_excess" => &mut s.shadow.excess_m,
                "shadow_per_m" => &mut s.shadow.excess_per_m,
                "shadow_torso" => &mut s.shadow.torso_radius_m,
                "shadow_leg" => &mut s.shadow.leg_radius_m,
                "shadow_clearance" => &mut s.shadow.clearance_m,
                "reinit_after" => {
                    if !(v >= 1.0 && v.fract() == 0.0 && v <= 1e6) {
                        return Err(format!(
                            "tracker setting `{item}`: expected a whole number of frames"
                        )
                        .into());
                    }
                    s.reinit_after_frames = v as usize;
                    continue;
                }
                other => {
                    return Err(format!(
                        "unknown tracker setting `{other}`: expected anchor_sigma, site_sigma, root_accel, site_accel, huber, nlos_huber, gate, quality_sigma, torso_sigma, max_range, lost_after, coast_decay, reinit_after, adapt_max, adapt_tau, adapt_ref, shadow, shadow_excess, shadow_per_m, shadow_torso, shadow_leg or shadow_clearance"
                    ).into());
                }
            };
            *slot = v;
        }
        s.validate()?;
        Ok(s)
    }

    /// Checks that every value is finite and positive, and the gate beyond the Huber threshold.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        let values = [
            ("anchor_range_sigma_m", self.anchor_range_sigma_m),
            ("site_range_sigma_m", self.site_range_sigma_m),
            ("root_accel_m_s2", self.root_accel_m_s2),
            ("site_accel_m_s2", self.site_accel_m_s2),
            ("huber", self.huber),
            ("nlos_huber", self.nlos_huber),
            ("gate", self.gate),
            ("max_range_m", self.max_range_m),
            ("lost_after_s", self.lost_after_s),
            ("coast_decay_s", self.coast_decay_s),
            ("adapt_tau_s", self.adapt_tau_s),
            ("adapt_ref", self.adapt_ref),
        ];
        if let Some((name, v)) = values.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(
                format!("tracker setting `{name}` = {v} must be finite and above 0").into(),
            );
        }
        if self.gate <= self.huber.max(self.nlos_huber) {
            return Err(format!(
                "tracker setting `gate` = {} must exceed `huber` = {} and `nlos_huber` = {}",
                self.gate, self.huber, self.nlos_huber
            )
            .into());
        }
        let [excess, per_m, torso, leg, clearance] = self.shadow.values();
        for (name, v) in [
            ("quality_sigma_m", self.quality_sigma_m),
            ("torso_sigma_m", self.torso_sigma_m),
            excess,
            per_m,
            torso,
            leg,
            clearance,
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "tracker setting `{name}` = {v} must be finite and 0 or above"
                )
                .into());
            }
        }
        if self.reinit_after_frames == 0 {
            return Err("tracker setting `reinit_after_frames` must be at least 1".into());
        }
        Ok(())
    }
}

/// What the tracker did with a subject's ranges, since the subject's last reset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TrackerStats {
    /// Ranges that updated a site (a site–site range counts once per site it updates).
    pub ranges_used: u64,
    /// Ranges rejected before the filter: not finite, negative, or beyond `max_range_m`.
    pub rejected_implausible: u64,
    /// Ranges rejected by the innovation gate (they contradict the rest).
    pub rejected_outliers: u64,
    /// Values repeated from the previous frame (held by the assembler, or stuck), not used again.
    pub held_repeats: u64,
    /// Times a site was placed afresh from multilateration after its ranges were all rejected.
    pub reinitialisations: u64,
    /// Times a site was reported lost (no accepted range for `lost_after_s`).
    pub sites_lost: u64,
}

/// Whether a site is followed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SiteStatus {
    /// Ranges reached it in the latest frame.
    Tracking,
    /// No accepted range in the latest frame: predicted, with growing uncertainty.
    Coasting,
    /// Not placed yet, or no accepted range for `lost_after_s`.
    Lost,
}

/// One site's estimate at the time of the pose it belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SiteEstimate {
    /// Position, anchor frame, metres.
    pub position: DVec3,
    /// Velocity, m/s.
    pub velocity: DVec3,
    /// Covariance of `position`, m².
    pub covariance: DMat3,
    /// Whether it is followed.
    pub status: SiteStatus,
    /// For a foot ([`SiteTracker::with_feet`]): whether it stands, and how sure that is.
    pub stance: Option<Stance>,
    /// The share, in [0, 1], of the site's ranges used in its frame that the radios reported clear
    /// (quality at least [`QUALITY_CLEAR`]; 1 with none used). With `quality_sigma_m` the weak ones
    /// were weighed down, so `covariance` is larger than clear links alone would make it; site fusion
    /// reads this to tell the two apart ([`super::site_fusion::MeasuredSite::clear_share`]).
    pub clear_share: f64,
}

impl SiteEstimate {
    /// The estimate as a site-fusion measurement (position and inverse covariance), or `None` for a lost
    /// site.
    pub fn as_measurement(&self) -> Option<super::site_fusion::MeasuredSite> {
        if self.status == SiteStatus::Lost {
            return None;
        }
        let information = self.covariance.inverse();
        information
            .is_finite()
            .then_some(super::site_fusion::MeasuredSite {
                position: self.position,
                information,
                clear_share: self.clear_share,
            })
    }

    /// 0 (lost) to 1: one half where the position's σ (root of the covariance's mean diagonal) is 10 cm.
    pub fn confidence(&self) -> f32 {
        if self.status == SiteStatus::Lost {
            return 0.0;
        }
        let var =
            (self.covariance.x_axis.x + self.covariance.y_axis.y + self.covariance.z_axis.z) / 3.0;
        let r = var / (CONFIDENCE_SIGMA_M * CONFIDENCE_SIGMA_M);
        (1.0 / (1.0 + r)) as f32
    }
}

type V6 = [f64; 6];
type M6 = [[f64; 6]; 6];

/// A site's filter state: position then velocity, and their covariance.
#[derive(Clone, Copy, Debug)]
struct SiteFilter {
    x: V6,
    p: M6,
    /// Time of the last accepted range.
    last_update_t: f64,
    /// Frames in a row in which most ranges of this site were rejected, or its place disagreed with the
    /// frame's own multilateration.
    rejected_run: usize,
    /// Frames since the site was placed.
    age: usize,
    /// Sum and count of this frame's squared normalised innovations, and their recent mean (see
    /// [`TrackerSettings::adapt_max`]).
    nis_sum: f64,
    nis_count: u32,
    nis_mean: f64,
}

impl SiteFilter {
    fn placed_at(p: DVec3, t: f64) -> Self {
        let mut cov = [[0.0; 6]; 6];
        for k in 0..3 {
            let sigma = INIT_POSITION_SIGMA_M[usize::from(k == 1)];
            cov[k][k] = sigma * sigma;
            cov[k + 3][k + 3] = INIT_VELOCITY_SIGMA_M_S * INIT_VELOCITY_SIGMA_M_S;
        }
        Self {
            x: [p.x, p.y, p.z, 0.0, 0.0, 0.0],
            p: cov,
            last_update_t: t,
            rejected_run: 0,
            age: 0,
            nis_sum: 0.0,
            nis_count: 0,
            nis_mean: 1.0,
        }
    }

    /// The factor on this site's acceleration σ: the square root of its recent mean normalised innovation
    /// squared, between 1 and `max`.
    fn agility(&self, s: &TrackerSettings) -> f64 {
        (self.nis_mean / s.adapt_ref)
            .sqrt()
            .clamp(1.0, s.adapt_max.max(1.0))
    }

    /// Folds this frame's innovations into the recent mean (weight `alpha`) and starts the next frame.
    fn close_frame(&mut self, alpha: f64) {
        if self.nis_count > 0 {
            let frame = self.nis_sum / f64::from(self.nis_count);
            self.nis_mean += alpha * (frame - self.nis_mean);
        }
        self.nis_sum = 0.0;
        self.nis_count = 0;
    }

    fn position(&self) -> DVec3 {
        DVec3::new(self.x[0], self.x[1], self.x[2])
    }

    /// Propagates the state through `fm` with process noise `q`.
    fn predict(&mut self, fm: &M6, q: &M6) {
        self.x = mat_vec(fm, &self.x);
        self.p = add(&mat_mul(&mat_mul(fm, &self.p), &transpose(fm)), q);
        symmetrise(&mut self.p);
    }

    /// The horizontal (X, Z) speed and its σ (from the velocity covariance's horizontal trace), m/s.
    fn horizontal_speed(&self) -> (f64, f64) {
        let speed = self.x[3].hypot(self.x[5]);
        let var = 0.5 * (self.p[3][3] + self.p[5][5]);
        (speed, var.max(0.0).sqrt())
    }

    /// Measures the velocity as zero with σ `sigma` (m/s) on each axis: a planted foot.
    fn hold_still(&mut self, sigma: f64) {
        let r = sigma * sigma;
        for axis in 3..6 {
            let ph: V6 = std::array::from_fn(|i| self.p[i][axis]);
            let sv = ph[axis] + r;
            let innovation = -self.x[axis];
            let k: V6 = std::array::from_fn(|i| ph[i] / sv);
            for ((x, row), &ki) in self.x.iter_mut().zip(self.p.iter_mut()).zip(&k) {
                *x += ki * innovation;
                for (pij, &phj) in row.iter_mut().zip(&ph) {
                    *pij -= ki * phj;
                }
            }
        }
        symmetrise(&mut self.p);
    }

    /// Measures the height as `height` with σ `sigma` (a planted foot on the floor), unless the two
    /// disagree by more than `gate` σs of their combined spread (a foot planted on something else).
    fn hold_height(&mut self, height: f64, sigma: f64, gate: f64) {
        let ph: V6 = std::array::from_fn(|i| self.p[i][1]);
        let sv = ph[1] + sigma * sigma;
        let innovation = height - self.x[1];
        if innovation.abs() > gate * sv.sqrt() {
            return;
        }
        let k: V6 = std::array::from_fn(|i| ph[i] / sv);
        for ((x, row), &ki) in self.x.iter_mut().zip(self.p.iter_mut()).zip(&k) {
            *x += ki * innovation;
            for (pij, &phj) in row.iter_mut().zip(&ph) {
                *pij -= ki * phj;
            }
        }
        symmetrise(&mut self.p);
    }

    /// A lifting foot: the velocity and its covariance of `free`, the unconstrained twin, with this
    /// filter's position (the one the stance averaged); position and velocity start uncorrelated.
    fn take_velocity_of(&mut self, free: &SiteFilter) {
        for i in 3..6 {
            self.x[i] = free.x[i];
            for j in 0..6 {
                let v = if j >= 3 { free.p[i][j] } else { 0.0 };
                self.p[i][j] = v;
                self.p[j][i] = v;
            }
        }
    }

    fn position_cov(&self) -> DMat3 {
        position_block(&self.p)
    }

    /// One scalar range update against a point `other` whose own position uncertainty along the range is
    /// folded into `var`. Returns whether the range was used (else it was gated out).
    fn update_range(&mut self, other: DVec3, range: f64, var: f64, s: &TrackerSettings) -> bool {
        let diff = self.position() - other;
        let h = diff.length();
        if h < 1e-6 {
            return false; // no direction to correct along
        }
        let u = diff / h;
        let hvec = [u.x, u.y, u.z, 0.0, 0.0, 0.0];
        let ph = mat_vec(&self.p, &hvec); // P Hᵀ
        let hph = dot(&hvec, &ph);
        let innovation = range - h;
        let nu = innovation.abs() / (hph + var).sqrt();
        if nu > s.gate && self.age >= SETTLE_FRAMES {
            return false;
        }
        if self.age >= SETTLE_FRAMES {
            // Bounded, so one outlier cannot make a site nimble.
            self.nis_sum += nu.min(s.huber.max(s.nlos_huber) * 2.0).powi(2);
            self.nis_count += 1;
        }
        // Huber: beyond the threshold the range's variance grows so its pull is k·σ, not its residual.
        // A range longer than predicted may have gone through the body (NLoS: always longer), so its
        // threshold is lower.
        let k = if innovation > 0.0 {
            s.nlos_huber
        } else {
            s.huber
        };
        let var = if nu > k { var * nu / k } else { var };
        let sv = hph + var;
        let k: V6 = std::array::from_fn(|i| ph[i] / sv);
        for ((x, row), &ki) in self.x.iter_mut().zip(self.p.iter_mut()).zip(&k) {
            *x += ki * innovation;
            for (pij, &phj) in row.iter_mut().zip(&ph) {
                *pij -= ki * phj;
            }
        }
        symmetrise(&mut self.p);
        true
    }
}

/// One filter step of one site, kept for the fixed-lag smoother.
#[derive(Clone, Copy, Debug)]
struct StepRecord {
    /// The filtered state after this frame's ranges.
    filtered: SiteFilter,
    /// The prediction into this frame from the previous one, and the transition it used; `None` where the
    /// site was (re)placed in this frame, which starts a new chain.
    predicted: Option<(V6, M6, M6)>,
    status: SiteStatus,
    stance: Option<Stance>,
    /// The share of the site's ranges in this frame that were clear ([`SiteEstimate::clear_share`]).
    clear_share: f64,
}

/// A foot's stance and, while it is planted, its filter without the zero-velocity constraint: the
/// estimate that tells when it lifts again (the constrained one's velocity is held at zero).
#[derive(Clone, Copy, Debug)]
struct FootTrack {
    detector: StanceDetector,
    free: Option<SiteFilter>,
    stance: Option<Stance>,
}

impl FootTrack {
    fn new(t: f64) -> Self {
        Self {
            detector: StanceDetector::new(t),
            free: None,
            stance: None,
        }
    }
}

#[derive(Clone, Debug)]
struct FrameRecord {
    t: f64,
    sites: Vec<Option<StepRecord>>,
}

#[derive(Clone, Debug, Default)]
struct SubjectTrack {
    sites: Vec<Option<SiteFilter>>,
    /// Time of the subject's first frame, and whether its poses have started (see [`STARTUP_S`]).
    first_t: Option<f64>,
    started: bool,
    /// For each unplaced site, its latest placement and how many frames in a row agreed with it.
    candidates: Vec<Option<(DVec3, usize)>>,
    last_t: Option<f64>,
    /// The previous frame's distances and mask, to recognise held values.
    previous: Option<(Vec<f64>, Vec<bool>)>,
    history: VecDeque<FrameRecord>,
    /// One per foot ([`SiteTracker::with_feet`]), in that order.
    feet: Vec<FootTrack>,
    /// The estimates of the latest pose returned.
    shown: Vec<SiteEstimate>,
    stats: TrackerStats,
    /// The latest clear root–head ranges (see [`TrackerSettings::torso_sigma_m`]), and a buffer their
    /// median is taken in.
    torso: VecDeque<f64>,
    torso_scratch: Vec<f64>,
    /// Whether the subject's radios have reported a link quality below 1 ([`BodyShadow::applies`]).
    quality_reported: bool,
}

/// The site tracker as a [`Solver`] of the sensor sites (see the module docs).
#[derive(Clone, Debug)]
pub struct SiteTracker {
    layout: SensorLayout,
    anchors: Anchors,
    settings: TrackerSettings,
    /// The feet's site indices and their stance test (empty: no site is tested).
    feet: Vec<usize>,
    stance: StanceSettings,
    subjects: HashMap<SubjectId, SubjectTrack>,
    /// The head's site on a human or quadruped layout (see [`TrackerSettings::torso_sigma_m`]).
    head_site: Option<usize>,
    /// The sites a person's body is sketched from ([`TrackerSettings::shadow`]); `None` on other bodies.
    shadow_sites: Option<ShadowSites>,
}

impl SiteTracker {
    /// A tracker for subjects wearing `layout`, in the frame of `anchors`.
    pub fn new(
        layout: SensorLayout,
        anchors: Anchors,
        settings: TrackerSettings,
    ) -> Result<Self, crate::SettingError> {
        settings.validate()?;
        // A human's pelvis–head span (the spine), a quadruped's withers–head span (the neck, which bends
        // but keeps its length better than the ranges keep theirs): `animal::quadruped_layout` puts the
        // head second.
        let head_site = if layout.joints == crate::skeleton::JointSet::smpl24() {
            layout
                .sites
                .iter()
                .position(|s| s.joint == crate::skeleton::smpl::HEAD)
                .filter(|&k| k > 0)
        } else {
            (layout.name.starts_with("quadruped") && layout.sites.len() >= 2).then_some(1)
        };
        Ok(Self {
            head_site,
            shadow_sites: ShadowSites::of(&layout),
            layout,
            anchors,
            settings,
            feet: Vec::new(),
            stance: StanceSettings::for_height(0.9),
            subjects: HashMap::new(),
        })
    }

    /// Declares the layout's foot sites (indices in layout order): each is tested for stance
    /// ([`super::stance`]) and, while it stands, held still — its velocity measured as zero, its process
    /// noise `stance.stance_accel_m_s2` — which averages its ranges over the whole stance. Each estimate
    /// then carries its [`Stance`]. Forgets every subject.
    pub fn with_feet(
        mut self,
        feet: &[usize],
        stance: StanceSettings,
    ) -> Result<Self, crate::SettingError> {
        stance.validate()?;
        let ns = self.layout.sites.len();
        if let Some(&bad) = feet.iter().find(|&&f| f >= ns) {
            return Err(format!(
                "foot site {bad} is not a site of layout `{}` ({ns} sites)",
                self.layout.name
            )
            .into());
        }
        if feet.contains(&0) {
            return Err("the root site cannot be a foot".into());
        }
        let mut sorted = feet.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != feet.len() {
            return Err("a foot site is listed twice".into());
        }
        self.feet = feet.to_vec();
        self.stance = stance;
        self.subjects.clear();
        Ok(self)
    }

    /// The foot sites and their stance settings (see [`SiteTracker::with_feet`]).
    pub fn feet(&self) -> (&[usize], &StanceSettings) {
        (&self.feet, &self.stance)
    }

    /// The settings.
    pub fn settings(&self) -> &TrackerSettings {
        &self.settings
    }

    /// The site estimates of the latest pose returned for `subject` (sites in layout order), or `None`
    /// before its first pose.
    pub fn estimates(&self, subject: SubjectId) -> Option<&[SiteEstimate]> {
        self.subjects
            .get(&subject)
            .map(|s| s.shown.as_slice())
            .filter(|s| !s.is_empty())
    }

    /// The causal estimates of `subject`'s newest frame: in live mode the same as [`Self::estimates`];
    /// with a fixed lag, the filter's estimates of the frame just stepped, before any smoothing over later
    /// frames (what a consumer needs that must not wait, such as WiP's measured prior). `None` before the
    /// subject's first frame.
    pub fn newest_estimates(&self, subject: SubjectId) -> Option<Vec<SiteEstimate>> {
        let record = self.subjects.get(&subject)?.history.back()?;
        Some(
            record
                .sites
                .iter()
                .map(|r| r.as_ref().map(estimate_of).unwrap_or_else(lost_estimate))
                .collect(),
        )
    }

    /// What the tracker did with `subject`'s ranges since its last reset.
    pub fn stats(&self, subject: SubjectId) -> TrackerStats {
        self.subjects
            .get(&subject)
            .map(|s| s.stats)
            .unwrap_or_default()
    }

    /// Ends `subject`'s stream: the smoothed estimates of the frames a fixed-lag tracker still holds back
    /// (with their times, oldest first; none for a live one), as [`Solver::flush`] returns its poses, and
    /// forgets the subject.
    pub fn flush_estimates(&mut self, subject: SubjectId) -> Vec<(f64, Vec<SiteEstimate>)> {
        let ns = self.layout.sites.len();
        let Some(track) = self.subjects.remove(&subject) else {
            return Vec::new();
        };
        if self.settings.mode.delay_s() == 0.0 || !track.started {
            return Vec::new();
        }
        (0..track.history.len())
            .map(|k| (track.history[k].t, Self::smoothed(&track.history, k, ns)))
            .filter(|(_, e)| e.iter().any(|e| e.status != SiteStatus::Lost))
            .collect()
    }

    /// Runs the filter over one frame and records the step.
    fn filter_frame(&mut self, subject: SubjectId, frame: &PwdFrame) {
        let ns = self.layout.sites.len();
        let n = frame.nodes();
        let anchors = &self.anchors.positions;
        let s = self.settings;
        // The root site (the pelvis) moves more smoothly than the limbs' sites.
        let accel = |site: usize| {
            if site == 0 {
                s.root_accel_m_s2
            } else {
                s.site_accel_m_s2
            }
        };
        let t = frame.t;
        let feet = &self.feet;
        let stance = self.stance;
        let track = self.subjects.entry(subject).or_default();
        if track.sites.len() != ns {
            track.sites = vec![None; ns];
            track.candidates = vec![None; ns];
        }
        if track.feet.len() != feet.len() {
            track.feet = vec![FootTrack::new(t); feet.len()];
        }
        let foot_of = |site: usize| feet.iter().position(|&f| f == site);
        let dt = match track.last_t {
            Some(prev) if t > prev && t - prev <= MAX_FRAME_GAP_S => t - prev,
            Some(prev) if t <= prev => 0.0,
            Some(_) => {
                // A long gap: nothing carried over is worth predicting.
                track.sites.iter_mut().for_each(|f| *f = None);
                track.feet.iter_mut().for_each(|f| *f = FootTrack::new(t));
                track.history.clear();
                track.first_t = None;
                track.started = false;
                0.0
            }
            None => 0.0,
        };
        // A frame older than the last one is filtered as if it were simultaneous with it.
        track.last_t = Some(
            track
                .last_t
                .map_or(t, |prev| if t < prev { prev } else { t }),
        );

        // Which ranges are plausible, and which of those are new measurements (the filter uses only
        // these; placements use every plausible one, held or not).
        let mut usable = vec![false; n * n];
        let mut plausible = vec![false; n * n];
        for i in 0..ns {
            for j in i + 1..n {
                let k = i * n + j;
                if !frame.mask[k] {
                    continue;
                }
                let d = frame.distances[k];
                let repeated = track.previous.as_ref().is_some_and(|(pd, pm)| {
                    pm.get(k) == Some(&true) && pd[k].to_bits() == d.to_bits()
                });
                if !(d.is_finite() && d >= 0.0 && d <= s.max_range_m) {
                    if !repeated {
                        track.stats.rejected_implausible += 1;
                    }
                    continue;
                }
                plausible[k] = true;
                plausible[j * n + i] = true;
                if repeated {
                    track.stats.held_repeats += 1;
                } else {
                    usable[k] = true;
                    usable[j * n + i] = true;
                }
            }
        }
        // Kept for the next frame's held-value test; the buffers are reused.
        match &mut track.previous {
            Some((d, m)) => {
                d.clone_from(&frame.distances);
                m.clone_from(&frame.mask);
            }
            None => track.previous = Some((frame.distances.clone(), frame.mask.clone())),
        }
        let range = |i: usize, j: usize| usable[i * n + j].then(|| frame.distances[i * n + j]);
        // A weak link's extra variance (see `quality_sigma_m`).
        let weak = |i: usize, j: usize| {
            let below = f64::from((QUALITY_CLEAR - frame.quality(i, j)).max(0.0));
            (s.quality_sigma_m * below).powi(2)
        };

        // Predict.
        let mut predicted: Vec<Option<(V6, M6, M6)>> = vec![None; ns];
        for (i, slot) in track.sites.iter_mut().enumerate() {
            let Some(f) = slot else { continue };
            let coasting = track
                .history
                .back()
                .is_some_and(|r| r.sites[i].is_some_and(|st| st.status == SiteStatus::Coasting));
            let decay = if coasting {
                (-dt / s.coast_decay_s).exp()
            } else {
                1.0
            };
            let fm = transition(dt, decay);
            let free_accel = accel(i) * f.agility(&s);
            let foot = foot_of(i).map(|k| &mut track.feet[k]);
            // A planted foot barely moves; its unconstrained twin follows as any site would.
            let accel = match foot {
                Some(FootTrack {
                    free: Some(free), ..
                }) => {
                    free.predict(&fm, &process_noise(dt, free_accel));
                    stance.stance_accel_m_s2
                }
                _ => free_accel,
            };
            f.predict(&fm, &process_noise(dt, accel));
            predicted[i] = Some((f.x, f.p, fm));
        }

        // The body in the paths, sketched from where the sites are predicted before any range moves them
        // (nothing is gathered where it does not apply: other bodies, radios that report no quality).
        track.quality_reported = track.quality_reported || frame.quality.iter().any(|&q| q < 1.0);
        let shadow_sites = self
            .shadow_sites
            .as_ref()
            .filter(|_| s.shadow.applies(track.quality_reported));
        let predicted_at: Vec<Option<DVec3>> = match shadow_sites {
            Some(_) => track
                .sites
                .iter()
                .map(|f| f.map(|f| f.position()))
                .collect(),
            None => Vec::new(),
        };
        let sketch = shadow_sites.and_then(|sites| sites.sketch(&predicted_at));
        let predicted_place = |i: usize| predicted_at.get(i).copied().flatten();
        let excess = |i: usize, other: DVec3, with_legs: bool| match (sketch, predicted_place(i)) {
            (Some(body), Some(at)) => body.excess(&s.shadow, at, other, with_legs),
            _ => 0.0,
        };
        // Between two sites the torso alone counts (see `BodySketch::inside_length`).
        let excess_between =
            |i: usize, j: usize| predicted_place(j).map_or(0.0, |at| excess(i, at, false));

        // Site–anchor ranges.
        let mut used = vec![0usize; ns];
        let mut rejected = vec![0usize; ns];
        for i in 0..ns {
            let Some(f) = track.sites[i].as_mut() else {
                continue;
            };
            for (a, &anchor) in anchors.iter().enumerate() {
                if let Some(r) = range(i, ns + a) {
                    let r = r - excess(i, anchor, true);
                    let var = s.anchor_range_sigma_m * s.anchor_range_sigma_m + weak(i, ns + a);
                    if f.update_range(anchor, r, var, &s) {
                        used[i] += 1;
                    } else {
                        rejected[i] += 1;
                    }
                    if let Some(free) = foot_of(i).and_then(|k| track.feet[k].free.as_mut()) {
                        free.update_range(anchor, r, var, &s);
                    }
                }
            }
        }
        // Site–site ranges, each site against the other's estimate before this pair's update.
        for i in 0..ns {
            for j in i + 1..ns {
                let Some(r) = range(i, j) else { continue };
                let (Some(fi), Some(fj)) = (track.sites[i], track.sites[j]) else {
                    continue;
                };
                let r = r - excess_between(i, j);
                for (me, other, mine) in [(i, fj, fi), (j, fi, fj)] {
                    let u = (mine.position() - other.position()).normalize_or_zero();
                    let var = s.site_range_sigma_m * s.site_range_sigma_m
                        + weak(i, j)
                        + u.dot(other.position_cov() * u);
                    let f = track.sites[me].as_mut().expect("checked above");
                    if f.update_range(other.position(), r, var, &s) {
                        used[me] += 1;
                    } else {
                        rejected[me] += 1;
                    }
                    if let Some(free) = foot_of(me).and_then(|k| track.feet[k].free.as_mut()) {
                        free.update_range(other.position(), r, var, &s);
                    }
                }
            }
        }

        // The torso's length: the root–head distance (pelvis or withers) held near its recent median.
        if let Some(head) = self.head_site.filter(|_| s.torso_sigma_m > 0.0) {
            // Only clear links: a path through the body reads long, and would stretch the torso.
            if let Some(r) = range(0, head).filter(|_| frame.quality(0, head) >= QUALITY_CLEAR) {
                track.torso.push_back(r);
                if track.torso.len() > TORSO_WINDOW {
                    track.torso.pop_front();
                }
            }
            if track.torso.len() >= TORSO_WINDOW / 10
                && let (Some(fi), Some(fj)) = (track.sites[0], track.sites[head])
            {
                let scratch = &mut track.torso_scratch;
                scratch.clear();
                scratch.extend(track.torso.iter().copied());
                let mid = scratch.len() / 2;
                let length = *scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
                for (me, other, mine) in [(0, fj, fi), (head, fi, fj)] {
                    let u = (mine.position() - other.position()).normalize_or_zero();
                    let var = s.torso_sigma_m * s.torso_sigma_m + u.dot(other.position_cov() * u);
                    let f = track.sites[me].as_mut().expect("checked above");
                    f.update_range(other.position(), length, var, &s);
                }
            }
        }

        // Stance: each foot's unconstrained velocity says whether it stands; a standing foot's velocity is
        // measured as zero.
        for (k, &site) in feet.iter().enumerate() {
            let foot = &mut track.feet[k];
            let Some(f) = track.sites[site].as_mut() else {
                *foot = FootTrack::new(t);
                continue;
            };
            let unconstrained = foot.free.as_ref().unwrap_or(f);
            let (speed, speed_sigma) = unconstrained.horizontal_speed();
            // Whether the unconstrained twin has slid away from where the planted foot is held.
            let slid = stance.slide_m > 0.0 && {
                let d = unconstrained.position() - f.position();
                d.x.hypot(d.z) > stance.slide_m
            };
            let was_planted = foot.detector.planted();
            let st = foot.detector.update(t, speed, speed_sigma, slid, &stance);
            match (was_planted, st.planted) {
                (false, true) => foot.free = Some(*f),
                (true, false) => {
                    if let Some(free) = foot.free.take() {
                        if slid {
                            *f = free;
                        } else {
                            f.take_velocity_of(&free);
                        }
                    }
                }
                _ => {}
            }
            if st.planted {
                f.hold_still(stance.zero_velocity_sigma_m_s);
                if stance.planted_height_sigma_m > 0.0 {
                    f.hold_height(
                        stance.planted_height_m,
                        stance.planted_height_sigma_m,
                        s.gate,
                    );
                }
            }
            foot.stance = Some(st);
        }

        let alpha = 1.0 - (-dt / s.adapt_tau_s).exp();
        for f in track.sites.iter_mut().flatten() {
            f.close_frame(alpha);
        }

        // Place new sites, restart lost ones, and say what each site is doing. A placement starts from the
        // reference anchors' trilateration, so those three ranges are what a site needs.
        let fully_ranged: Vec<bool> = (0..ns)
            .map(|i| (0..3).all(|a| plausible[i * n + ns + a]))
            .collect();
        // This frame's own multilateration: where new sites are placed, and the check that a tracked site
        // has not settled into a wrong solution its ranges cannot tell apart (a head mirrored below the
        // pelvis, a height the floor anchors barely see).
        let placement = fully_ranged.iter().any(|&r| r).then(|| {
            let ok: Vec<bool> = (0..n * n)
                .map(|k| plausible[k] || (k / n >= ns && k % n >= ns && frame.mask[k]))
                .collect();
            place_sites(&frame.distances, &ok, ns, &self.anchors, &PLACEMENT)
        });
        let suspect: Vec<bool> = (0..ns)
            .map(|i| {
                let Some(f) = &track.sites[i] else {
                    return false;
                };
                // A foot near the anchors' plane is checked across the floor only where the stance
                // settings say so (see `StanceSettings::check_height`).
                let across_only = !stance.check_height && feet.contains(&i);
                let diverged = placement.as_ref().is_some_and(|pl| {
                    let sigma = (f.p[0][0] + f.p[1][1] + f.p[2][2]).max(0.0).sqrt();
                    let mut apart = pl.sites[i] - f.position();
                    if across_only {
                        apart.y = 0.0;
                    }
                    fully_ranged[i] && apart.length() > DIVERGED_M + 3.0 * sigma
                });
                rejected[i] > used[i] || diverged
            })
            .collect();
        // Unplaced sites wait for placements that agree; a frame that does not range a site (a burst of
        // dropouts, a frame between two radio cycles) neither confirms nor breaks its run.
        for (i, slot) in track.candidates.iter_mut().enumerate() {
            if track.sites[i].is_some() {
                *slot = None;
                continue;
            }
            let candidate = placement
                .as_ref()
                .filter(|_| fully_ranged[i])
                .map(|pl| pl.sites[i]);
            *slot = match (candidate, *slot) {
                (None, kept) => kept,
                (Some(p), Some((q, k))) if (p - q).length() <= CONFIRM_M => Some((p, k + 1)),
                (Some(p), _) => Some((p, 1)),
            };
        }
        let needs_place: Vec<bool> = (0..ns)
            .map(|i| match &track.sites[i] {
                None => {
                    fully_ranged[i] && track.candidates[i].is_some_and(|(_, k)| k >= CONFIRM_FRAMES)
                }
                Some(f) => {
                    fully_ranged[i] && suspect[i] && f.rejected_run + 1 >= s.reinit_after_frames
                }
            })
            .collect();
        let mut record = FrameRecord {
            t,
            sites: vec![None; ns],
        };
        for i in 0..ns {
            if needs_place[i] {
                let p = placement.as_ref().expect("placed above").sites[i];
                if track.sites[i].is_some() {
                    track.stats.reinitialisations += 1;
                }
                track.sites[i] = Some(SiteFilter::placed_at(p, t));
                predicted[i] = None;
                if let Some(k) = foot_of(i) {
                    track.feet[k] = FootTrack::new(t);
                }
            }
            let Some(f) = track.sites[i].as_mut() else {
                continue;
            };
            track.stats.ranges_used += used[i] as u64;
            track.stats.rejected_outliers += rejected[i] as u64;
            if used[i] > 0 || needs_place[i] {
                f.last_update_t = t;
            }
            f.age += 1;
            if suspect[i] && !needs_place[i] {
                f.rejected_run += 1;
            } else {
                f.rejected_run = 0;
            }
            // Tags are worn above the floor.
            if f.x[1] < 0.0 {
                f.x[1] = 0.0;
                f.x[4] = f.x[4].max(0.0);
            }
            if let Some(free) = foot_of(i).and_then(|k| track.feet[k].free.as_mut())
                && free.x[1] < 0.0
            {
                free.x[1] = 0.0;
                free.x[4] = free.x[4].max(0.0);
            }
            if t - f.last_update_t > s.lost_after_s {
                track.sites[i] = None;
                track.stats.sites_lost += 1;
                if let Some(k) = foot_of(i) {
                    track.feet[k] = FootTrack::new(t);
                }
                continue;
            }
            let status = if used[i] > 0 || needs_place[i] {
                SiteStatus::Tracking
            } else {
                SiteStatus::Coasting
            };
            let (used_links, clear_links) = (0..n)
                .filter(|&j| j != i && usable[i * n + j])
                .fold((0u32, 0u32), |(u, c), j| {
                    (u + 1, c + u32::from(frame.quality(i, j) >= QUALITY_CLEAR))
                });
            record.sites[i] = Some(StepRecord {
                filtered: *f,
                predicted: predicted[i],
                status,
                stance: foot_of(i).and_then(|k| track.feet[k].stance),
                clear_share: if used_links == 0 {
                    1.0
                } else {
                    f64::from(clear_links) / f64::from(used_links)
                },
            });
        }
        track.history.push_back(record);
    }

    /// The smoothed estimates of history frame `target` (RTS backwards from the newest frame).
    fn smoothed(history: &VecDeque<FrameRecord>, target: usize, ns: usize) -> Vec<SiteEstimate> {
        (0..ns)
            .map(|i| {
                let newest = history.len() - 1;
                let Some(mut rec) = history[target].sites[i] else {
                    return lost_estimate();
                };
                // Walk back from the newest frame of this site's unbroken chain that reaches `target`.
                let mut end = target;
                while end < newest {
                    match history[end + 1].sites[i] {
                        Some(next) if next.predicted.is_some() => end += 1,
                        _ => break,
                    }
                }
                let last = history[end].sites[i].expect("chain frames hold the site");
                let (mut xs, mut ps) = (last.filtered.x, last.filtered.p);
                for k in (target..end).rev() {
                    let cur = history[k].sites[i].expect("chain frames hold the site");
                    let (xp, pp, fm) = history[k + 1].sites[i]
                        .and_then(|r| r.predicted)
                        .expect("chain links are predicted");
                    let Some(pp_inv) = invert(&pp) else {
                        // A singular prediction: keep the filtered estimate from here on.
                        xs = cur.filtered.x;
                        ps = cur.filtered.p;
                        continue;
                    };
                    let c = mat_mul(&mat_mul(&cur.filtered.p, &transpose(&fm)), &pp_inv);
                    let dx: V6 = std::array::from_fn(|r| xs[r] - xp[r]);
                    let corr = mat_vec(&c, &dx);
                    xs = std::array::from_fn(|r| cur.filtered.x[r] + corr[r]);
                    let dp = sub(&ps, &pp);
                    ps = add(&cur.filtered.p, &mat_mul(&mat_mul(&c, &dp), &transpose(&c)));
                    symmetrise(&mut ps);
                }
                rec.filtered.x = xs;
                rec.filtered.p = ps;
                estimate_of(&rec)
            })
            .collect()
    }

    /// The pose of `estimates` shown at `t`; `None` when every site is lost.
    fn pose_of(&self, t: f64, estimates: &[SiteEstimate]) -> Option<Pose> {
        let sites: Vec<Option<DVec3>> = estimates
            .iter()
            .map(|e| (e.status != SiteStatus::Lost).then_some(e.position))
            .collect();
        let confidence = estimates.iter().map(SiteEstimate::confidence).sum::<f32>()
            / estimates.len().max(1) as f32;
        let mut pose = Pose::of_sites(t, &self.layout, &sites, confidence, true)?;
        if !self.feet.is_empty() {
            pose.stance = estimates.iter().map(|e| e.stance).collect();
        }
        Some(pose)
    }
}

fn lost_estimate() -> SiteEstimate {
    SiteEstimate {
        position: DVec3::ZERO,
        velocity: DVec3::ZERO,
        covariance: DMat3::from_diagonal(DVec3::splat(f64::MAX / 4.0)),
        status: SiteStatus::Lost,
        stance: None,
        clear_share: 1.0,
    }
}

fn estimate_of(rec: &StepRecord) -> SiteEstimate {
    let x = rec.filtered.x;
    SiteEstimate {
        position: DVec3::new(x[0], x[1].max(0.0), x[2]),
        velocity: DVec3::new(x[3], x[4], x[5]),
        covariance: rec.filtered.position_cov(),
        status: rec.status,
        stance: rec.stance,
        clear_share: rec.clear_share,
    }
}

impl Solver for SiteTracker {
    fn name(&self) -> String {
        match self.settings.mode {
            TrackerMode::Live => "track".into(),
            TrackerMode::FixedLag { delay_s } => format!("track (fixed-lag {delay_s} s)"),
        }
    }

    fn reconstructs(&self) -> Reconstructs {
        Reconstructs::SitesOnly
    }

    fn reset(&mut self, subject: SubjectId) {
        self.subjects.remove(&subject);
    }

    fn step(&mut self, subject: SubjectId, frame: &PwdFrame) -> Result<Pose, SolveError> {
        let ns = self.layout.sites.len();
        SolveError::check_sites(ns, frame)?;
        self.filter_frame(subject, frame);
        let delay = self.settings.mode.delay_s();
        let track = self.subjects.get_mut(&subject).expect("filtered above");
        let first_t = *track.first_t.get_or_insert(frame.t);
        if !track.started {
            track.started =
                track.sites.iter().all(Option::is_some) || frame.t - first_t >= STARTUP_S;
            if !track.started {
                track.history.clear();
                return Err(SolveError::NotEnoughData {
                    subject,
                    measured: frame.measured_pairs(),
                    t: frame.t,
                });
            }
            // Poses start at this frame: the frames before it are not shown.
            let newest = track.history.len() - 1;
            track.history.drain(..newest);
        }
        let newest = track.history.len() - 1;
        // The frame to show: the newest for live, else the latest one at least `delay` old.
        let due = (0..=newest)
            .rev()
            .find(|&k| track.history[k].t <= frame.t - delay + 1e-9);
        let Some(due) = due else {
            return Err(SolveError::Delayed {
                subject,
                t: frame.t,
                delay_s: delay,
            });
        };
        let estimates = if delay == 0.0 {
            track.history[due]
                .sites
                .iter()
                .map(|r| r.as_ref().map(estimate_of).unwrap_or_else(lost_estimate))
                .collect()
        } else {
            Self::smoothed(&track.history, due, ns)
        };
        let shown_t = track.history[due].t;
        // Older frames are no longer needed: the next pose shows a later one.
        track.history.drain(..due);
        if delay == 0.0 {
            track.history.drain(..track.history.len() - 1);
        } else {
            // `due` itself goes too: the next call shows a later frame.
            track.history.pop_front();
        }
        let pose = self.pose_of(shown_t, &estimates);
        self.subjects.get_mut(&subject).expect("exists").shown = estimates;
        pose.ok_or(SolveError::NotEnoughData {
            subject,
            measured: frame.measured_pairs(),
            t: frame.t,
        })
    }

    fn flush(&mut self, subject: SubjectId) -> Vec<Pose> {
        self.flush_estimates(subject)
            .into_iter()
            .filter_map(|(t, e)| self.pose_of(t, &e))
            .collect()
    }
}

/// The constant-velocity transition over `dt`, the velocity scaled by `decay`.
fn transition(dt: f64, decay: f64) -> M6 {
    let mut f = identity();
    for k in 0..3 {
        f[k][k + 3] = dt;
        f[k + 3][k + 3] = decay;
    }
    f
}

/// White-acceleration process noise over `dt` with spectral density `accel²`.
fn process_noise(dt: f64, accel: f64) -> M6 {
    let q = accel * accel;
    let mut m = [[0.0; 6]; 6];
    for k in 0..3 {
        m[k][k] = q * dt * dt * dt / 3.0;
        m[k][k + 3] = q * dt * dt / 2.0;
        m[k + 3][k] = q * dt * dt / 2.0;
        m[k + 3][k + 3] = q * dt;
    }
    m
}

fn identity() -> M6 {
    std::array::from_fn(|i| std::array::from_fn(|j| if i == j { 1.0 } else { 0.0 }))
}

fn position_block(p: &M6) -> DMat3 {
    DMat3::from_cols_array(&[
        p[0][0], p[1][0], p[2][0], p[0][1], p[1][1], p[2][1], p[0][2], p[1][2], p[2][2],
    ])
}

fn dot(a: &V6, b: &V6) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn mat_vec(m: &M6, v: &V6) -> V6 {
    std::array::from_fn(|i| dot(&m[i], v))
}

fn mat_mul(a: &M6, b: &M6) -> M6 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..6).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &M6) -> M6 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn add(a: &M6, b: &M6) -> M6 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[i][j] + b[i][j]))
}

fn sub(a: &M6, b: &M6) -> M6 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[i][j] - b[i][j]))
}

#[allow(clippy::needless_range_loop)] // the upper triangle, mirrored: indices say it best
fn symmetrise(p: &mut M6) {
    for i in 0..6 {
        for j in i + 1..6 {
            let m = 0.5 * (p[i][j] + p[j][i]);
            p[i][j] = m;
            p[j][i] = m;
        }
    }
}

/// Gauss–Jordan inverse with partial pivoting; `None` when singular.
fn invert(m: &M6) -> Option<M6> {
    let mut a = *m;
    let mut inv = identity();
    for col in 0..6 {
        let pivot = (col..6).max_by(|&r, &s| a[r][col].abs().total_cmp(&a[s][col].abs()))?;
        if a[pivot][col].abs() < 1e-300 {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let d = a[col][col];
        for k in 0..6 {
            a[col][k] /= d;
            inv[col][k] /= d;
        }
        for r in 0..6 {
            if r != col {
                let f = a[r][col];
                if f != 0.0 {
                    for k in 0..6 {
                        a[r][k] -= f * a[col][k];
                        inv[r][k] -= f * inv[col][k];
                    }
                }
            }
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Clip, ClipOptions, clip_from_bvh, demo::demo_bvh};
    use crate::pipeline::eval::{EvalConfig, evaluate_clip};
    use crate::sim::NoiseModel;
    use crate::solve::MultilaterationSolver;
    use crate::solve::multilateration::test_util::body_sites;

    fn demo(seconds: f64) -> Clip {
        clip_from_bvh(
            &demo_bvh(seconds),
            "demo",
            "<demo>",
            &ClipOptions::default(),
        )
        .unwrap()
    }

    fn cfg(noise: NoiseModel) -> EvalConfig {
        EvalConfig {
            layout: SensorLayout::feet(),
            anchors: Anchors::square(3.0),
            placement: crate::pipeline::eval::Placement::Centred,
            noise,
            seed: 0,
            pair_timeout_s: 0.2,
        }
    }

    fn tracker(mode: TrackerMode) -> SiteTracker {
        let settings = TrackerSettings {
            mode,
            ..TrackerSettings::default()
        };
        SiteTracker::new(SensorLayout::feet(), Anchors::square(3.0), settings).unwrap()
    }

    /// `count` frames at 30 fps of the sites `sites_at(t)`, every range exact, 3 m anchors.
    fn exact_frames(
        count: usize,
        sites_at: impl Fn(f64) -> Vec<DVec3>,
    ) -> Vec<(PwdFrame, Vec<DVec3>)> {
        let anchors = Anchors::square(3.0);
        (0..count)
            .map(|f| {
                let t = f as f64 / 30.0;
                let sites = sites_at(t);
                (PwdFrame::from_positions(t, &sites, &anchors), sites)
            })
            .collect()
    }

    /// The body's sites moved by `d`.
    fn body_moved(d: DVec3) -> Vec<DVec3> {
        body_sites().into_iter().map(|p| p + d).collect()
    }

    /// Frames of a body walking at 1 m/s along +X with every range exact.
    fn walking_frames(count: usize) -> Vec<(PwdFrame, Vec<DVec3>)> {
        exact_frames(count, |t| body_moved(DVec3::new(t - 1.0, 0.0, 0.0)))
    }

    fn max_error(pose: &Pose, sites: &[DVec3]) -> f64 {
        SensorLayout::feet()
            .site_joints()
            .iter()
            .zip(sites)
            .map(|(&j, s)| (pose.joints[j] - *s).length())
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_torsos_length_steadies_a_noisy_pelvis_head_range_unless_the_link_is_weak() {
        // The pelvis–head range carries 10 cm of white noise (the walking body's torso does not change
        // length): held near its median, the head follows the other ranges.
        let error = |torso_sigma_m: f64, quality: f32| {
            let settings = TrackerSettings {
                torso_sigma_m,
                ..TrackerSettings::default()
            };
            let mut rng = crate::sim::rng::Rng::new(11);
            mean_head_error(settings, 150, 60, |frame| {
                let d = frame.get(0, HEAD).unwrap();
                frame.set(0, HEAD, d + 0.1 * rng.normal());
                frame.set_quality(0, HEAD, quality);
            })
        };
        let (off, on) = (error(0.0, 1.0), error(0.05, 1.0));
        assert!(on < 0.8 * off, "with the torso {on} m, without {off} m");
        // A weak link never enters the median: the constraint stays out of it.
        assert_eq!(error(0.05, 0.5), error(0.0, 0.5));
    }

    #[test]
    fn a_quadrupeds_neck_steadies_a_noisy_withers_head_range() {
        // Withers, head and four feet of a 1 m animal walking along +X over the anchors.
        let frames: Vec<(PwdFrame, Vec<DVec3>)> = (0..150)
            .map(|f| {
                let t = f as f64 / 30.0;
                let at = DVec3::new(0.5 + 0.6 * t, 0.0, 1.5);
                let sites: Vec<DVec3> = [
                    (0.0, 1.0, 0.0),
                    (0.6, 1.2, 0.0),
                    (0.2, 0.0, 0.15),
                    (0.2, 0.0, -0.15),
                    (-0.5, 0.0, 0.15),
                    (-0.5, 0.0, -0.15),
                ]
                .into_iter()
                .map(|(x, y, z)| at + DVec3::new(x, y, z))
                .collect();
                (
                    PwdFrame::from_positions(t, &sites, &Anchors::square(3.0)),
                    sites,
                )
            })
            .collect();
        let error = |torso_sigma_m: f64| {
            let settings = TrackerSettings {
                torso_sigma_m,
                ..TrackerSettings::default()
            };
            let mut rng = crate::sim::rng::Rng::new(5);
            mean_site_error(
                SensorLayout::quadruped_sites(),
                frames.clone(),
                settings,
                60,
                |frame| {
                    let d = frame.get(0, HEAD).unwrap();
                    frame.set(0, HEAD, d + 0.1 * rng.normal());
                },
            )
        };
        let (off, on) = (error(0.0), error(0.05));
        assert!(on < 0.8 * off, "with the neck {on} m, without {off} m");
    }

    #[test]
    fn a_link_the_radios_call_weak_loses_its_pull() {
        // The head's range to one anchor runs 40 cm long (through the body); the radios report that link's
        // quality as 0.4. With quality weighting the head stays nearer its true place.
        let error = |quality_sigma_m: f64| {
            let settings = TrackerSettings {
                quality_sigma_m,
                ..TrackerSettings::default()
            };
            mean_head_error(settings, 90, 30, |frame| {
                let a = frame.sites; // anchor_o
                let d = frame.get(HEAD, a).unwrap();
                frame.set(HEAD, a, d + 0.4);
                frame.set_quality(HEAD, a, 0.4);
            })
        };
        let (plain, weighted) = (error(0.0), error(2.0));
        assert!(
            weighted < 0.5 * plain,
            "weighted {weighted} m vs plain {plain} m"
        );
    }

    /// The head's site in the `feet` and the `quadruped` layouts.
    const HEAD: usize = 1;

    /// The head's mean distance from its true place over `frames` of the walk after the first `from`, each
    /// frame changed by `edit` before the tracker sees it.
    fn mean_head_error(
        settings: TrackerSettings,
        frames: usize,
        from: usize,
        edit: impl FnMut(&mut PwdFrame),
    ) -> f64 {
        mean_site_error(
            SensorLayout::feet(),
            walking_frames(frames),
            settings,
            from,
            edit,
        )
    }

    /// The same for any layout's head (its second site) over `frames`.
    fn mean_site_error(
        layout: SensorLayout,
        frames: Vec<(PwdFrame, Vec<DVec3>)>,
        settings: TrackerSettings,
        from: usize,
        mut edit: impl FnMut(&mut PwdFrame),
    ) -> f64 {
        let j = layout.site_joints()[HEAD];
        let mut t = SiteTracker::new(layout, Anchors::square(3.0), settings).unwrap();
        let (mut sum, mut n) = (0.0, 0);
        for (f, (mut frame, truth)) in frames.into_iter().enumerate() {
            edit(&mut frame);
            if let Ok(pose) = t.step(0, &frame)
                && f >= from
            {
                sum += (pose.joints[j] - truth[HEAD]).length();
                n += 1;
            }
        }
        sum / n as f64
    }

    #[test]
    fn frames_without_ranges_between_ranged_ones_do_not_keep_sites_from_being_placed() {
        // Every second and third frame empty, as when an update brings several frames' samples at once.
        let mut t = tracker(TrackerMode::Live);
        let frames = walking_frames(60);
        let mut posed = 0;
        for (f, (frame, truth)) in frames.iter().enumerate() {
            let mut frame = frame.clone();
            if f % 3 != 0 {
                frame.mask.iter_mut().for_each(|m| *m = false);
            }
            if let Ok(pose) = t.step(0, &frame)
                && f % 3 == 0
                && f >= 30
            {
                assert!(max_error(&pose, truth) < 0.05, "frame {f}");
                posed += 1;
            }
        }
        assert_eq!(
            posed, 10,
            "every ranged frame after the first second has a pose"
        );
    }

    #[test]
    fn exact_ranges_are_followed_to_the_millimetre_live_and_fixed_lag() {
        for mode in [TrackerMode::Live, TrackerMode::FixedLag { delay_s: 0.2 }] {
            let mut t = tracker(mode);
            let frames = walking_frames(90);
            let mut shown = 0;
            for (f, (frame, _)) in frames.iter().enumerate() {
                match t.step(0, frame) {
                    Ok(pose) => {
                        shown += 1;
                        let g = (pose.t * 30.0).round() as usize;
                        assert!(g <= f);
                        if f >= 30 {
                            assert!(max_error(&pose, &frames[g].1) < 0.005, "{mode:?} frame {f}");
                            assert!(pose.valid.iter().filter(|v| **v).count() == 6);
                            // The feet's height is what floor anchors see worst: their σ stays largest.
                            assert!(pose.confidence > 0.4, "{}", pose.confidence);
                        }
                    }
                    Err(SolveError::Delayed { .. }) => assert!(mode != TrackerMode::Live && f < 9),
                    // The first pose waits for three agreeing placements of every site.
                    Err(SolveError::NotEnoughData { .. }) => {
                        assert!(f < CONFIRM_FRAMES - 1, "frame {f}");
                        shown += 1;
                    }
                    Err(e) => panic!("{e}"),
                }
            }
            shown += t.flush(0).len();
            assert_eq!(shown, frames.len(), "{mode:?}: one pose per frame");
            assert_eq!(
                t.stats(0),
                TrackerStats::default(),
                "flush forgets the subject"
            );
        }
    }

    #[test]
    fn the_newest_estimates_are_the_frame_just_stepped_live_and_fixed_lag() {
        let frames = walking_frames(60);
        let mut live = tracker(TrackerMode::Live);
        let mut lag = tracker(TrackerMode::FixedLag { delay_s: 0.2 });
        assert!(live.newest_estimates(0).is_none(), "no frame yet");
        for (f, (frame, truth)) in frames.iter().enumerate() {
            let _ = live.step(0, frame);
            let shown = lag.step(0, frame);
            if f < 30 {
                continue;
            }
            // Live, the newest estimates are the ones shown.
            let newest = live.newest_estimates(0).expect("stepped");
            assert_eq!(live.estimates(0).unwrap(), newest.as_slice());
            // Fixed-lag, they are this frame's (within millimetres of its truth under exact ranges),
            // while the pose shown is 0.2 s older.
            for (e, site) in lag.newest_estimates(0).expect("stepped").iter().zip(truth) {
                assert!((e.position - *site).length() < 0.005, "frame {f}");
            }
            let shown_t = shown.expect("a pose after the delay").t;
            assert!(
                (frame.t - shown_t - 0.2).abs() < 0.04,
                "frame {f}: shown {shown_t}"
            );
        }
    }

    #[test]
    fn each_estimate_says_what_share_of_its_ranges_was_clear() {
        // Every link of the head (site 1) reported weak: the head's share is 0; every other site has one
        // weak link (to the head) of its eight (five sites, three anchors).
        // Each site bobs a little on its own, so no site–site range repeats (a held value is not used).
        let mut t = tracker(TrackerMode::Live);
        let anchors = Anchors::square(3.0);
        for f in 0..40 {
            let time = f as f64 / 30.0;
            let sites: Vec<DVec3> = body_sites()
                .into_iter()
                .enumerate()
                .map(|(k, p)| p + DVec3::new(time - 1.0, 0.02 * (3.0 * time + k as f64).sin(), 0.0))
                .collect();
            let mut frame = PwdFrame::from_positions(time, &sites, &anchors);
            let n = frame.nodes();
            frame.quality = vec![1.0; n * n];
            for j in 0..n {
                frame.quality[n + j] = 0.5;
                frame.quality[j * n + 1] = 0.5;
            }
            let _ = t.step(0, &frame);
        }
        let e = t.estimates(0).expect("tracked");
        assert_eq!(e[1].clear_share, 0.0);
        assert!(
            (e[0].clear_share - 7.0 / 8.0).abs() < 1e-9,
            "{}",
            e[0].clear_share
        );
        assert_eq!(e[5].clear_share, 7.0 / 8.0);
        assert_eq!(e[0].as_measurement().unwrap().clear_share, e[0].clear_share);
    }

    #[test]
    fn beats_per_frame_multilateration_on_noisy_walks() {
        let clip = demo(20.0);
        let c = cfg(NoiseModel::paper());
        let mut ml = MultilaterationSolver::new(SensorLayout::feet(), Anchors::square(3.0), 8);
        let base = evaluate_clip(&clip, &mut ml, 0, &c);
        let live = evaluate_clip(&clip, &mut tracker(TrackerMode::Live), 0, &c);
        let lag = evaluate_clip(
            &clip,
            &mut tracker(TrackerMode::FixedLag { delay_s: 0.2 }),
            0,
            &c,
        );
        let (b, l, g) = (base.eee.unwrap(), live.eee.unwrap(), lag.eee.unwrap());
        // Every frame has a pose but the first two, which confirm the sites' first placement.
        assert_eq!(live.frames, clip.frame_count() - (CONFIRM_FRAMES - 1));
        assert_eq!(lag.frames, clip.frame_count() - (CONFIRM_FRAMES - 1));
        // Live: as accurate, far smoother; fixed-lag: clearly more accurate.
        assert!(l <= b * 1.02, "live EEE {l} vs multilateration {b}");
        assert!(
            live.jerk.unwrap() <= base.jerk.unwrap() / 3.0,
            "live jerk {:?} vs {:?}",
            live.jerk,
            base.jerk
        );
        assert!(g <= 0.85 * b, "fixed-lag EEE {g} vs multilateration {b}");
        assert!(lag.gte.unwrap() < base.gte.unwrap());
    }

    #[test]
    fn the_body_in_the_paths_is_taken_from_graded_ranges_and_ungraded_ones_are_left_alone() {
        use crate::solve::{BodyShadow, ShadowUse};
        let clip = demo(20.0);
        let eee = |noise: &str, when: ShadowUse| {
            let settings = TrackerSettings {
                shadow: BodyShadow {
                    when,
                    ..BodyShadow::default()
                },
                ..TrackerSettings::default()
            };
            let mut t =
                SiteTracker::new(SensorLayout::feet(), Anchors::square(3.0), settings).unwrap();
            let report = evaluate_clip(&clip, &mut t, 0, &cfg(NoiseModel::parse(noise).unwrap()));
            report.eee.unwrap()
        };
        // The realistic model's radios report link quality, and its paths through the body read long.
        let (auto, off) = (
            eee("realistic", ShadowUse::WhereQualityReported),
            eee("realistic", ShadowUse::Off),
        );
        assert!(
            auto < 0.9 * off,
            "realistic: {auto} with the shadow, {off} without"
        );
        // The paper's radios report none, and their errors are unbiased: left alone unless forced.
        let (auto, off, on) = (
            eee("paper", ShadowUse::WhereQualityReported),
            eee("paper", ShadowUse::Off),
            eee("paper", ShadowUse::On),
        );
        assert_eq!(auto, off);
        assert!(on > off, "paper: {on} forced on, {off} off");
    }

    #[test]
    fn a_lifted_fourth_anchor_improves_every_site() {
        let clip = demo(20.0);
        let lifted = Anchors::square(3.0)
            .with_extra("anchor_up", DVec3::new(3.0, 2.5, 3.0))
            .unwrap();
        let run = |anchors: &Anchors| {
            let c = EvalConfig {
                anchors: anchors.clone(),
                ..cfg(NoiseModel::paper())
            };
            let mut t = SiteTracker::new(
                SensorLayout::feet(),
                anchors.clone(),
                TrackerSettings::default(),
            )
            .unwrap();
            evaluate_clip(&clip, &mut t, 0, &c)
        };
        let (three, four) = (run(&Anchors::square(3.0)), run(&lifted));
        assert_eq!(three.frames, four.frames);
        // The extra anchor adds six ranges a frame, and its height is what floor anchors lack.
        assert!(
            four.eee.unwrap() < 0.95 * three.eee.unwrap(),
            "EEE {:?} with the lifted anchor vs {:?}",
            four.eee,
            three.eee
        );
        assert!(four.gte.unwrap() < three.gte.unwrap());
    }

    #[test]
    fn surprising_motion_raises_the_process_noise_and_steady_motion_does_not() {
        let anchors = Anchors::square(3.0);
        // Every site swings ±15 cm sideways at 1.5 Hz (13 m/s² peaks, a dancer's hips), ranges exact.
        let swing = exact_frames(150, |t| {
            body_moved(DVec3::new(
                0.15 * (std::f64::consts::TAU * 1.5 * t).sin(),
                0.0,
                0.0,
            ))
        });
        let mean_error = |settings: TrackerSettings, frames: &[(PwdFrame, Vec<DVec3>)]| {
            let mut t = SiteTracker::new(SensorLayout::feet(), anchors.clone(), settings).unwrap();
            let (mut sum, mut n) = (0.0, 0);
            for (f, (frame, sites)) in frames.iter().enumerate() {
                if let Ok(pose) = t.step(0, frame)
                    && f >= 60
                {
                    sum += max_error(&pose, sites);
                    n += 1;
                }
            }
            let agility: Vec<f64> = t.subjects[&0]
                .sites
                .iter()
                .map(|f| f.unwrap().agility(&t.settings))
                .collect();
            (sum / n as f64, agility)
        };
        let fixed = TrackerSettings {
            adapt_max: 1.0,
            ..TrackerSettings::default()
        };
        let (stiff, ones) = mean_error(fixed, &swing);
        let (adaptive, agility) = mean_error(TrackerSettings::default(), &swing);
        // Measured: agility 1.11–1.77 per site, mean worst-site error 9.6 cm against 11.9 cm.
        assert!(ones.iter().all(|&a| a == 1.0), "{ones:?}");
        assert!(agility.iter().all(|&a| a > 1.05), "{agility:?}");
        assert!(
            adaptive < 0.85 * stiff,
            "adaptive {adaptive} m vs fixed {stiff} m"
        );
        // A steady walk surprises nothing: the process noise stays as configured.
        let (walk, agility) = mean_error(TrackerSettings::default(), &walking_frames(150));
        assert!(walk < 0.002, "{walk}");
        assert!(agility.iter().all(|&a| a == 1.0), "{agility:?}");
    }

    #[test]
    fn impossible_and_contradicting_ranges_are_rejected_counted_and_forgotten() {
        let frames = walking_frames(60);
        let mut clean = tracker(TrackerMode::Live);
        let reference: Vec<Option<Pose>> =
            frames.iter().map(|(f, _)| clean.step(0, f).ok()).collect();
        let mut t = tracker(TrackerMode::Live);
        for (k, (frame, sites)) in frames.iter().enumerate() {
            let mut frame = frame.clone();
            match k {
                // Values no radio reports: thousands of kilometres, negative, not a number.
                20 => frame.set(0, 1, 4_294_967.0),
                21 => frame.set(2, 6, -1.0),
                22 => frame.set(3, 7, f64::NAN),
                _ => {}
            }
            // One range that contradicts the rest by two metres.
            if k == 40 {
                frame.set(0, 6, frame.get(0, 6).unwrap() + 2.0);
            }
            let Ok(pose) = t.step(0, &frame) else {
                assert!(k < CONFIRM_FRAMES - 1 && reference[k].is_none());
                continue;
            };
            if k < 10 {
                continue; // settling after the first placement
            } else if k < 40 {
                // Implausible values never reach the filter: bit for bit the clean run (but for the
                // frames' held-value memory, which a rejected value does not disturb).
                assert!(max_error(&pose, sites) < 0.01, "frame {k}");
                assert!(
                    (pose.joints[0] - reference[k].as_ref().unwrap().joints[0]).length() < 0.01,
                    "frame {k}"
                );
            } else {
                assert!(
                    max_error(&pose, sites) < 0.02,
                    "frame {k}: {}",
                    max_error(&pose, sites)
                );
            }
        }
        let stats = t.stats(0);
        assert_eq!(stats.rejected_implausible, 3, "{stats:?}");
        assert_eq!(stats.rejected_outliers, 1, "{stats:?}");
        assert_eq!(stats.reinitialisations, 0);
    }

    #[test]
    fn a_site_no_range_reaches_coasts_then_is_lost_then_found_again() {
        let frames = walking_frames(90);
        let mut t = tracker(TrackerMode::Live);
        let l_wrist = 2; // site index in the `feet` layout
        let joint = SensorLayout::feet().site_joints()[l_wrist];
        let mut confidences = Vec::new();
        for (k, (frame, sites)) in frames.iter().enumerate() {
            let mut frame = frame.clone();
            let dark = (30..60).contains(&k);
            if dark {
                for other in 0..frame.nodes() {
                    if other != l_wrist {
                        frame.clear(l_wrist, other);
                    }
                }
            }
            let Ok(pose) = t.step(0, &frame) else {
                assert!(k < CONFIRM_FRAMES - 1);
                continue;
            };
            let status = t.estimates(0).unwrap()[l_wrist].status;
            if dark {
                confidences.push(t.estimates(0).unwrap()[l_wrist].confidence());
                let lost = k as f64 / 30.0 - 29.0 / 30.0 > 0.5 + 1e-9;
                assert_eq!(status == SiteStatus::Lost, lost, "frame {k}: {status:?}");
                assert_eq!(pose.valid[joint], !lost, "frame {k}");
                if !lost {
                    assert_eq!(status, SiteStatus::Coasting);
                }
            } else if k >= 60 + CONFIRM_FRAMES - 1 {
                // Placed afresh once three frames that range it again agree.
                assert_eq!(status, SiteStatus::Tracking);
                assert!(max_error(&pose, sites) < 0.01, "frame {k}");
            }
        }
        assert!(
            confidences.windows(2).all(|w| w[1] <= w[0]),
            "{confidences:?}"
        );
        assert_eq!(*confidences.last().unwrap(), 0.0);
        assert_eq!(t.stats(0).sites_lost, 1);
    }

    #[test]
    fn held_values_are_not_measurements_twice() {
        let frames = walking_frames(4);
        let mut t = tracker(TrackerMode::Live);
        for (f, _) in &frames[..3] {
            let _ = t.step(0, f);
        }
        let mut again = frames[2].0.clone();
        again.t = frames[3].0.t;
        let before = t.stats(0).held_repeats;
        t.step(0, &again).unwrap();
        // Every site–site and site–anchor pair of the last frame repeats the one before.
        assert_eq!(t.stats(0).held_repeats - before, 15 + 18);
        assert_eq!(t.estimates(0).unwrap()[0].status, SiteStatus::Coasting);
    }

    /// A body standing still for `count` frames, every range with σ 5 cm.
    fn standing_frames(count: usize, seed: u64) -> Vec<(PwdFrame, Vec<DVec3>)> {
        standing_still(body_sites(), count, seed, 0.05)
    }

    /// `sites` standing still for `count` frames, every range with σ `sigma` (metres).
    fn standing_still(
        sites: Vec<DVec3>,
        count: usize,
        seed: u64,
        sigma: f64,
    ) -> Vec<(PwdFrame, Vec<DVec3>)> {
        let anchors = Anchors::square(3.0);
        let mut rng = crate::sim::rng::Rng::stream(seed, 0);
        (0..count)
            .map(|f| {
                let mut frame = PwdFrame::from_positions(f as f64 / 30.0, &sites, &anchors);
                let n = frame.sites + frame.anchors;
                for i in 0..frame.sites {
                    for j in i + 1..n {
                        let d = (frame.distances[i * n + j] + sigma * rng.normal()).max(0.01);
                        frame.distances[i * n + j] = d;
                        frame.distances[j * n + i] = d;
                    }
                }
                (frame, sites.clone())
            })
            .collect()
    }

    #[test]
    fn a_planted_paw_stands_on_the_floor_and_one_on_a_ledge_keeps_its_height() {
        // A dog-sized body (withers 42 cm high) whose paws floor anchors barely see in height; ranges
        // with UWB's σ of 10 cm.
        let dog = |front_y: f64| {
            vec![
                DVec3::new(1.5, 0.42, 1.5),
                DVec3::new(1.5, 0.5, 1.85),
                DVec3::new(1.4, front_y, 1.75),
                DVec3::new(1.6, front_y, 1.75),
                DVec3::new(1.4, 0.04, 1.2),
                DVec3::new(1.6, 0.04, 1.2),
            ]
        };
        let paws = [2, 3, 4, 5];
        let stance = StanceSettings::for_height(0.42);
        // Mean signed height error of the front and of the rear paws over the last 5 s.
        let run = |stance: StanceSettings, front_y: f64, seed: u64| {
            let mut t = tracker(TrackerMode::Live).with_feet(&paws, stance).unwrap();
            let (mut front, mut rear, mut n) = (0.0, 0.0, 0);
            for (f, (frame, truth)) in standing_still(dog(front_y), 240, seed, 0.1)
                .iter()
                .enumerate()
            {
                let Ok(pose) = t.step(0, frame) else { continue };
                if f >= 90 {
                    let dy =
                        |k: usize| pose.joints[SensorLayout::feet().sites[k].joint].y - truth[k].y;
                    front += (dy(2) + dy(3)) / 2.0;
                    rear += (dy(4) + dy(5)) / 2.0;
                    n += 1;
                }
            }
            (front / n as f64, rear / n as f64)
        };
        let off = StanceSettings {
            planted_height_sigma_m: 0.0,
            ..stance
        };
        let (mut lifted_off, mut lifted_on) = (0.0, 0.0);
        for seed in 0..4 {
            lifted_off += run(off, 0.04, seed).1 / 4.0;
            lifted_on += run(stance, 0.04, seed).1 / 4.0;
        }
        // Range noise near the floor only ever lifts a site; on the floor the paws come back down.
        assert!(
            lifted_off > 0.03,
            "without the floor the rear paws hover {lifted_off} m"
        );
        assert!(
            lifted_on.abs() < 0.5 * lifted_off,
            "planted on the floor {lifted_on} m vs {lifted_off} m without"
        );
        // Front paws planted on a ledge twice the withers' height are left to their ranges (the gate); a
        // lower step is taken for the floor (the level ground `planted_height_m` assumes).
        let (on_ledge, _) = run(stance, 0.84, 1);
        assert!(
            on_ledge.abs() < 0.03,
            "front paws on a ledge off by {on_ledge} m"
        );
        let (on_step, _) = run(stance, 0.3, 1);
        assert!(
            on_step < -0.1,
            "a 30 cm step is pulled towards the floor: {on_step} m"
        );
    }

    #[test]
    fn a_persons_foot_that_slides_slower_than_a_step_is_followed_and_an_animals_is_held_back() {
        // Exact ranges; the body stands 2 s, then its left foot slides along +X at 0.4 m/s (a pivot or a
        // shuffle: below every lift speed) for 2 s.
        let frames = exact_frames(120, |t| {
            let mut sites = body_sites();
            sites[4].x += 0.4 * (t - 2.0).max(0.0);
            sites
        });
        // The left foot's mean error over the slide's second half.
        let run = |stance: StanceSettings| {
            let mut t = tracker(TrackerMode::Live)
                .with_feet(&[4, 5], stance)
                .unwrap();
            let (mut err, mut n) = (0.0, 0);
            for (f, (frame, truth)) in frames.iter().enumerate() {
                let Ok(pose) = t.step(0, frame) else { continue };
                if f >= 90 {
                    err += (pose.joints[SensorLayout::feet().sites[4].joint] - truth[4]).length();
                    n += 1;
                }
            }
            err / n as f64
        };
        let person = run(StanceSettings::for_person(0.9));
        let held = run(StanceSettings {
            slide_m: 0.0,
            ..StanceSettings::for_person(0.9)
        });
        let animal = run(StanceSettings::for_height(0.9));
        // Released each time it has slid 0.135 m, then planted again: it trails by about that much
        // (measured 0.14 m, against 0.19 without the slide test and 0.36 with an animal's settings).
        assert!(
            person < 0.16 && person < 0.8 * held && person < 0.5 * animal,
            "sliding foot off by {person} m with the slide test, {held} without, {animal} with an animal's settings"
        );
    }

    #[test]
    fn a_standing_foot_is_planted_and_held_still_and_a_walking_one_is_not() {
        let feet = [4, 5];
        let with_stance = || {
            tracker(TrackerMode::Live)
                .with_feet(&feet, StanceSettings::for_height(0.9))
                .unwrap()
        };
        let frames = standing_frames(240, 3);
        // Mean foot error and frame-to-frame foot motion over the last 5 s.
        let run = |mut t: SiteTracker| {
            let (mut err, mut motion, mut n, mut planted) = (0.0, 0.0, 0, 0);
            let mut last: Option<Pose> = None;
            for (f, (frame, truth)) in frames.iter().enumerate() {
                let Ok(pose) = t.step(0, frame) else { continue };
                if f >= 90 {
                    for &k in &feet {
                        let j = SensorLayout::feet().sites[k].joint;
                        err += (pose.joints[j] - truth[k]).length();
                        if let Some(prev) = &last {
                            motion += (pose.joints[j] - prev.joints[j]).length();
                        }
                        planted += usize::from(
                            pose.stance
                                .get(k)
                                .copied()
                                .flatten()
                                .is_some_and(|s| s.planted),
                        );
                        n += 1;
                    }
                }
                last = Some(pose);
            }
            (err / n as f64, motion / n as f64, planted as f64 / n as f64)
        };
        let (err_off, motion_off, planted_off) = run(tracker(TrackerMode::Live));
        let (err_on, motion_on, planted_on) = run(with_stance());
        assert_eq!(planted_off, 0.0, "no feet declared: no stance");
        assert!(planted_on > 0.95, "standing feet planted {planted_on}");
        assert!(
            err_on < 0.7 * err_off,
            "foot error {err_on} with stance vs {err_off}"
        );
        assert!(
            motion_on < 0.3 * motion_off,
            "foot jitter {motion_on} with stance vs {motion_off}"
        );

        // Feet gliding at 2.5 m/s (a swing's speed) never plant, and exact ranges are still followed to the
        // millimetre.
        let gliding = exact_frames(90, |t| body_moved(DVec3::new(2.5 * t - 3.0, 0.0, 0.0)));
        let mut t = with_stance();
        for (f, (frame, truth)) in gliding.iter().enumerate() {
            let Ok(pose) = t.step(0, frame) else { continue };
            if f >= 30 {
                assert!(max_error(&pose, truth) < 0.005, "frame {f}");
                assert!(
                    feet.iter()
                        .all(|&k| pose.stance[k].is_some_and(|s| !s.planted))
                );
                assert!(pose.stance[0].is_none(), "the pelvis is no foot");
            }
        }
        assert!(
            tracker(TrackerMode::Live)
                .with_feet(&[0], StanceSettings::for_height(0.9))
                .is_err()
        );
        assert!(
            tracker(TrackerMode::Live)
                .with_feet(&[9], StanceSettings::for_height(0.9))
                .is_err()
        );
        assert!(
            tracker(TrackerMode::Live)
                .with_feet(&[4, 4], StanceSettings::for_height(0.9))
                .is_err()
        );
    }

    #[test]
    fn settings_and_modes_are_checked() {
        assert_eq!(TrackerMode::parse("live").unwrap(), TrackerMode::Live);
        assert_eq!(
            TrackerMode::parse("fixed-lag:0.3").unwrap(),
            TrackerMode::FixedLag { delay_s: 0.3 }
        );
        assert!(
            TrackerMode::parse("fixed-lag:-1")
                .unwrap_err()
                .to_string()
                .contains("between")
        );
        assert!(TrackerMode::parse("smooth").is_err());
        let s = TrackerSettings::default()
            .with_overrides("gate=8, site_accel=20, torso_sigma=0, quality_sigma=1")
            .unwrap();
        assert_eq!((s.gate, s.site_accel_m_s2), (8.0, 20.0));
        assert_eq!((s.torso_sigma_m, s.quality_sigma_m), (0.0, 1.0));
        let s = TrackerSettings::default()
            .with_overrides("shadow=off, shadow_excess=0.05, shadow_leg=0.1")
            .unwrap();
        assert_eq!(s.shadow.when, crate::solve::ShadowUse::Off);
        assert_eq!((s.shadow.excess_m, s.shadow.leg_radius_m), (0.05, 0.1));
        // Overrides apply to the settings they are given, not to the defaults.
        let f = TrackerSettings::for_fusion()
            .with_overrides("gate=8")
            .unwrap();
        assert_eq!(
            (f.gate, f.root_accel_m_s2),
            (8.0, TrackerSettings::for_fusion().root_accel_m_s2)
        );
        for (bad, says) in [
            ("gate=1", "huber"),
            ("speed=1", "unknown"),
            ("huber", "KEY=VALUE"),
            ("root_accel=nan", "root_accel"),
            ("torso_sigma=-0.1", "torso_sigma_m"),
            ("shadow=maybe", "expected off, auto or on"),
            ("shadow_per_m=-1", "shadow.excess_per_m"),
            ("quality_sigma=-1", "quality_sigma_m"),
        ] {
            let err = TrackerSettings::default().with_overrides(bad).unwrap_err();
            assert!(err.to_string().contains(says), "{bad}: {err}");
        }
        let layout = SensorLayout::feet();
        let mut t =
            SiteTracker::new(layout, Anchors::square(3.0), TrackerSettings::default()).unwrap();
        let wrong = PwdFrame::new(0.0, 4, &Anchors::square(3.0));
        assert!(matches!(
            t.step(0, &wrong),
            Err(SolveError::WrongShape { .. })
        ));
        let empty = PwdFrame::new(0.0, 6, &Anchors::square(3.0));
        assert!(matches!(
            t.step(0, &empty),
            Err(SolveError::NotEnoughData { .. })
        ));
    }
}
