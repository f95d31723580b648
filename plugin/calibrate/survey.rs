//! Anchor self-survey: the anchors' positions from the ranges they measure to each other.
//!
//! The frame is the project's world frame (`docs/architecture.md`): the first anchor at the origin, +X
//! towards the second, Y up, the third on the +Z side. The first three anchors' heights are given (0 by
//! default: they stand on the floor, which then runs through them); every further anchor's height is solved,
//! which takes three or more ranges to it. Where the ranges leave an anchor a mirror choice (above or below
//! the plane of the three it was placed from), the higher one is taken: anchors are mounted, not buried.
//!
//! Each pair's range is the mean of the middle half of its samples (robust to the gross outliers UWB
//! produces, nearly as precise as the mean otherwise); the positions
//! are a least-squares fit of every pair with a Huber loss, so one bad pair pulls its anchors less. With more
//! ranges than unknowns the fit has residuals: each anchor's is reported, and pairs that disagree with the
//! rest by more than [`SurveyOptions::outlier_m`] are named.
//!
//! Ranges between a tag and an anchor (or two tags) refine that fit where a performer wearing tags walks
//! through the capture area during the survey: the tags seen from many places fix what the anchors' own
//! ranges cannot, a lifted anchor's height and each pair's constant offset ([`WalkSummary`]). The
//! refinement is one Gauss–Newton fit of the anchors, the tags' positions at each frame
//! ([`SurveyOptions::frame_s`]) and an offset per pair, the tag ranges under a loss that gives least weight
//! to ranges too long (a body in the path), the offsets under a Gaussian prior whose σ is fitted too. The
//! anchor pairs' offsets are fitted only where the walk calls for them: with the anchors held where their
//! own ranges put them, the tags' pairs need offsets (radios with antenna delays, or a triangle misplaced
//! by them) to explain it. A walk's ranges are noisier than the anchors' own, and offsets the radios do
//! not have would only loosen the triangle those fix.

use super::robust::robust_sigma;
pub use super::survey_walk::WalkSummary;
use super::survey_walk::{
    AnchorPairRange, NoWalk, Refinement, TagRanges, WalkSettings, correlation_factor,
    free_coordinates, refine_by_walk,
};
use crate::linalg::solve_spd;
use glam::DVec3;
use std::collections::BTreeMap;

/// How the survey reads its ranges.
#[derive(Clone, Debug, PartialEq)]
pub struct SurveyOptions {
    /// Heights (y, metres) of the first three anchors; the floor runs through them when they are 0.
    pub heights: [f64; 3],
    /// A pair whose fitted distance differs from its measured range by more than this, metres, is named an
    /// outlier.
    pub outlier_m: f64,
    /// Fewest samples a pair needs to count.
    pub min_samples: usize,
    /// Frame interval the tags' ranges are interpolated to for the walk's refinement, seconds.
    pub frame_s: f64,
    /// Initial σ of each pair's constant offset (antenna delays) in the walk's refinement, metres; the
    /// refinement fits it to the ranges (a walk's ranges show how large the offsets are).
    pub pair_offset_m: f64,
    /// Fewest seconds of frames with a tag ranging three anchors for the walk to refine the survey.
    pub min_walk_s: f64,
}

impl Default for SurveyOptions {
    fn default() -> Self {
        Self {
            heights: [0.0; 3],
            outlier_m: 0.15,
            min_samples: 5,
            frame_s: 0.04,
            pair_offset_m: 0.005,
            min_walk_s: 2.0,
        }
    }
}

/// Why a survey cannot place the anchors.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SurveyError {
    /// Fewer than three anchors.
    #[error("a survey needs at least 3 anchors, got {found}")]
    TooFewAnchors {
        /// How many were named.
        found: usize,
    },
    /// A pair without enough samples where the survey needs it.
    #[error("anchors `{a}` and `{b}`: {samples} range samples, at least {needed} needed")]
    MissingPair {
        /// One anchor.
        a: String,
        /// The other.
        b: String,
        /// Samples seen.
        samples: usize,
        /// Samples needed.
        needed: usize,
    },
    /// An anchor with ranges to fewer than three placed anchors that are not on one line.
    #[error(
        "anchor `{name}` ranges {ranged} of the other anchors, which do not fix it (three not on one line are needed)"
    )]
    Underdetermined {
        /// The anchor.
        name: String,
        /// How many anchors it has ranges to.
        ranged: usize,
    },
    /// The first three anchors' ranges cannot form a triangle (or one with the given heights).
    #[error(
        "anchors `{a}`, `{b}` and `{c}`: ranges {ab:.3}, {ac:.3} and {bc:.3} m do not form a triangle{heights}"
    )]
    NoTriangle {
        /// First anchor.
        a: String,
        /// Second.
        b: String,
        /// Third.
        c: String,
        /// First–second range.
        ab: f64,
        /// First–third range.
        ac: f64,
        /// Second–third range.
        bc: f64,
        /// A note on the heights, where they were given.
        heights: String,
    },
}

/// One surveyed anchor.
#[derive(Clone, Debug, PartialEq)]
pub struct SurveyedAnchor {
    /// Its name (the order of [`AnchorSurvey::new`]).
    pub name: String,
    /// Where it is, metres.
    pub position: DVec3,
    /// The rms of its anchor pairs' residuals (fitted distance − measured range), metres. Zero where the
    /// ranges fix it exactly (three anchors; or a fourth with three ranges) and no walk moved it; after a
    /// walk, what it shows is the pairs' offsets the walk found.
    pub residual_m: f64,
    /// How many pairs placed it.
    pub pairs: usize,
}

/// A pair whose range disagrees with the rest.
#[derive(Clone, Debug, PartialEq)]
pub struct PairOutlier {
    /// One anchor.
    pub a: String,
    /// The other.
    pub b: String,
    /// Measured range (the interquartile mean of its samples), metres.
    pub measured_m: f64,
    /// Distance of the fitted positions, metres.
    pub fitted_m: f64,
}

/// What a walk through the capture area added to a survey.
#[derive(Clone, Debug, PartialEq)]
pub enum WalkOutcome {
    /// No tag ranged the anchors: the anchors' own ranges placed them.
    NoTags,
    /// Tags ranged the anchors, but three of them at once for fewer than
    /// [`SurveyOptions::min_walk_s`] seconds: the anchors' own ranges placed them.
    TooShort {
        /// Seconds of frames with a tag ranging three anchors.
        seconds: f64,
    },
    /// The tags' ranges refined the anchors.
    Refined(WalkSummary),
    /// Three anchors where the walk called for no offsets between them (its tags' pairs needed none
    /// with the anchors held): those three ranges fix the triangle, and the walk's noisier ranges would
    /// only loosen it, so the anchors' own places were kept. The summary is the walk's fit, which was not
    /// used (its `moved_m`: how far it would have moved each anchor).
    Kept(WalkSummary),
}

/// A survey's result.
#[derive(Clone, Debug, PartialEq)]
pub struct SurveyResult {
    /// Every anchor, in the order given.
    pub anchors: Vec<SurveyedAnchor>,
    /// Pairs that disagree with the rest by more than [`SurveyOptions::outlier_m`]; those the rest could
    /// single out were left out of the fit.
    pub outliers: Vec<PairOutlier>,
    /// Pairs the positions were fitted to (outliers singled out left out).
    pub pairs_used: usize,
    /// Range samples used.
    pub samples_used: usize,
    /// Degrees of freedom left: pairs used minus unknowns (0: every range is fitted exactly, no residual
    /// can show an error).
    pub redundancy: i64,
    /// What the tags' ranges added (the anchors' `residual_m` and `outliers` are their own ranges' either
    /// way).
    pub walk: WalkOutcome,
}

/// Most tags a survey keeps ranges of (ids beyond them are ignored and counted: forged ids).
pub const MAX_SURVEY_TAGS: usize = 32;
/// Most samples a survey keeps of one pair, anchors' or tags' (ten minutes at 30 Hz); later ones are
/// ignored and counted, so a survey left running, or a flood, holds bounded memory.
pub const MAX_PAIR_SAMPLES: usize = 18_000;

/// Collects range samples and solves the anchors' positions: anchor–anchor ranges place them, ranges
/// between tags and anchors (a walk through the capture area) refine them.
#[derive(Clone, Debug)]
pub struct AnchorSurvey {
    names: Vec<String>,
    ranges: BTreeMap<(usize, usize), Vec<f64>>,
    /// Devices that are not anchors, in order of first sight; node `names.len() + k` is `tags[k]`.
    tags: Vec<String>,
    /// (time, range) samples of every pair with a tag, by node pair (lower first).
    tag_ranges: BTreeMap<(usize, usize), Vec<(f64, f64)>>,
    ignored: u64,
}

impl AnchorSurvey {
    /// A survey of these anchors, in this order: the origin, the +X anchor, the +Z-side anchor, the rest.
    pub fn new(names: Vec<String>) -> Self {
        Self {
            names,
            ranges: BTreeMap::new(),
            tags: Vec::new(),
            tag_ranges: BTreeMap::new(),
            ignored: 0,
        }
    }

    /// The anchors' names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Adds a sample between devices `a` and `b` taken at `t` seconds; returns whether the survey keeps
    /// it: an anchor–anchor range, or a range between a tag (any other device) and an anchor or another
    /// tag. Non-finite or non-positive ranges, non-finite times, a device ranging itself, tags beyond
    /// [`MAX_SURVEY_TAGS`] and a pair's samples beyond [`MAX_PAIR_SAMPLES`] are ignored and counted.
    pub fn add(&mut self, t: f64, a: &str, b: &str, distance_m: f64) -> bool {
        if a == b || !(distance_m.is_finite() && distance_m > 0.0 && t.is_finite()) {
            self.ignored += 1;
            return false;
        }
        let (i, j) = match (self.index(a), self.index(b)) {
            (Some(i), Some(j)) => {
                let samples = self.ranges.entry((i.min(j), i.max(j))).or_default();
                if samples.len() >= MAX_PAIR_SAMPLES {
                    self.ignored += 1;
                    return false;
                }
                samples.push(distance_m);
                return true;
            }
            (i, j) => {
                let node = |s: &mut Self, k: Option<usize>, id: &str| k.or_else(|| s.tag_node(id));
                match (node(self, i, a), node(self, j, b)) {
                    (Some(i), Some(j)) => (i, j),
                    _ => {
                        self.ignored += 1;
                        return false;
                    }
                }
            }
        };
        let samples = self.tag_ranges.entry((i.min(j), i.max(j))).or_default();
        if samples.len() >= MAX_PAIR_SAMPLES {
            self.ignored += 1;
            return false;
        }
        samples.push((t, distance_m));
        true
    }

    /// The node of tag `id`, registered at first sight while there is room.
    fn tag_node(&mut self, id: &str) -> Option<usize> {
        let k = match self.tags.iter().position(|t| t == id) {
            Some(k) => k,
            None if self.tags.len() < MAX_SURVEY_TAGS => {
                self.tags.push(id.to_string());
                self.tags.len() - 1
            }
            None => return None,
        };
        Some(self.names.len() + k)
    }

    /// Samples that were not kept.
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// The tags seen, in order of first sight.
    pub fn tags(&self) -> &[String] {
        &self.tags
    }

    /// Samples kept for each anchor pair (names), in pair order.
    pub fn pair_counts(&self) -> Vec<(String, String, usize)> {
        self.ranges
            .iter()
            .map(|(&(i, j), v)| (self.names[i].clone(), self.names[j].clone(), v.len()))
            .collect()
    }

    fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Each pair's range (the mean of its middle half of samples) where it has enough samples, and the
    /// samples they hold.
    fn pair_ranges(&self, min_samples: usize) -> (BTreeMap<(usize, usize), f64>, usize) {
        let mut used = 0;
        let ranges = self
            .ranges
            .iter()
            .filter(|(_, v)| v.len() >= min_samples.max(1))
            .map(|(&k, v)| {
                used += v.len();
                (k, interquartile_mean(v))
            })
            .collect();
        (ranges, used)
    }

    /// Solves the anchors' positions.
    pub fn solve(&self, opts: &SurveyOptions) -> Result<SurveyResult, SurveyError> {
        let n = self.names.len();
        if n < 3 {
            return Err(SurveyError::TooFewAnchors { found: n });
        }
        let (ranges, samples_used) = self.pair_ranges(opts.min_samples);
        let range = |i: usize, j: usize| ranges.get(&(i.min(j), i.max(j))).copied();
        let missing = |i: usize, j: usize| SurveyError::MissingPair {
            a: self.names[i].clone(),
            b: self.names[j].clone(),
            samples: self.ranges.get(&(i.min(j), i.max(j))).map_or(0, Vec::len),
            needed: opts.min_samples.max(1),
        };
        let d01 = range(0, 1).ok_or_else(|| missing(0, 1))?;
        let d02 = range(0, 2).ok_or_else(|| missing(0, 2))?;
        let d12 = range(1, 2).ok_or_else(|| missing(1, 2))?;
        let [h0, h1, h2] = opts.heights;
        let no_triangle = || SurveyError::NoTriangle {
            a: self.names[0].clone(),
            b: self.names[1].clone(),
            c: self.names[2].clone(),
            ab: d01,
            ac: d02,
            bc: d12,
            heights: if opts.heights == [0.0; 3] {
                String::new()
            } else {
                format!(" at heights {h0}, {h1} and {h2} m")
            },
        };

        // The first three in closed form: horizontal distances from the given heights.
        let horizontal = |d: f64, dh: f64| {
            let s = d * d - dh * dh;
            (s > 0.0).then(|| s.sqrt())
        };
        let x1 = horizontal(d01, h1 - h0).ok_or_else(no_triangle)?;
        let r02 = horizontal(d02, h2 - h0).ok_or_else(no_triangle)?;
        let r12 = horizontal(d12, h2 - h1).ok_or_else(no_triangle)?;
        let x2 = (x1 * x1 + r02 * r02 - r12 * r12) / (2.0 * x1);
        let z2_sq = r02 * r02 - x2 * x2;
        // A nearly flat triangle is no frame: its third anchor's side is noise.
        if z2_sq <= (0.05 * x1).powi(2) {
            return Err(no_triangle());
        }
        let mut pos = vec![DVec3::ZERO; n];
        pos[0] = DVec3::new(0.0, h0, 0.0);
        pos[1] = DVec3::new(x1, h1, 0.0);
        pos[2] = DVec3::new(x2, h2, z2_sq.sqrt());

        // The rest, each from three placed anchors it ranges, then all together.
        for k in 3..n {
            let placed: Vec<(usize, f64)> =
                (0..k).filter_map(|i| Some((i, range(i, k)?))).collect();
            pos[k] = place_from(&pos, &placed).ok_or_else(|| SurveyError::Underdetermined {
                name: self.names[k].clone(),
                ranged: (0..n).filter(|&i| i != k && range(i, k).is_some()).count(),
            })?;
        }
        let pairs: Vec<(usize, usize, f64)> =
            ranges.iter().map(|(&(i, j), &d)| (i, j, d)).collect();
        refine(&mut pos, &pairs);

        // Outliers, one at a time: each pair in turn is set aside and the rest refitted; the pair the rest
        // disagree with most, by more than `outlier_m`, is named and stays out. (A least-squares fit spreads
        // one bad range over its neighbours, so the worst residual need not be the bad pair; a fit without
        // it does not.) Each anchor keeps three pairs (the two gauge anchors, two), so the rest stay fixed.
        let unknowns = 3 + 3 * (n as i64 - 3);
        let mut kept = pairs.clone();
        let mut outliers = Vec::new();
        while kept.len() as i64 - unknowns >= 2 {
            let degree = |k: usize| kept.iter().filter(|p| p.0 == k || p.1 == k).count();
            let needs = |k: usize| if k < 3 { 2 } else { 3 };
            let mut best: Option<(f64, usize, Vec<DVec3>)> = None;
            for (k, &(i, j, d)) in kept.iter().enumerate() {
                if degree(i) <= needs(i) || degree(j) <= needs(j) {
                    continue;
                }
                let mut trial_pos = pos.clone();
                let trial: Vec<_> = kept
                    .iter()
                    .enumerate()
                    .filter(|&(m, _)| m != k)
                    .map(|(_, &p)| p)
                    .collect();
                refine(&mut trial_pos, &trial);
                let disagreement = ((trial_pos[i] - trial_pos[j]).length() - d).abs();
                if best.as_ref().is_none_or(|b| disagreement > b.0) {
                    best = Some((disagreement, k, trial_pos));
                }
            }
            let Some((disagreement, k, trial_pos)) = best else {
                break;
            };
            if disagreement <= opts.outlier_m {
                break;
            }
            let (i, j, d) = kept.remove(k);
            outliers.push(PairOutlier {
                a: self.names[i].clone(),
                b: self.names[j].clone(),
                measured_m: d,
                fitted_m: (trial_pos[i] - trial_pos[j]).length(),
            });
            pos = trial_pos;
        }
        // Where the ranges cannot single one out, a pair the fit disagrees with is still named.
        for &(i, j, d) in &kept {
            let fitted = (pos[i] - pos[j]).length();
            if (fitted - d).abs() > opts.outlier_m {
                outliers.push(PairOutlier {
                    a: self.names[i].clone(),
                    b: self.names[j].clone(),
                    measured_m: d,
                    fitted_m: fitted,
                });
            }
        }
        let pairs = kept;
        let walk = if self.tag_ranges.is_empty() {
            WalkOutcome::NoTags
        } else {
            let anchor_pairs: Vec<AnchorPairRange> = pairs
                .iter()
                .map(|&(i, j, range_m)| {
                    let samples = &self.ranges[&(i, j)];
                    let spread_m = robust_sigma(samples);
                    let clip = 3.0 * spread_m;
                    let deviations: Vec<(usize, f64)> = samples
                        .iter()
                        .enumerate()
                        .map(|(k, d)| (k, (d - range_m).clamp(-clip, clip)))
                        .collect();
                    AnchorPairRange {
                        i,
                        j,
                        range_m,
                        samples: samples.len(),
                        spread_m,
                        correlation: correlation_factor(&[deviations]),
                    }
                })
                .collect();
            let tags = TagRanges {
                anchors: n,
                tags: self.tags.len(),
                series: &self.tag_ranges,
            };
            let settings = WalkSettings {
                frame_s: opts.frame_s,
                pair_offset_m: opts.pair_offset_m,
                min_walk_s: opts.min_walk_s,
            };
            match refine_by_walk(&pos, &anchor_pairs, &tags, &settings) {
                Ok((Refinement::Kept, summary)) => WalkOutcome::Kept(summary),
                Ok((Refinement::Moved(refined), summary)) => {
                    pos = refined;
                    WalkOutcome::Refined(summary)
                }
                Err(NoWalk::TooShort { seconds }) => WalkOutcome::TooShort { seconds },
            }
        };
        let anchors = (0..n)
            .map(|k| {
                let own: Vec<f64> = pairs
                    .iter()
                    .filter(|p| p.0 == k || p.1 == k)
                    .map(|&(i, j, d)| (pos[i] - pos[j]).length() - d)
                    .collect();
                SurveyedAnchor {
                    name: self.names[k].clone(),
                    position: pos[k],
                    residual_m: (own.iter().map(|r| r * r).sum::<f64>() / own.len().max(1) as f64)
                        .sqrt(),
                    pairs: own.len(),
                }
            })
            .collect();
        Ok(SurveyResult {
            anchors,
            outliers,
            pairs_used: pairs.len(),
            samples_used,
            redundancy: pairs.len() as i64 - unknowns,
            walk,
        })
    }
}

/// Places a point from its ranges to placed points: trilateration from the three of them that span the
/// widest triangle, the higher of the two mirror solutions. `None` without three that are off one line.
fn place_from(pos: &[DVec3], ranged: &[(usize, f64)]) -> Option<DVec3> {
    // The three ranged anchors (indices into `ranged`) with the largest triangle, and its doubled area.
    let mut best: Option<([usize; 3], f64)> = None;
    for a in 0..ranged.len() {
        for b in a + 1..ranged.len() {
            for c in b + 1..ranged.len() {
                let (pa, pb, pc) = (pos[ranged[a].0], pos[ranged[b].0], pos[ranged[c].0]);
                let area = (pb - pa).cross(pc - pa).length();
                if best.is_none_or(|x| area > x.1) {
                    best = Some(([a, b, c], area));
                }
            }
        }
    }
    let ([a, b, c], area) = best?;
    let ((a, ra), (b, rb), (c, rc)) = (ranged[a], ranged[b], ranged[c]);
    let (p1, p2, p3) = (pos[a], pos[b], pos[c]);
    let d = (p2 - p1).length();
    if area < 0.05 * d * d {
        return None;
    }
    let ex = (p2 - p1) / d;
    let i = ex.dot(p3 - p1);
    let ey = (p3 - p1 - ex * i).normalize();
    let ez = ex.cross(ey);
    let j = ey.dot(p3 - p1);
    let x = (ra * ra - rb * rb + d * d) / (2.0 * d);
    let y = (ra * ra - rc * rc + i * i + j * j) / (2.0 * j) - i * x / j;
    // Noise can leave no intersection: the closest point then lies in the plane.
    let z = (ra * ra - x * x - y * y).max(0.0).sqrt();
    let base = p1 + ex * x + ey * y;
    let (up, down) = (base + ez * z, base - ez * z);
    Some(if up.y >= down.y { up } else { down })
}

/// Huber scale of the fit, metres: residuals beyond it count linearly.
const HUBER_M: f64 = 0.05;

/// Least squares of every pair over the free coordinates (the gauge holds anchor 0, anchor 1's y and z, and
/// anchor 2's y), Levenberg–Marquardt with Huber weights.
fn refine(pos: &mut [DVec3], pairs: &[(usize, usize, f64)]) {
    let n = pos.len();
    // Free coordinates: (anchor, axis).
    let free = free_coordinates(n);
    let m = free.len();
    let col = |k: usize, axis: usize| free.iter().position(|&f| f == (k, axis));
    let cost = |pos: &[DVec3]| -> f64 {
        pairs
            .iter()
            .map(|&(i, j, d)| huber((pos[i] - pos[j]).length() - d))
            .sum()
    };
    let mut lambda = 1e-3;
    let mut current = cost(pos);
    for _ in 0..50 {
        let mut jtj = vec![0.0; m * m];
        let mut jtr = vec![0.0; m];
        for &(i, j, d) in pairs {
            let diff = pos[i] - pos[j];
            let len = diff.length().max(1e-9);
            let r = len - d;
            let w = if r.abs() <= HUBER_M {
                1.0
            } else {
                HUBER_M / r.abs()
            };
            let u = diff / len;
            let mut row: Vec<(usize, f64)> = Vec::with_capacity(6);
            for axis in 0..3 {
                if let Some(c) = col(i, axis) {
                    row.push((c, u[axis]));
                }
                if let Some(c) = col(j, axis) {
                    row.push((c, -u[axis]));
                }
            }
            for &(a, ga) in &row {
                jtr[a] += w * ga * r;
                for &(b, gb) in &row {
                    jtj[a * m + b] += w * ga * gb;
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for k in 0..m {
                a[k * m + k] += lambda * (1.0 + jtj[k * m + k]);
            }
            let Some(step) = solve_spd(&a, &jtr, m) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = pos.to_vec();
            for (&(k, axis), s) in free.iter().zip(&step) {
                trial[k][axis] -= s;
            }
            let c = cost(&trial);
            if c < current {
                let gain = current - c;
                pos.copy_from_slice(&trial);
                current = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = gain > 1e-14;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    // The gauge puts anchor 2 on the +Z side; a fit that crossed over is mirrored back.
    if pos[2].z < 0.0 {
        pos.iter_mut().for_each(|p| p.z = -p.z);
    }
}

/// The mean of the middle half of the samples: nearly as efficient as the mean under Gaussian noise, and,
/// like the median, unmoved by a quarter of gross outliers on either side.
fn interquartile_mean(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let cut = s.len() / 4;
    let middle = &s[cut..s.len() - cut];
    middle.iter().sum::<f64>() / middle.len() as f64
}

fn huber(r: f64) -> f64 {
    if r.abs() <= HUBER_M {
        0.5 * r * r
    } else {
        HUBER_M * (r.abs() - 0.5 * HUBER_M)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three floor anchors 3 m apart at a right angle.
    const RIGHT_ANGLE_3M: [DVec3; 3] = [
        DVec3::ZERO,
        DVec3::new(3.0, 0.0, 0.0),
        DVec3::new(0.0, 0.0, 3.0),
    ];

    fn survey_of(truth: &[DVec3], noise: impl Fn(usize, usize, usize) -> f64) -> AnchorSurvey {
        let names: Vec<String> = (0..truth.len()).map(|k| format!("a{k}")).collect();
        let mut s = AnchorSurvey::new(names.clone());
        for i in 0..truth.len() {
            for j in i + 1..truth.len() {
                for t in 0..20 {
                    let d = (truth[i] - truth[j]).length() + noise(i, j, t);
                    assert!(s.add(t as f64 / 30.0, &names[i], &names[j], d));
                }
            }
        }
        s
    }

    #[test]
    fn exact_ranges_give_the_positions_back_in_the_world_frame() {
        let truth = [
            DVec3::ZERO,
            DVec3::new(4.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 3.0),
            DVec3::new(3.0, 2.0, 5.0),
            DVec3::new(-1.0, 0.5, 2.0),
        ];
        let r = survey_of(&truth, |_, _, _| 0.0)
            .solve(&SurveyOptions::default())
            .unwrap();
        for (a, t) in r.anchors.iter().zip(&truth) {
            assert!(
                (a.position - *t).length() < 1e-6,
                "{}: {} vs {t}",
                a.name,
                a.position
            );
            assert!(a.residual_m < 1e-6);
        }
        assert!(r.outliers.is_empty());
        assert_eq!(r.redundancy, 10 - 9);
    }

    #[test]
    fn given_heights_lift_the_first_three() {
        let truth = [
            DVec3::new(0.0, 1.5, 0.0),
            DVec3::new(5.0, 1.2, 0.0),
            DVec3::new(2.0, 2.0, 4.0),
        ];
        let opts = SurveyOptions {
            heights: [1.5, 1.2, 2.0],
            ..SurveyOptions::default()
        };
        let r = survey_of(&truth, |_, _, _| 0.0).solve(&opts).unwrap();
        for (a, t) in r.anchors.iter().zip(&truth) {
            assert!((a.position - *t).length() < 1e-9, "{} vs {t}", a.position);
        }
        assert_eq!(r.redundancy, 0);
    }

    #[test]
    fn a_bad_pair_is_named_and_pulls_the_fit_little() {
        let truth = [
            DVec3::ZERO,
            DVec3::new(4.0, 0.0, 0.0),
            DVec3::new(0.5, 0.0, 4.0),
            DVec3::new(4.5, 2.0, 4.0),
            DVec3::new(2.0, 1.0, -2.0),
            DVec3::new(-2.0, 2.5, 2.0),
        ];
        // Anchors 3 and 5 read 60 cm long (a reflection).
        let s = survey_of(&truth, |i, j, _| if (i, j) == (3, 5) { 0.6 } else { 0.0 });
        let r = s.solve(&SurveyOptions::default()).unwrap();
        assert_eq!(r.outliers.len(), 1, "{:?}", r.outliers);
        assert_eq!(
            (r.outliers[0].a.as_str(), r.outliers[0].b.as_str()),
            ("a3", "a5")
        );
        for (a, t) in r.anchors.iter().zip(&truth) {
            assert!(
                (a.position - *t).length() < 0.03,
                "{}: {} vs {t}",
                a.name,
                a.position
            );
        }
    }

    #[test]
    fn ranges_shrug_off_gross_samples() {
        let truth = RIGHT_ANGLE_3M;
        // Every fifth sample is 2 m long.
        let s = survey_of(&truth, |_, _, t| if t % 5 == 0 { 2.0 } else { 0.0 });
        let r = s.solve(&SurveyOptions::default()).unwrap();
        for (a, t) in r.anchors.iter().zip(&truth) {
            assert!((a.position - *t).length() < 1e-9);
        }
    }

    #[test]
    fn what_cannot_be_solved_says_which_anchors() {
        let names = |n: usize| (0..n).map(|k| format!("a{k}")).collect::<Vec<_>>();
        assert_eq!(
            AnchorSurvey::new(names(2)).solve(&SurveyOptions::default()),
            Err(SurveyError::TooFewAnchors { found: 2 })
        );
        let mut s = AnchorSurvey::new(names(3));
        for _ in 0..10 {
            s.add(0.0, "a0", "a1", 3.0);
            s.add(0.0, "a0", "a2", 3.0);
        }
        s.add(0.0, "a1", "a2", 4.2);
        let e = s.solve(&SurveyOptions::default()).unwrap_err();
        assert!(
            e.to_string().contains("`a1` and `a2`: 1 range samples"),
            "{e}"
        );
        for _ in 0..10 {
            s.add(0.0, "a1", "a2", 7.0); // longer than the other two together
        }
        let e = s.solve(&SurveyOptions::default()).unwrap_err();
        assert!(matches!(e, SurveyError::NoTriangle { .. }), "{e}");
        // A fourth anchor with two ranges.
        let truth = RIGHT_ANGLE_3M;
        let mut s = survey_of(&truth, |_, _, _| 0.0);
        s.names.push("a3".into());
        for _ in 0..10 {
            s.add(0.0, "a3", "a0", 2.0);
            s.add(0.0, "a3", "a1", 2.0);
        }
        let e = s.solve(&SurveyOptions::default()).unwrap_err();
        assert!(e.to_string().contains("anchor `a3` ranges 2"), "{e}");
        // Unusable samples are counted, not kept; a tag's range is kept for a walk.
        assert!(
            !s.add(0.0, "a0", "a1", f64::NAN)
                && !s.add(0.0, "a0", "a0", 1.0)
                && !s.add(f64::INFINITY, "a0", "a1", 1.0)
        );
        assert!(s.add(0.0, "a0", "pelvis", 1.0));
        assert_eq!(s.ignored(), 3);
        assert_eq!(s.tags(), ["pelvis"]);
    }

    #[test]
    fn a_flood_of_anchor_ranges_is_bounded_and_counted() {
        let truth = RIGHT_ANGLE_3M;
        let mut s = survey_of(&truth, |_, _, _| 0.0);
        let before = s.pair_counts()[0].2;
        let flood = MAX_PAIR_SAMPLES + 500;
        let kept = (0..flood).filter(|_| s.add(0.0, "a0", "a1", 3.0)).count();
        assert_eq!(kept, MAX_PAIR_SAMPLES - before);
        assert_eq!(s.pair_counts()[0].2, MAX_PAIR_SAMPLES);
        assert_eq!(s.ignored(), (flood - kept) as u64);
        // The pairs below the bound still count, and the survey still solves.
        assert!(s.add(0.0, "a0", "a2", 3.0));
        let r = s.solve(&SurveyOptions::default()).unwrap();
        assert!((r.anchors[1].position - truth[1]).length() < 1e-6);
    }
}
