//! Gait cycles: strikes, phase, cycle averaging, and the gait pattern.
//!
//! A *strike* is the frame a foot plants. One cycle runs from a strike of the reference foot to its next
//! strike; a frame's phase is its position in the cycle (0 to 1), warped piecewise linearly so that the
//! reference foot lifts at the same phase in every cycle (its mean duty factor): a cycle whose stance is
//! longer than the others is not compared bin by bin with their swing. Only a steady run of one gait is
//! averaged: cycles whose length is far from the median are rejected, so are cycles in which another foot
//! strikes at a phase far from its usual one (a transition, a stumble), and so are cycles whose shape (after
//! resampling to a fixed number of phase bins) lies far from the others (median + k·MAD of the distance to
//! the per-bin mean). The accepted cycles are averaged bin by bin: positions by their mean, rotations by a
//! sign-aligned quaternion mean.
//!
//! The average then denoises each frame by shrinkage: a channel moves towards the template by
//! σ²ₙ / (V + σ²ₙ/K), where σ²ₙ is the variance of its measurement noise ([`noise_variance`]), V the variance
//! of its cycles about the template (the motion's own variation plus that noise) and K the number of cycles.
//! Consistent cycles under heavy noise are pulled far; noise-free positions, whose σ²ₙ is zero, are left as
//! they are. A channel not measured takes the template's value.
//!
//! The pattern — which feet move together — comes from each foot's mean strike phase relative to the
//! reference foot (circular means).

use crate::linalg::slerp_short;
use glam::{DQuat, DVec3};
use std::f64::consts::TAU;

/// Settings of the cycle analysis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaitParams {
    /// Phase bins of the averaged cycle.
    pub bins: usize,
    /// The foot whose strikes delimit cycles (index into [`super::FEET`]).
    pub reference_foot: usize,
    /// Cycles shorter or longer than the median by more than this fraction are rejected.
    pub duration_tolerance: f64,
    /// Cycles whose distance to the mean shape exceeds median + `outlier_k` · MAD are rejected.
    pub outlier_k: f64,
    /// Fewer accepted cycles than this give no template.
    pub min_cycles: usize,
    /// A cycle in which another foot strikes farther than this (in phase) from its mean strike phase is
    /// not part of the steady run and is rejected.
    pub phase_tolerance: f64,
}

impl Default for GaitParams {
    fn default() -> Self {
        Self {
            bins: 32,
            reference_foot: 0,
            duration_tolerance: 0.4,
            outlier_k: 3.0,
            min_cycles: 3,
            phase_tolerance: 0.25,
        }
    }
}

/// One cycle of the reference foot: frames `start..end` (`end` is the next strike).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cycle {
    /// First frame (a strike).
    pub start: usize,
    /// One past the last frame (the next strike).
    pub end: usize,
    /// The reference foot's lift-off within the cycle (`None` when it stands throughout).
    pub lift: Option<usize>,
    /// Kept for the average.
    pub accepted: bool,
}

impl Cycle {
    /// The phase (0 to 1) of frame `f` of this cycle, with the lift-off at phase `duty` when both are known.
    fn phase_of(&self, f: f64, duty: Option<f64>) -> f64 {
        let (start, end) = (self.start as f64, self.end as f64);
        match (self.lift, duty) {
            (Some(l), Some(d)) => {
                let l = l as f64;
                if f < l {
                    d * (f - start) / (l - start)
                } else {
                    d + (1.0 - d) * (f - l) / (end - l)
                }
            }
            _ => (f - start) / (end - start),
        }
    }

    /// The (fractional) frame at `phase`, the inverse of [`Cycle::phase_of`].
    fn frame_at(&self, phase: f64, duty: Option<f64>) -> f64 {
        let (start, end) = (self.start as f64, self.end as f64);
        match (self.lift, duty) {
            (Some(l), Some(d)) => {
                let l = l as f64;
                if phase < d {
                    start + phase / d * (l - start)
                } else {
                    l + (phase - d) / (1.0 - d) * (end - l)
                }
            }
            _ => start + phase * (end - start),
        }
    }
}

/// Which feet move together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GaitPattern {
    /// Every foot strikes at a different time (walk).
    FourBeat,
    /// Diagonal pairs together.
    Trot,
    /// Lateral pairs together.
    Pace,
    /// Front pair and rear pair together.
    Bound,
    /// All four together.
    Pronk,
    /// Some feet together, in no pattern above (canter, gallop, transitions).
    Irregular,
    /// Not enough strikes to tell.
    Unknown,
}

impl GaitPattern {
    /// A short description naming the feet that move together.
    pub fn describe(self) -> &'static str {
        match self {
            Self::FourBeat => "four-beat (walk): each foot on its own",
            Self::Trot => "trot: front left + rear right, front right + rear left",
            Self::Pace => "pace: front left + rear left, front right + rear right",
            Self::Bound => "bound: front pair, rear pair",
            Self::Pronk => "pronk: all four together",
            Self::Irregular => "irregular: some feet together, no symmetric pattern",
            Self::Unknown => "unknown: too few strikes",
        }
    }
}

/// Strikes, cycles and the pattern of a run of contacts.
#[derive(Clone, Debug, PartialEq)]
pub struct GaitAnalysis {
    /// Strike frames of each foot.
    pub strikes: [Vec<usize>; 4],
    /// Cycles of the reference foot.
    pub cycles: Vec<Cycle>,
    /// Mean strike phase of each foot relative to the reference foot (0 for it; `None` without strikes).
    pub offsets: [Option<f64>; 4],
    /// The pattern the offsets show.
    pub pattern: GaitPattern,
    /// Median cycle length, seconds.
    pub period_s: Option<f64>,
    /// The reference foot's mean duty factor (stance share of a cycle) over the accepted cycles: the phase
    /// it lifts at once cycles are warped.
    pub duty: Option<f64>,
    params: GaitParams,
}

/// One cycle's channels at one phase bin: positions and rotations.
type BinSample = (Vec<DVec3>, Vec<DQuat>);

fn circ_dist(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(1.0);
    d.min(1.0 - d)
}

impl GaitAnalysis {
    /// Analyses per-frame contacts (four feet in [`super::FEET`] order) at `fps`.
    pub fn new(contacts: &[[bool; 4]], fps: f64, params: GaitParams) -> Self {
        let mut strikes: [Vec<usize>; 4] = Default::default();
        for f in 1..contacts.len() {
            for k in 0..4 {
                if contacts[f][k] && !contacts[f - 1][k] {
                    strikes[k].push(f);
                }
            }
        }
        let r = params.reference_foot.min(3);
        let mut cycles: Vec<Cycle> = strikes[r]
            .windows(2)
            .map(|w| Cycle {
                start: w[0],
                end: w[1],
                lift: (w[0] + 1..w[1]).find(|&f| !contacts[f][r]),
                accepted: true,
            })
            .collect();
        let mut lens: Vec<usize> = cycles.iter().map(|c| c.end - c.start).collect();
        lens.sort();
        let median = lens.get(lens.len() / 2).copied();
        if let Some(m) = median {
            for c in &mut cycles {
                let l = (c.end - c.start) as f64;
                c.accepted = (l - m as f64).abs() <= params.duration_tolerance * m as f64;
            }
        }
        let offsets = Self::mean_offsets(&strikes, &cycles);
        // The steady run: every other foot strikes in the cycle near its mean phase (a flicker of the
        // contacts may add strikes; the one nearest its phase counts).
        for c in cycles.iter_mut().filter(|c| c.accepted) {
            for (k, mean) in offsets.iter().enumerate().filter(|&(k, _)| k != r) {
                let Some(mean) = mean else { continue };
                let nearest = strikes[k]
                    .iter()
                    .filter(|&&t| t >= c.start && t < c.end)
                    .map(|&t| circ_dist((t - c.start) as f64 / (c.end - c.start) as f64, *mean))
                    .fold(f64::INFINITY, f64::min);
                c.accepted &= nearest <= params.phase_tolerance;
            }
        }
        // The pattern describes the whole run (every cycle of a plausible length), not the steady part.
        let pattern = Self::classify(&offsets);
        let duties: Vec<f64> = cycles
            .iter()
            .filter(|c| c.accepted)
            .filter_map(|c| {
                c.lift
                    .map(|l| (l - c.start) as f64 / (c.end - c.start) as f64)
            })
            .collect();
        let duty = (!duties.is_empty()).then(|| duties.iter().sum::<f64>() / duties.len() as f64);
        Self {
            strikes,
            cycles,
            offsets,
            pattern,
            period_s: median.map(|m| m as f64 / fps),
            duty,
            params,
        }
    }

    /// Each foot's circular mean strike phase within the accepted cycles (unwarped).
    fn mean_offsets(strikes: &[Vec<usize>; 4], cycles: &[Cycle]) -> [Option<f64>; 4] {
        let mut offsets = [None; 4];
        for (k, off) in offsets.iter_mut().enumerate() {
            let (mut s, mut c, mut n) = (0.0, 0.0, 0);
            for cy in cycles.iter().filter(|c| c.accepted) {
                for &t in strikes[k].iter().filter(|&&t| t >= cy.start && t < cy.end) {
                    let ph = (t - cy.start) as f64 / (cy.end - cy.start) as f64;
                    s += (TAU * ph).sin();
                    c += (TAU * ph).cos();
                    n += 1;
                }
            }
            if n > 0 {
                *off = Some((s.atan2(c) / TAU).rem_euclid(1.0));
            }
        }
        offsets
    }

    fn classify(offsets: &[Option<f64>; 4]) -> GaitPattern {
        let Some(o) = offsets.iter().copied().collect::<Option<Vec<f64>>>() else {
            return GaitPattern::Unknown;
        };
        let together = |a: usize, b: usize| circ_dist(o[a], o[b]) < 0.125;
        let (fl, fr, rl, rr) = (0, 1, 2, 3);
        if together(fl, fr) && together(rl, rr) && together(fl, rl) {
            GaitPattern::Pronk
        } else if together(fl, rr) && together(fr, rl) && !together(fl, fr) {
            GaitPattern::Trot
        } else if together(fl, rl) && together(fr, rr) && !together(fl, fr) {
            GaitPattern::Pace
        } else if together(fl, fr) && together(rl, rr) {
            GaitPattern::Bound
        } else if (0..4).all(|a| (a + 1..4).all(|b| !together(a, b))) {
            GaitPattern::FourBeat
        } else {
            GaitPattern::Irregular
        }
    }

    /// The (warped) phase of frame `f` (0 to 1) when it lies in an accepted cycle.
    pub fn phase(&self, f: usize) -> Option<f64> {
        self.cycles
            .iter()
            .find(|c| c.accepted && f >= c.start && f < c.end)
            .map(|c| c.phase_of(f as f64, self.duty))
    }

    /// Accepted cycles.
    pub fn accepted(&self) -> usize {
        self.cycles.iter().filter(|c| c.accepted).count()
    }

    /// Averages the accepted cycles of per-frame `positions` (channels per frame, in a body frame) and
    /// `rotations` (per frame; may be empty). Rejects shape outliers first (and marks them). `None` when
    /// fewer than `min_cycles` cycles remain.
    pub fn average(
        &mut self,
        positions: &[Vec<DVec3>],
        rotations: &[Vec<DQuat>],
    ) -> Option<GaitTemplate> {
        let bins = self.params.bins.max(2);
        let duty = self.duty;
        let sample = |c: &Cycle, b: usize| -> (Vec<DVec3>, Vec<DQuat>) {
            let x = c.frame_at((b as f64 + 0.5) / bins as f64, duty);
            let i = (x.floor() as usize).min(c.end - 1);
            let j = (i + 1).min(positions.len() - 1);
            let a = x - i as f64;
            let p = positions[i]
                .iter()
                .zip(&positions[j])
                .map(|(p, q)| p.lerp(*q, a))
                .collect();
            let r = if rotations.is_empty() {
                Vec::new()
            } else {
                rotations[i]
                    .iter()
                    .zip(&rotations[j])
                    .map(|(p, q)| slerp_short(*p, *q, a))
                    .collect()
            };
            (p, r)
        };
        let resampled: Vec<(usize, Vec<BinSample>)> = self
            .cycles
            .iter()
            .enumerate()
            .filter(|(_, c)| c.accepted && c.end <= positions.len())
            .map(|(k, c)| (k, (0..bins).map(|b| sample(c, b)).collect()))
            .collect();
        if resampled.len() < self.params.min_cycles {
            return None;
        }
        let mean_of = |set: &[&Vec<BinSample>]| -> Vec<Vec<DVec3>> {
            (0..bins)
                .map(|b| {
                    let ch = set[0][b].0.len();
                    (0..ch)
                        .map(|c| set.iter().map(|cy| cy[b].0[c]).sum::<DVec3>() / set.len() as f64)
                        .collect()
                })
                .collect()
        };
        let all: Vec<&Vec<_>> = resampled.iter().map(|r| &r.1).collect();
        let mean = mean_of(&all);
        let dist: Vec<f64> = all
            .iter()
            .map(|cy| {
                let mut s = 0.0;
                let mut n = 0;
                for b in 0..bins {
                    for (p, m) in cy[b].0.iter().zip(&mean[b]) {
                        s += (*p - *m).length_squared();
                        n += 1;
                    }
                }
                (s / n.max(1) as f64).sqrt()
            })
            .collect();
        let mut sorted = dist.clone();
        sorted.sort_by(f64::total_cmp);
        let med = sorted[sorted.len() / 2];
        let mut dev: Vec<f64> = dist.iter().map(|d| (d - med).abs()).collect();
        dev.sort_by(f64::total_cmp);
        let mad = 1.4826 * dev[dev.len() / 2];
        let limit = med + self.params.outlier_k * mad.max(1e-6);
        let mut kept = Vec::new();
        for ((k, cy), d) in resampled.iter().zip(&dist) {
            if *d > limit {
                self.cycles[*k].accepted = false;
            } else {
                kept.push(cy);
            }
        }
        if kept.len() < self.params.min_cycles {
            return None;
        }
        let positions = mean_of(&kept);
        // Each channel's variance about the template, over every bin and kept cycle (unbiased).
        let channels = positions.first().map_or(0, Vec::len);
        let spread = (0..channels)
            .map(|c| {
                let mut s = 0.0;
                for cy in &kept {
                    for (b, mean) in positions.iter().enumerate() {
                        s += (cy[b].0[c] - mean[c]).length_squared();
                    }
                }
                s / (bins * (kept.len() - 1).max(1)) as f64
            })
            .collect();
        let rotations = (0..bins)
            .map(|b| {
                let ch = kept[0][b].1.len();
                (0..ch)
                    .map(|c| mean_rotation(kept.iter().map(|cy| cy[b].1[c])))
                    .collect()
            })
            .collect();
        Some(GaitTemplate {
            positions,
            rotations,
            spread,
            cycles: kept.len(),
        })
    }
}

/// The mean of unit quaternions that lie close together: each is flipped into the first one's hemisphere
/// (q and −q are the same rotation), summed, and normalised.
pub fn mean_rotation(qs: impl IntoIterator<Item = DQuat>) -> DQuat {
    let mut it = qs.into_iter();
    let Some(first) = it.next() else {
        return DQuat::IDENTITY;
    };
    let mut sum = glam::DVec4::from(first);
    for q in it {
        let v = glam::DVec4::from(q);
        sum += if v.dot(glam::DVec4::from(first)) < 0.0 {
            -v
        } else {
            v
        };
    }
    DQuat::from_vec4(sum).normalize()
}

/// The two bins around `phase` and the weight of the second (bin `b` is centred on phase `(b + 0.5) / bins`;
/// the cycle wraps around).
fn bin_pair(bins: usize, phase: f64) -> (usize, usize, f64) {
    let x = phase.rem_euclid(1.0) * bins as f64 - 0.5;
    let i = x.floor().rem_euclid(bins as f64) as usize;
    (i, (i + 1) % bins, x - x.floor())
}

/// An averaged gait cycle: per phase bin, the mean of each position and rotation channel.
#[derive(Clone, Debug, PartialEq)]
pub struct GaitTemplate {
    /// `positions[bin][channel]`, in the body frame the cycles were given in.
    pub positions: Vec<Vec<DVec3>>,
    /// `rotations[bin][channel]` (empty channels when none were given).
    pub rotations: Vec<Vec<DQuat>>,
    /// Per position channel, the variance of the averaged cycles about the template (m², summed over the
    /// three axes): the motion's own variation from cycle to cycle plus the measurement noise.
    pub spread: Vec<f64>,
    /// Cycles averaged.
    pub cycles: usize,
}

impl GaitTemplate {
    /// Positions at `phase` (0 to 1), interpolated between bins (the cycle wraps around).
    pub fn positions_at(&self, phase: f64) -> Vec<DVec3> {
        let (i, j, a) = bin_pair(self.positions.len(), phase);
        self.positions[i]
            .iter()
            .zip(&self.positions[j])
            .map(|(p, q)| p.lerp(*q, a))
            .collect()
    }

    /// Rotations at `phase`, interpolated between bins.
    pub fn rotations_at(&self, phase: f64) -> Vec<DQuat> {
        let (i, j, a) = bin_pair(self.rotations.len(), phase);
        self.rotations[i]
            .iter()
            .zip(&self.rotations[j])
            .map(|(p, q)| slerp_short(*p, *q, a))
            .collect()
    }

    /// How far channel `c` moves towards the template for a noise variance `noise` (m², summed over the
    /// axes, as [`noise_variance`] gives it): σ²ₙ / (V + σ²ₙ/K), at most `cap` (see the module docs).
    pub fn weight(&self, c: usize, noise: f64, cap: f64) -> f64 {
        let v = self.spread.get(c).copied().unwrap_or(0.0);
        let k = self.cycles.max(1) as f64;
        let denominator = v + noise / k;
        if noise <= 0.0 || denominator <= 0.0 {
            return 0.0;
        }
        (noise / denominator).clamp(0.0, cap.clamp(0.0, 1.0))
    }

    /// Denoises one frame's body-frame positions: channel `c` moves [`GaitTemplate::weight`]`(c, noise[c],
    /// cap)` of the way to the template at `phase`; a channel not measured (`valid[c]` false) takes the
    /// template's value.
    pub fn apply(
        &self,
        observed: &[DVec3],
        valid: &[bool],
        phase: f64,
        noise: &[f64],
        cap: f64,
    ) -> Vec<DVec3> {
        self.positions_at(phase)
            .into_iter()
            .zip(observed.iter().zip(valid))
            .enumerate()
            .map(|(c, (t, (o, v)))| {
                if *v {
                    o.lerp(t, self.weight(c, noise.get(c).copied().unwrap_or(0.0), cap))
                } else {
                    t
                }
            })
            .collect()
    }
}

/// Gait averaging while the animal moves: the offline averaging ([`GaitAnalysis::average`], shrinkage by
/// [`GaitTemplate::apply`]) over a sliding window of the latest frames, for a live subject.
///
/// Each frame's sites (withers, head, four feet first; any frame of reference, they are averaged in the
/// body frame [`super::BodyFrame`] makes of them) and contacts go into the window; every `refresh` frames
/// the window's cycles are analysed again and, when a steady run of one gait gives a template, its
/// measurement noise is estimated. A frame is then moved towards the template at its phase — the time since
/// the reference foot's last strike, warped at its lift-off as the template's cycles are — by the
/// template's shrinkage weights, planted feet not at all. Nothing moves while there is no template, when
/// the reference foot has not struck for two periods (a stop, a change of gait: its next analysis decides
/// again), or for noise-free sites, whose estimated noise is zero.
#[derive(Clone, Debug)]
pub struct OnlineGaitAverage {
    fps: f64,
    params: GaitParams,
    cap: f64,
    window: usize,
    refresh: usize,
    frames: std::collections::VecDeque<WindowFrame>,
    since_refresh: usize,
    template: Option<ActiveTemplate>,
    /// The reference foot's last strike and, after it, its lift-off (times, seconds).
    strike: Option<f64>,
    lift: Option<f64>,
    last_weight: f64,
}

impl OnlineGaitAverage {
    /// Averaging over the last `window_s` seconds at `fps`, analysed again every `refresh_s`; `cap` bounds
    /// how far any frame moves towards the template (1 = all the way, 0 = off).
    pub fn new(fps: f64, window_s: f64, refresh_s: f64, params: GaitParams, cap: f64) -> Self {
        Self {
            fps,
            params,
            cap,
            window: ((window_s * fps).round() as usize).max(8),
            refresh: ((refresh_s * fps).round() as usize).max(1),
            frames: std::collections::VecDeque::new(),
            since_refresh: 0,
            template: None,
            strike: None,
            lift: None,
            last_weight: 0.0,
        }
    }

    /// Adds the frame at time `t` and returns its sites after averaging (as given where nothing moves).
    pub fn push(
        &mut self,
        t: f64,
        sites: &[DVec3],
        valid: &[bool],
        contacts: [bool; 4],
    ) -> Vec<DVec3> {
        let reference = self.params.reference_foot.min(3);
        let before = self.frames.back().map(|f| f.contacts[reference]);
        match (before, contacts[reference]) {
            (Some(false), true) => {
                self.strike = Some(t);
                self.lift = None;
            }
            (Some(true), false) if self.strike.is_some() => self.lift = Some(t),
            _ => {}
        }
        self.frames.push_back(WindowFrame {
            sites: sites.to_vec(),
            valid: valid.to_vec(),
            contacts,
        });
        while self.frames.len() > self.window {
            self.frames.pop_front();
        }
        self.since_refresh += 1;
        if self.since_refresh >= self.refresh {
            self.since_refresh = 0;
            self.analyse();
        }
        self.last_weight = 0.0;
        let Some(ActiveTemplate {
            template,
            noise,
            duty,
            period,
        }) = &self.template
        else {
            return sites.to_vec();
        };
        let Some(strike) = self.strike.filter(|s| t - s < 2.0 * period) else {
            return sites.to_vec();
        };
        // The phase as the template's cycles are warped: the lift-off at the mean duty factor.
        let phase = match (duty, self.lift) {
            (Some(d), Some(l)) => d + (t - l) / period,
            _ => (t - strike) / period,
        }
        .clamp(0.0, 0.999);
        let mut noise = noise.clone();
        for (k, planted) in contacts.iter().enumerate() {
            if *planted && let Some(v) = noise.get_mut(2 + k) {
                *v = 0.0; // a standing foot stays where it stands
            }
        }
        let frame = super::BodyFrame::from_sites(sites);
        let body: Vec<DVec3> = sites.iter().map(|p| frame.to_body(*p)).collect();
        let averaged = template.apply(&body, valid, phase, &noise, self.cap);
        let n = noise.len().max(1) as f64;
        self.last_weight = (0..noise.len())
            .map(|c| template.weight(c, noise[c], self.cap))
            .sum::<f64>()
            / n;
        averaged.into_iter().map(|b| frame.to_world(b)).collect()
    }

    /// Changes the cap (0 turns averaging off from the next frame; a template forms again at the next
    /// analysis once it is above 0).
    pub fn set_cap(&mut self, cap: f64) {
        self.cap = cap;
    }

    /// The mean shrinkage weight the last frame was averaged with (0: not averaged).
    pub fn weight(&self) -> f64 {
        self.last_weight
    }

    /// Cycles in the current template (0: none).
    pub fn cycles(&self) -> usize {
        self.template.as_ref().map_or(0, |t| t.template.cycles)
    }

    fn analyse(&mut self) {
        let contacts: Vec<[bool; 4]> = self.frames.iter().map(|f| f.contacts).collect();
        let mut gait = GaitAnalysis::new(&contacts, self.fps, self.params);
        let body: Vec<Vec<DVec3>> = self
            .frames
            .iter()
            .map(|f| {
                let frame = super::BodyFrame::from_sites(&f.sites);
                f.sites.iter().map(|p| frame.to_body(*p)).collect()
            })
            .collect();
        let valid: Vec<Vec<bool>> = self.frames.iter().map(|f| f.valid.clone()).collect();
        self.template = match (gait.average(&body, &[]), gait.period_s) {
            (Some(template), Some(period)) if self.cap > 0.0 => Some(ActiveTemplate {
                template,
                noise: noise_variance(&body, &valid),
                duty: gait.duty,
                period,
            }),
            _ => None,
        };
    }
}

/// One frame in [`OnlineGaitAverage`]'s window.
#[derive(Clone, Debug)]
struct WindowFrame {
    sites: Vec<DVec3>,
    valid: Vec<bool>,
    contacts: [bool; 4],
}

/// The template [`OnlineGaitAverage`] averages towards, with what its window measured.
#[derive(Clone, Debug)]
struct ActiveTemplate {
    template: GaitTemplate,
    /// Per channel, the measurement noise variance ([`noise_variance`]).
    noise: Vec<f64>,
    /// The reference foot's duty factor (the lift-off phase).
    duty: Option<f64>,
    /// The cycle's length, seconds.
    period: f64,
}

/// Per channel of `positions` (frames × channels), the variance of its white measurement noise (m², summed
/// over the three axes), from the residual of a 7-frame cubic Savitzky–Golay fit: for white noise of
/// variance σ² per axis that residual has variance (1 − 1/3)·σ² (the fit's centre weight is 1/3), and smooth
/// motion leaves almost none (only its fourth and higher derivatives pass). Robust to outliers: the median
/// of the squared residuals over χ²₃'s median. Frames where `valid` (when given) marks the channel or a
/// neighbour unmeasured are skipped; a channel with fewer than 8 usable frames gets 0 (no shrinkage).
pub fn noise_variance(positions: &[Vec<DVec3>], valid: &[Vec<bool>]) -> Vec<f64> {
    const SG7: [f64; 7] = [-2.0, 3.0, 6.0, 7.0, 6.0, 3.0, -2.0];
    const CHI2_3_MEDIAN: f64 = 2.366;
    let channels = positions.first().map_or(0, Vec::len);
    let ok = |f: usize, c: usize| valid.get(f).and_then(|v| v.get(c)).copied().unwrap_or(true);
    (0..channels)
        .map(|c| {
            let mut r2: Vec<f64> = positions
                .windows(7)
                .enumerate()
                .filter(|(f, w)| (0..7).all(|k| ok(f + k, c) && w[k].len() > c))
                .map(|(_, w)| {
                    let fit: DVec3 = w.iter().zip(SG7).map(|(p, k)| p[c] * k).sum::<DVec3>() / 21.0;
                    (w[3][c] - fit).length_squared()
                })
                .collect();
            if r2.len() < 8 {
                return 0.0;
            }
            let mid = r2.len() / 2;
            let median = *r2.select_nth_unstable_by(mid, f64::total_cmp).1;
            // Per axis σ² = median / (χ²₃ median · 2/3); summed over the axes, three times that.
            3.0 * median / (CHI2_3_MEDIAN * 2.0 / 3.0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Contacts of a regular gait: each foot planted for `duty` of a `period`-frame cycle, starting at its
    /// phase offset.
    fn gait(offsets: [f64; 4], period: usize, duty: f64, cycles: usize) -> Vec<[bool; 4]> {
        (0..period * cycles)
            .map(|f| offsets.map(|o| ((f as f64 / period as f64 - o).rem_euclid(1.0)) < duty))
            .collect()
    }

    #[test]
    fn patterns_are_named_by_the_feet_that_move_together() {
        let cases = [
            ([0.0, 0.5, 0.5, 0.0], GaitPattern::Trot),
            ([0.0, 0.5, 0.0, 0.5], GaitPattern::Pace),
            ([0.0, 0.0, 0.5, 0.5], GaitPattern::Bound),
            ([0.0, 0.5, 0.75, 0.25], GaitPattern::FourBeat),
            ([0.0, 0.0, 0.0, 0.0], GaitPattern::Pronk),
        ];
        for (off, want) in cases {
            let c = gait(off, 30, 0.4, 8);
            let g = GaitAnalysis::new(&c, 30.0, GaitParams::default());
            assert_eq!(g.pattern, want, "{off:?}: offsets {:?}", g.offsets);
            assert!((g.period_s.unwrap() - 1.0).abs() < 1e-9);
        }
        let g = GaitAnalysis::new(&[[false; 4]; 10], 30.0, GaitParams::default());
        assert_eq!(g.pattern, GaitPattern::Unknown);
    }

    #[test]
    fn averaging_removes_noise_rejects_an_odd_cycle_and_fills_gaps() {
        let period = 30;
        let c = gait([0.0, 0.5, 0.5, 0.0], period, 0.5, 12);
        let clean = |f: usize| {
            let ph = (f % period) as f64 / period as f64;
            vec![DVec3::new(0.0, (TAU * ph).sin(), (TAU * ph).cos())]
        };
        let mut rng = crate::sim::rng::Rng::stream(7, 0);
        let mut noisy: Vec<Vec<DVec3>> = (0..c.len())
            .map(|f| {
                let n = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.1;
                vec![clean(f)[0] + n]
            })
            .collect();
        // Cycle 5 is something else entirely (a stumble).
        for p in noisy.iter_mut().skip(5 * period).take(period) {
            p[0] += DVec3::new(0.0, 3.0, 0.0);
        }
        let rots: Vec<Vec<DQuat>> = (0..c.len())
            .map(|f| {
                vec![
                    DQuat::from_rotation_y(0.1 * (f % period) as f64 / period as f64)
                        * if f % 2 == 0 { 1.0 } else { -1.0 },
                ]
            })
            .collect();
        let mut g = GaitAnalysis::new(&c, 30.0, GaitParams::default());
        let t = g.average(&noisy, &rots).unwrap();
        assert!(
            !g.cycles[4].accepted,
            "the stumble starts at the 5th strike: {:?}",
            g.cycles
        );
        assert_eq!(t.cycles, g.accepted());
        // The noise estimate finds the added noise (σ 0.1 per axis: 0.03 m² over three).
        let noise = noise_variance(&noisy, &[]);
        assert!((noise[0] / 0.03 - 1.0).abs() < 0.25, "{noise:?}");
        let (mut before, mut after, mut n) = (0.0, 0.0, 0);
        for (f, obs) in noisy.iter().enumerate().skip(period) {
            if let Some(ph) = g.phase(f) {
                let out = t.apply(obs, &[true], ph, &noise, 1.0);
                before += (obs[0] - clean(f)[0]).length();
                after += (out[0] - clean(f)[0]).length();
                n += 1;
            }
        }
        assert!(
            after / n as f64 <= 0.5 * before / n as f64,
            "{} vs {}",
            after / n as f64,
            before / n as f64
        );
        // A channel not measured comes from the template.
        let filled = t.apply(&[DVec3::splat(9.0)], &[false], 0.25, &[0.0], 0.0);
        assert!((filled[0] - clean(period / 4)[0]).length() < 0.15);
        // Sign-aligned rotation mean: q and −q alternate but the mean is the rotation (0.05 rad at mid-cycle).
        let r = t.rotations_at(0.5)[0];
        assert!(
            r.angle_between(DQuat::from_rotation_y(0.05)) < 0.005,
            "{r:?}"
        );
    }

    #[test]
    fn noise_free_cycles_that_vary_are_left_alone_and_cycles_are_warped_to_one_duty() {
        // Stride lengths that vary from cycle to cycle, measured without noise, and a reference foot whose
        // stance lasts 40 % or 60 % of alternate cycles.
        let period = 30;
        let mut contacts = Vec::new();
        for cycle in 0..10 {
            let duty = if cycle % 2 == 0 { 0.4 } else { 0.6 };
            for f in 0..period {
                let ph = f as f64 / period as f64;
                let on = |o: f64| (ph - o).rem_euclid(1.0) < 0.5;
                contacts.push([ph < duty, on(0.5), on(0.5), on(0.0)]);
            }
        }
        let positions: Vec<Vec<DVec3>> = (0..contacts.len())
            .map(|f| {
                let stride = 1.0 + 0.2 * ((f / period) % 3) as f64;
                let ph = (f % period) as f64 / period as f64;
                vec![DVec3::new(stride * (TAU * ph).sin(), 0.0, 0.0)]
            })
            .collect();
        let mut g = GaitAnalysis::new(&contacts, 30.0, GaitParams::default());
        assert!((g.duty.unwrap() - 0.5).abs() < 0.05, "{:?}", g.duty);
        // The lift-off of a 40 % stance and of a 60 % one sit at the same warped phase.
        let lift_phases: Vec<f64> = g
            .cycles
            .iter()
            .filter_map(|c| c.lift)
            .filter_map(|l| g.phase(l))
            .collect();
        assert!(
            lift_phases
                .iter()
                .all(|p| (p - g.duty.unwrap()).abs() < 1e-9),
            "{lift_phases:?}"
        );
        let t = g.average(&positions, &[]).unwrap();
        let noise = noise_variance(&positions, &[]);
        assert!(t.spread[0] > 0.005, "{:?}", t.spread);
        for (f, p) in positions.iter().enumerate() {
            if let Some(ph) = g.phase(f) {
                let out = t.apply(p, &[true], ph, &noise, 1.0);
                assert!(
                    (out[0] - p[0]).length() < 3e-3,
                    "frame {f}: {out:?} vs {p:?}"
                );
            }
        }
    }

    #[test]
    fn a_cycle_in_which_another_foot_strikes_off_its_phase_is_not_steady() {
        let period = 30;
        let mut c = gait([0.0, 0.5, 0.5, 0.0], period, 0.5, 8);
        // In the 4th cycle the front right foot strikes 0.35 of a cycle late.
        for (f, frame) in c.iter_mut().enumerate().skip(3 * period).take(period) {
            let ph = (f % period) as f64 / period as f64;
            frame[1] = (ph - 0.85).rem_euclid(1.0) < 0.5;
        }
        let g = GaitAnalysis::new(&c, 30.0, GaitParams::default());
        let odd = g.cycles.iter().find(|cy| cy.start == 3 * period).unwrap();
        assert!(!odd.accepted, "{:?}", g.cycles);
        assert!(g.accepted() >= 4, "{:?}", g.cycles);
    }
}
