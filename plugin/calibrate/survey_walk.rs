//! The anchor survey refined by a walk: while the anchors range each other, a performer wearing tags walks
//! through the capture area, and every tag's ranges to the anchors (and to the other tags) join the
//! anchors' own ranges in one fit of the anchors, the tags' path and every pair's constant offset.
//!
//! Why: three anchors' own ranges fix their triangle exactly, so nothing in them shows an error, and a
//! lifted anchor's height is their worst-observed coordinate. A tag seen from many places constrains every
//! anchor from many directions, and its ranges tell a pair's constant offset (an antenna delay) from a
//! position error: an offset adds the same to every range of the pair, a moved anchor more on one side.
//!
//! The fit is Gauss–Newton over the anchors' free coordinates (the survey's gauge), one offset per ranged
//! pair and each frame's tag positions, which the Schur complement eliminates frame by frame. Each pair's
//! samples are interpolated to frame times (`SurveyOptions::frame_s`). A tag range's loss is quadratic
//! within 1.5 robust σ, Huber's beyond it on the short side and logarithmic on the long side: a body or a
//! wall in the path only ever lengthens a range. Each range counts for less where its noise is correlated
//! over frames (radios average; [`correlation_factor`]). The offsets have a zero-mean Gaussian prior whose
//! σ is itself fitted (expectation–maximisation over the fitted offsets and their posterior variances, up
//! to [`MAX_OFFSET_SIGMA_M`]), one for the anchors' pairs and one for the tags'; the anchors' pairs get
//! offsets at all only where the tags' pairs need offsets to explain the walk with the anchors held
//! ([`DELAYED_RADIOS_SIGMA_M`]), since a walk's ranges are noisier than the anchors' own.

use super::robust::median_of;
use crate::linalg::Cholesky;
use crate::solve::multilateration::outer;
use glam::DVec3;
use std::collections::BTreeMap;

/// How a walk refined a survey.
#[derive(Clone, Debug, PartialEq)]
pub struct WalkSummary {
    /// Tags that ranged the anchors.
    pub tags: usize,
    /// Frames of the walk fitted.
    pub frames: usize,
    /// Tag ranges fitted.
    pub ranges: usize,
    /// Share of the tag ranges beyond the loss's threshold of 1.5 robust σ (bodies in the path,
    /// reflections, gross errors).
    pub downweighted_share: f64,
    /// The tag ranges' robust σ about the fit, metres.
    pub range_sigma_m: f64,
    /// The anchor pairs' constant offsets' σ as the fit found it, metres; 0 where the walk did not call
    /// for them (with the anchors held, its tags' pairs needed offsets of σ under 3 cm).
    pub anchor_offset_sigma_m: f64,
    /// The tag pairs' constant offsets' σ as the fit found it, metres (their radios' delays, and what
    /// bodies in the paths add on average).
    pub tag_offset_sigma_m: f64,
    /// Diagonal of the floor area the tags' centre crossed, metres: a walk that stays on one spot shows
    /// the anchors from one place only, and refines them little.
    pub extent_m: f64,
    /// Each anchor's rms residual over its ranges to the tags (`None`: no tag ranged it), metres.
    pub anchor_residuals_m: Vec<Option<f64>>,
    /// How far the walk moved each anchor from where its own ranges placed it, metres.
    pub moved_m: Vec<f64>,
}

/// The survey's options the walk reads (`SurveyOptions`' fields of the same names).
pub(crate) struct WalkSettings {
    pub frame_s: f64,
    pub pair_offset_m: f64,
    pub min_walk_s: f64,
}

/// The survey's free coordinates, as (anchor, axis): the gauge holds anchor 0, anchor 1's y and z and
/// anchor 2's y (given heights; anchor 1 on +X, anchor 2 in the XZ plane).
pub(crate) fn free_coordinates(anchors: usize) -> Vec<(usize, usize)> {
    let mut free = vec![(1usize, 0usize), (2, 0), (2, 2)];
    free.extend((3..anchors).flat_map(|k| [(k, 0), (k, 1), (k, 2)]));
    free
}

/// An anchor–anchor pair as the survey measured it.
pub(crate) struct AnchorPairRange {
    /// Lower anchor index.
    pub i: usize,
    /// Higher anchor index.
    pub j: usize,
    /// Its range (the interquartile mean of its samples), metres.
    pub range_m: f64,
    /// Its samples.
    pub samples: usize,
    /// The robust σ of its samples about their median, metres.
    pub spread_m: f64,
    /// [`correlation_factor`] of its samples in the order they came.
    pub correlation: f64,
}

/// The tags' ranges: nodes `0..anchors` are the anchors, `anchors..anchors + tags` the tags; each key is
/// a pair (lower node first) with at least one tag, each value its (time, range) samples.
pub(crate) struct TagRanges<'a> {
    pub anchors: usize,
    pub tags: usize,
    pub series: &'a BTreeMap<(usize, usize), Vec<(f64, f64)>>,
}

/// A pair of nodes (lower first) and its (time, range) samples.
type PairSeries<'a> = (&'a (usize, usize), &'a Vec<(f64, f64)>);

/// Why a walk did not refine the survey.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum NoWalk {
    /// No tag ranged three anchors at once for long enough.
    TooShort { seconds: f64 },
}

/// Most frames a refinement uses: longer walks are thinned evenly (two minutes at the default rate).
const MAX_FRAMES: usize = 3000;
/// Largest gap between two samples of a pair that a frame time between them is interpolated across, in
/// frames.
const MAX_GAP_FRAMES: f64 = 2.5;
/// Huber threshold of a tag range, in robust σ.
const HUBER_SIGMAS: f64 = 1.5;
/// Floor of the tag ranges' and the anchor pairs' robust σ, metres (exact simulated ranges).
const MIN_SIGMA_M: f64 = 0.003;
/// Floor of the offsets' fitted prior σ, metres: below it the offsets are as good as none.
const MIN_OFFSET_SIGMA_M: f64 = 0.002;
/// Ceiling of the offsets' fitted prior σ, metres: radios' antenna delays are within about ±8 cm, and
/// what the ranges would make larger is bodies in the paths (always lengthening), not offsets.
const MAX_OFFSET_SIGMA_M: f64 = 0.04;
/// The prior σ that holds an offset at 0 (metres).
const NO_OFFSET_SIGMA_M: f64 = 1e-5;
/// The tag pairs' offsets' fitted σ (with the anchors held) from which a walk calls for offsets in the
/// anchors' pairs too (metres). Without delays (the paper's noise model) a 10 s walk's tag pairs still
/// fit offsets from their noise alone, of σ 1.9 cm in the median take (1–4 cm); with delays of σ 4 cm
/// (the realistic model) every take reaches the ceiling.
const DELAYED_RADIOS_SIGMA_M: f64 = 0.03;
/// Most Gauss–Newton iterations, each followed by an update of the offsets' prior σ.
const MAX_ITERATIONS: usize = 40;

/// Longest lag the noise's correlation over frames is measured to, frames.
const MAX_LAG: usize = 12;

/// How many frames' worth one range counts for less, given its noise's correlation over frames (radios
/// average their ranges): `1 + 2 Σ ρ(lag)` over the lags before the first uncorrelated one, pooled over
/// `series` (each a pair's residuals, in order, by frame index).
pub(crate) fn correlation_factor(series: &[Vec<(usize, f64)>]) -> f64 {
    let energy: f64 = series.iter().flatten().map(|(_, r)| r * r).sum();
    let count: usize = series.iter().map(Vec::len).sum();
    if energy <= 0.0 || count == 0 {
        return 1.0;
    }
    let mut factor = 1.0;
    for lag in 1..=MAX_LAG {
        let (mut sum, mut pairs) = (0.0, 0usize);
        for s in series {
            for (k, &(f, r)) in s.iter().enumerate() {
                for &(g, q) in &s[k + 1..] {
                    if g - f > lag {
                        break;
                    }
                    if g - f == lag {
                        sum += r * q;
                        pairs += 1;
                    }
                }
            }
        }
        if pairs == 0 {
            break;
        }
        let rho = (sum / pairs as f64) / (energy / count as f64);
        if rho <= 0.05 {
            break;
        }
        factor += 2.0 * rho;
    }
    factor.min(20.0)
}

/// One range in a frame: between two tags (frame slots) or a tag and an anchor, and its offset's column.
#[derive(Clone)]
struct Measurement {
    slot: usize,
    other: Other,
    range_m: f64,
    offset_col: usize,
}

#[derive(Clone)]
enum Other {
    Anchor(usize),
    Tag(usize),
}

/// A frame: its tags' positions (by slot) and its ranges.
#[derive(Clone)]
struct Frame {
    positions: Vec<DVec3>,
    measurements: Vec<Measurement>,
}

/// The global unknowns: the anchors' free coordinates ([`free_coordinates`]), then one offset per pair.
struct Layout {
    free: Vec<(usize, usize)>,
}

impl Layout {
    fn new(anchors: usize) -> Self {
        Self {
            free: free_coordinates(anchors),
        }
    }

    fn col(&self, anchor: usize, axis: usize) -> Option<usize> {
        self.free.iter().position(|&f| f == (anchor, axis))
    }

    fn anchors(&self, base: &[DVec3], g: &[f64]) -> Vec<DVec3> {
        let mut pos = base.to_vec();
        for (&(k, axis), v) in self.free.iter().zip(g) {
            pos[k][axis] = *v;
        }
        pos
    }
}

/// What a walk's fit did with the anchors.
pub(crate) enum Refinement {
    /// Moved them here.
    Moved(Vec<DVec3>),
    /// Left them where their own ranges placed them: three anchors between which the walk called for no
    /// offsets. Those three ranges fix the triangle, and each tag's three ranges fix its place in every
    /// frame, so only the tags' ranges to each other could show the triangle wrong, and they are noisier
    /// (docs/measurements.md, "Setup from the ranges").
    Kept,
}

/// Refines `start` (the anchors as their own ranges placed them) by the tags' ranges; what the fit did
/// with them and what the walk showed.
pub(crate) fn refine_by_walk(
    start: &[DVec3],
    pairs: &[AnchorPairRange],
    walk: &TagRanges<'_>,
    opts: &WalkSettings,
) -> Result<(Refinement, WalkSummary), NoWalk> {
    let n = start.len();
    let layout = Layout::new(n);
    // Offsets: the anchor pairs' first, then each tag series'.
    let series: Vec<PairSeries<'_>> = walk.series.iter().collect();
    let offset0 = layout.free.len();
    let series_col = |k: usize| offset0 + pairs.len() + k;
    let m = offset0 + pairs.len() + series.len();
    let mut frames = build_frames(start, walk, &series, opts.frame_s, series_col);
    let needed = (opts.min_walk_s / opts.frame_s).ceil() as usize;
    if frames.len() < needed.max(1) {
        return Err(NoWalk::TooShort {
            seconds: frames.len() as f64 * opts.frame_s,
        });
    }
    let mut g0 = vec![0.0; m];
    for (c, &(k, axis)) in layout.free.iter().enumerate() {
        g0[c] = start[k][axis];
    }
    let sigma_a =
        median_of(&mut pairs.iter().map(|p| p.spread_m).collect::<Vec<_>>()).max(MIN_SIGMA_M);
    let pair_correlation = match pairs.is_empty() {
        true => 1.0,
        false => median_of(&mut pairs.iter().map(|p| p.correlation).collect::<Vec<_>>()),
    };
    let setting = Setting {
        base: start,
        layout: &layout,
        pairs,
        pair_var: sigma_a.powi(2) * pair_correlation,
        offsets: offset0..m,
        initial_offset_sigma: opts.pair_offset_m.max(MIN_OFFSET_SIGMA_M),
    };
    // The anchors' own pairs get offsets only where the walk calls for them: fitted with the anchors
    // held where their own ranges put them, the tags' pairs must need offsets of σ at least
    // `DELAYED_RADIOS_SIGMA_M` to explain it (radios with antenna delays, which the anchors share, or a
    // triangle misplaced by them). Otherwise fitting the anchors' offsets from a walk's noisier ranges
    // would only loosen the triangle their own ranges fix well. The fit with them starts from the one
    // without: started afresh it often settled short of it.
    let fit_without = setting.fit(g0, &mut frames, false);
    let anchor_offsets = !pairs.is_empty() && fit_without.prior_sigma[1] >= DELAYED_RADIOS_SIGMA_M;
    let fit = match anchor_offsets {
        true => setting.fit(fit_without.g.clone(), &mut frames, true),
        false => fit_without,
    };
    let Fit {
        g,
        sigma_t,
        prior_sigma,
        ..
    } = fit;

    let mut anchors = layout.anchors(start, &g);
    // The gauge puts anchor 2 on the +Z side (as the anchors' own fit does).
    if anchors[2].z < 0.0 {
        anchors.iter_mut().for_each(|p| p.z = -p.z);
    }
    let mut residual_sq = vec![(0.0, 0usize); n];
    let mut downweighted = 0usize;
    let mut ranges = 0usize;
    for f in &frames {
        for me in &f.measurements {
            let r = residual(&f.positions, &anchors, me, &g);
            ranges += 1;
            downweighted += usize::from(r.abs() > HUBER_SIGMAS * sigma_t);
            if let Other::Anchor(a) = me.other {
                residual_sq[a].0 += r * r;
                residual_sq[a].1 += 1;
            }
        }
    }
    let centres: Vec<DVec3> = frames
        .iter()
        .map(|f| f.positions.iter().copied().sum::<DVec3>() / f.positions.len() as f64)
        .collect();
    let (lo, hi) = centres.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(lo, hi), c| (lo.min(*c), hi.max(*c)),
    );
    let summary = WalkSummary {
        tags: walk.tags,
        frames: frames.len(),
        ranges,
        downweighted_share: downweighted as f64 / ranges.max(1) as f64,
        range_sigma_m: sigma_t,
        anchor_offset_sigma_m: if anchor_offsets { prior_sigma[0] } else { 0.0 },
        tag_offset_sigma_m: prior_sigma[1],
        extent_m: DVec3::new(hi.x - lo.x, 0.0, hi.z - lo.z).length(),
        anchor_residuals_m: residual_sq
            .iter()
            .map(|&(s, c)| (c > 0).then(|| (s / c as f64).sqrt()))
            .collect(),
        moved_m: anchors
            .iter()
            .zip(start)
            .map(|(a, b)| (*a - *b).length())
            .collect(),
    };
    let refinement = match n == 3 && !anchor_offsets {
        true => Refinement::Kept,
        false => Refinement::Moved(anchors),
    };
    Ok((refinement, summary))
}

/// The residual of one of a frame's ranges: measured − fitted (the fitted distance and its pair's offset).
fn residual(positions: &[DVec3], anchors: &[DVec3], me: &Measurement, g: &[f64]) -> f64 {
    let p = positions[me.slot];
    let q = match me.other {
        Other::Anchor(a) => anchors[a],
        Other::Tag(s) => positions[s],
    };
    me.range_m - ((p - q).length() + g[me.offset_col])
}

/// The tag ranges' robust σ at `g` (1.4826 × the median absolute residual) and the variance one range
/// counts for: σ² × the [`correlation_factor`] of the residuals (clipped at the loss's threshold).
fn tag_scale(base: &[DVec3], layout: &Layout, g: &[f64], frames: &[Frame]) -> (f64, f64) {
    let anchors = layout.anchors(base, g);
    let mut by_series: BTreeMap<usize, Vec<(usize, f64)>> = BTreeMap::new();
    let mut magnitudes = Vec::new();
    for (fi, f) in frames.iter().enumerate() {
        for me in &f.measurements {
            let r = residual(&f.positions, &anchors, me, g);
            magnitudes.push(r.abs());
            by_series.entry(me.offset_col).or_default().push((fi, r));
        }
    }
    let sigma = (1.4826 * median_of(&mut magnitudes)).max(MIN_SIGMA_M);
    let k = HUBER_SIGMAS * sigma;
    let clipped: Vec<Vec<(usize, f64)>> = by_series
        .into_values()
        .map(|s| s.into_iter().map(|(f, r)| (f, r.clamp(-k, k))).collect())
        .collect();
    (sigma, sigma.powi(2) * correlation_factor(&clipped))
}

/// Each frame's tags and ranges: every pair's samples interpolated at the frame's time, the tags with
/// ranges to three anchors or more, placed by their anchor ranges (from where they were the frame before).
fn build_frames(
    anchors: &[DVec3],
    walk: &TagRanges<'_>,
    series: &[PairSeries<'_>],
    frame_s: f64,
    series_col: impl Fn(usize) -> usize,
) -> Vec<Frame> {
    let sorted: Vec<Vec<(f64, f64)>> = series
        .iter()
        .map(|(_, s)| {
            let mut s = s.to_vec();
            s.sort_by(|a, b| a.0.total_cmp(&b.0));
            s
        })
        .collect();
    let (t0, t1) = sorted
        .iter()
        .flat_map(|s| s.first().into_iter().chain(s.last()))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(t, _)| {
            (lo.min(t), hi.max(t))
        });
    if t1 <= t0 {
        return Vec::new();
    }
    let count = ((t1 - t0) / frame_s).floor() as usize + 1;
    let stride = count.div_ceil(MAX_FRAMES).max(1);
    let max_gap = MAX_GAP_FRAMES * frame_s;
    let at = |s: &[(f64, f64)], t: f64| -> Option<f64> {
        let i = s.partition_point(|&(u, _)| u < t);
        if i < s.len() && s[i].0 == t {
            return Some(s[i].1);
        }
        let (lo, hi) = (s.get(i.checked_sub(1)?)?, s.get(i)?);
        (hi.0 - lo.0 <= max_gap).then(|| lo.1 + (hi.1 - lo.1) * (t - lo.0) / (hi.0 - lo.0))
    };
    let na = walk.anchors;
    let centroid = anchors.iter().copied().sum::<DVec3>() / anchors.len() as f64;
    let mut last: Vec<DVec3> = vec![centroid + DVec3::Y; walk.tags];
    let mut frames = Vec::new();
    for k in (0..count).step_by(stride) {
        let t = t0 + k as f64 * frame_s;
        let values: Vec<Option<f64>> = sorted.iter().map(|s| at(s, t)).collect();
        // Each tag's anchor ranges in this frame.
        let mut to_anchors: Vec<Vec<(usize, f64, usize)>> = vec![Vec::new(); walk.tags];
        for (c, (&&(a, b), v)) in series.iter().map(|(k, _)| k).zip(&values).enumerate() {
            if let (Some(v), true) = (v, a < na && b >= na) {
                to_anchors[b - na].push((a, *v, c));
            }
        }
        let tags: Vec<usize> = (0..walk.tags)
            .filter(|&tg| to_anchors[tg].len() >= 3)
            .collect();
        if tags.is_empty() {
            continue;
        }
        let slot_of = |tag: usize| tags.iter().position(|&x| x == tag);
        let mut measurements = Vec::new();
        let mut positions = Vec::with_capacity(tags.len());
        for (slot, &tg) in tags.iter().enumerate() {
            let p = multilaterate(anchors, &to_anchors[tg], last[tg]);
            last[tg] = p;
            positions.push(p);
            for &(a, v, c) in &to_anchors[tg] {
                measurements.push(Measurement {
                    slot,
                    other: Other::Anchor(a),
                    range_m: v,
                    offset_col: series_col(c),
                });
            }
        }
        for (c, (&&(a, b), v)) in series.iter().map(|(k, _)| k).zip(&values).enumerate() {
            let (Some(v), true) = (v, a >= na) else {
                continue;
            };
            if let (Some(sa), Some(sb)) = (slot_of(a - na), slot_of(b - na)) {
                measurements.push(Measurement {
                    slot: sa,
                    other: Other::Tag(sb),
                    range_m: *v,
                    offset_col: series_col(c),
                });
            }
        }
        frames.push(Frame {
            positions,
            measurements,
        });
    }
    frames
}

/// A point from its ranges to anchors, by damped Gauss–Newton from `start`.
fn multilaterate(anchors: &[DVec3], ranges: &[(usize, f64, usize)], start: DVec3) -> DVec3 {
    let mut p = start;
    for _ in 0..15 {
        let mut h = glam::DMat3::ZERO;
        let mut b = DVec3::ZERO;
        for &(a, d, _) in ranges {
            let diff = p - anchors[a];
            let len = diff.length().max(1e-9);
            let u = diff / len;
            h += outer(u, u);
            b += u * (d - len);
        }
        h += glam::DMat3::from_diagonal(DVec3::splat(1e-3));
        let step = h.inverse() * b;
        if !step.is_finite() {
            break;
        }
        p += step;
        if step.length() < 1e-6 {
            break;
        }
    }
    p
}

/// What the fit is of: the anchors as their own ranges placed them, the anchor pairs, the unknowns'
/// layout.
struct Setting<'a> {
    base: &'a [DVec3],
    layout: &'a Layout,
    pairs: &'a [AnchorPairRange],
    /// Variance of one anchor pair sample, with its correlation.
    pair_var: f64,
    offsets: std::ops::Range<usize>,
    initial_offset_sigma: f64,
}

/// A fit's result.
struct Fit {
    g: Vec<f64>,
    /// The tag ranges' robust σ at the end.
    sigma_t: f64,
    /// The offsets' prior σ: the anchor pairs', the tag pairs'.
    prior_sigma: [f64; 2],
}

impl Setting<'_> {
    fn problem(&self, sigma_t: f64, tag_var: f64, prior_sigma: [f64; 2]) -> Problem<'_> {
        Problem {
            setting: self,
            sigma_t,
            tag_var,
            prior_sigma,
        }
    }

    /// Fits from `g` and the frames' positions (which it moves), with the anchor pairs' offsets or with
    /// them held at 0.
    fn fit(&self, mut g: Vec<f64>, frames: &mut [Frame], anchor_offsets: bool) -> Fit {
        let m = g.len();
        let (start, layout) = (self.base, self.layout);
        let pairs_end = self.offsets.start + self.pairs.len();
        let groups = [self.offsets.start..pairs_end, pairs_end..m];
        let mut prior_sigma = [
            if anchor_offsets {
                self.initial_offset_sigma
            } else {
                NO_OFFSET_SIGMA_M
            },
            self.initial_offset_sigma,
        ];
        let mut sigma_t = MIN_SIGMA_M;
        for _ in 0..MAX_ITERATIONS {
            let tag_var;
            (sigma_t, tag_var) = tag_scale(start, layout, &g, frames);
            let problem = self.problem(sigma_t, tag_var, prior_sigma);
            let Some(Step {
                global: step_g,
                frames: steps_x,
                reduced: s_matrix,
            }) = problem.step(&g, frames, m)
            else {
                break;
            };
            // A step that does not lower the cost is halved, up to five times.
            let before = problem.cost(&g, frames);
            let mut alpha = 1.0;
            let mut accepted = false;
            for _ in 0..6 {
                let trial_g: Vec<f64> = g.iter().zip(&step_g).map(|(v, d)| v + alpha * d).collect();
                let trial_x: Vec<Vec<DVec3>> = frames
                    .iter()
                    .zip(&steps_x)
                    .map(|(f, dx)| {
                        f.positions
                            .iter()
                            .zip(dx)
                            .map(|(p, d)| *p + *d * alpha)
                            .collect()
                    })
                    .collect();
                if problem.cost_with(&trial_g, frames, Some(&trial_x)) < before {
                    g = trial_g;
                    for (f, x) in frames.iter_mut().zip(trial_x) {
                        f.positions = x;
                    }
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            let moved = step_g.iter().map(|d| (alpha * d).abs()).fold(0.0, f64::max);
            // The offsets' prior σ from their fitted values and posterior variances (the expectation–
            // maximisation step for a variance).
            let Some(chol) = Cholesky::factor(&s_matrix, m) else {
                break;
            };
            let mut settled = true;
            for (k, (group, sigma)) in groups.iter().zip(&mut prior_sigma).enumerate() {
                if group.is_empty() || (k == 0 && !anchor_offsets) {
                    continue;
                }
                let mut total = 0.0;
                for c in group.clone() {
                    let mut e = vec![0.0; m];
                    e[c] = 1.0;
                    let variance = chol.solve(&e).map_or(0.0, |x| x[c]);
                    total += g[c] * g[c] + variance;
                }
                let next = (total / group.len() as f64)
                    .sqrt()
                    .clamp(MIN_OFFSET_SIGMA_M, MAX_OFFSET_SIGMA_M);
                settled &= (next - *sigma).abs() < 0.02 * *sigma;
                *sigma = next;
            }
            if !accepted || (moved < 1e-5 && settled) {
                break;
            }
        }
        Fit {
            g,
            sigma_t,
            prior_sigma,
        }
    }
}

/// A Gauss–Newton step.
struct Step {
    /// Of the global unknowns.
    global: Vec<f64>,
    /// Of each frame's tags.
    frames: Vec<Vec<DVec3>>,
    /// The reduced normal matrix of the global unknowns it was solved with (their inverse covariance).
    reduced: Vec<f64>,
}

/// The weighted least-squares problem at one iteration's σ.
struct Problem<'a> {
    setting: &'a Setting<'a>,
    /// The tag ranges' robust σ (the Huber scale).
    sigma_t: f64,
    /// Variance of one tag range, with its correlation.
    tag_var: f64,
    /// The offsets' prior σ: the anchor pairs', the tag pairs'.
    prior_sigma: [f64; 2],
}

impl Problem<'_> {
    /// The prior σ of offset column `col`.
    fn prior_of(&self, col: usize) -> f64 {
        self.prior_sigma[usize::from(col >= self.setting.offsets.start + self.setting.pairs.len())]
    }

    fn huber_k(&self) -> f64 {
        HUBER_SIGMAS * self.sigma_t
    }

    fn cost(&self, g: &[f64], frames: &[Frame]) -> f64 {
        self.cost_with(g, frames, None)
    }

    /// The robust cost at `g` and the frames' positions (or `positions` in their place).
    fn cost_with(&self, g: &[f64], frames: &[Frame], positions: Option<&[Vec<DVec3>]>) -> f64 {
        let anchors = self.setting.layout.anchors(self.setting.base, g);
        let k = self.huber_k();
        let mut c = 0.0;
        for (fi, f) in frames.iter().enumerate() {
            let pos = positions.map_or(f.positions.as_slice(), |p| p[fi].as_slice());
            for me in &f.measurements {
                c += range_loss(residual(pos, &anchors, me, g), k) / self.tag_var;
            }
        }
        for (pk, p) in self.setting.pairs.iter().enumerate() {
            let r = p.range_m
                - ((anchors[p.i] - anchors[p.j]).length() + g[self.setting.offsets.start + pk]);
            c += 0.5 * p.samples as f64 * r * r / self.setting.pair_var;
        }
        c + self
            .setting
            .offsets
            .clone()
            .map(|col| 0.5 * g[col] * g[col] / self.prior_of(col).powi(2))
            .sum::<f64>()
    }

    /// The Gauss–Newton step; `None` where the normal equations are singular.
    fn step(&self, g: &[f64], frames: &[Frame], m: usize) -> Option<Step> {
        let anchors = self.setting.layout.anchors(self.setting.base, g);
        let mut s = vec![0.0; m * m];
        let mut rhs = vec![0.0; m];
        let anchor_cols = |a: usize| [0, 1, 2].map(|axis| self.setting.layout.col(a, axis));
        // The anchor pairs' ranges.
        for (pk, p) in self.setting.pairs.iter().enumerate() {
            let diff = anchors[p.i] - anchors[p.j];
            let len = diff.length().max(1e-9);
            let u = diff / len;
            let col_b = self.setting.offsets.start + pk;
            let r = p.range_m - (len + g[col_b]);
            let w = p.samples as f64 / self.setting.pair_var;
            let mut jg: Vec<(usize, f64)> = vec![(col_b, 1.0)];
            for axis in 0..3 {
                if let Some(c) = anchor_cols(p.i)[axis] {
                    jg.push((c, u[axis]));
                }
                if let Some(c) = anchor_cols(p.j)[axis] {
                    jg.push((c, -u[axis]));
                }
            }
            for &(a, va) in &jg {
                rhs[a] += w * va * r;
                for &(b, vb) in &jg {
                    s[a * m + b] += w * va * vb;
                }
            }
        }
        for col in self.setting.offsets.clone() {
            s[col * m + col] += 1.0 / self.prior_of(col).powi(2);
            rhs[col] -= g[col] / self.prior_of(col).powi(2);
        }

        // Each frame: its own block, eliminated.
        let k = self.huber_k();
        let mut eliminated = Vec::with_capacity(frames.len());
        for f in frames {
            let nf = 3 * f.positions.len();
            let mut hff = vec![0.0; nf * nf];
            let mut bf = vec![0.0; nf];
            // The frame's coupling to the global unknowns, by column.
            let mut hfg: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
            for me in &f.measurements {
                let p = f.positions[me.slot];
                let (q, other_slot, anchor) = match me.other {
                    Other::Anchor(a) => (anchors[a], None, Some(a)),
                    Other::Tag(t) => (f.positions[t], Some(t), None),
                };
                let diff = p - q;
                let len = diff.length().max(1e-9);
                let u = diff / len;
                let r = me.range_m - (len + g[me.offset_col]);
                let w = range_weight(r, k) / self.tag_var;
                let mut jf: Vec<(usize, f64)> =
                    (0..3).map(|ax| (3 * me.slot + ax, u[ax])).collect();
                if let Some(t) = other_slot {
                    jf.extend((0..3).map(|ax| (3 * t + ax, -u[ax])));
                }
                let mut jg: Vec<(usize, f64)> = vec![(me.offset_col, 1.0)];
                if let Some(a) = anchor {
                    for axis in 0..3 {
                        if let Some(c) = anchor_cols(a)[axis] {
                            jg.push((c, -u[axis]));
                        }
                    }
                }
                for &(a, va) in &jf {
                    bf[a] += w * va * r;
                    for &(b, vb) in &jf {
                        hff[a * nf + b] += w * va * vb;
                    }
                    for &(c, vc) in &jg {
                        hfg.entry(c).or_insert_with(|| vec![0.0; nf])[a] += w * va * vc;
                    }
                }
                for &(a, va) in &jg {
                    rhs[a] += w * va * r;
                    for &(b, vb) in &jg {
                        s[a * m + b] += w * va * vb;
                    }
                }
            }
            // A tag in the anchors' plane has no height gradient: a faint prior keeps the block solvable.
            for d in 0..nf {
                hff[d * nf + d] += 1e-6 / self.tag_var;
            }
            let chol = Cholesky::factor(&hff, nf)?;
            let cols: Vec<usize> = hfg.keys().copied().collect();
            let z: Vec<Vec<f64>> = cols
                .iter()
                .map(|c| chol.solve(&hfg[c]))
                .collect::<Option<_>>()?;
            let zb = chol.solve(&bf)?;
            for &ca in &cols {
                let ha = &hfg[&ca];
                rhs[ca] -= dot(ha, &zb);
                for (ib, &cb) in cols.iter().enumerate() {
                    s[ca * m + cb] -= dot(ha, &z[ib]);
                }
            }
            eliminated.push((chol, hfg, bf));
        }
        // Faint damping keeps an anchor no range reaches (and its pairs' offsets) solvable.
        let mut damped = s.clone();
        for d in 0..m {
            damped[d * m + d] += 1e-9 * (1.0 + s[d * m + d]);
        }
        let step_g = Cholesky::factor(&damped, m)?.solve(&rhs)?;
        let mut steps_x = Vec::with_capacity(frames.len());
        for (chol, hfg, mut bf) in eliminated {
            for (c, h) in &hfg {
                for (b, v) in bf.iter_mut().zip(h) {
                    *b -= v * step_g[*c];
                }
            }
            let dx = chol.solve(&bf)?;
            steps_x.push(dx.chunks(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect());
        }
        Some(Step {
            global: step_g,
            frames: steps_x,
            reduced: s,
        })
    }
}

/// The robust loss of a tag range's residual `r` (measured − fitted) at threshold `k`: quadratic within
/// it, Huber's linear growth below it, and a logarithmic one above it, since a body or a wall in the path
/// only ever lengthens a range (non-line-of-sight) and such ranges should pull the fit least.
fn range_loss(r: f64, k: f64) -> f64 {
    if r.abs() <= k {
        0.5 * r * r
    } else if r < 0.0 {
        k * (-r - 0.5 * k)
    } else {
        0.5 * k * k * (1.0 + 2.0 * (r / k).ln())
    }
}

/// The iteratively reweighted least-squares weight of [`range_loss`] (its derivative over `r`).
fn range_weight(r: f64, k: f64) -> f64 {
    if r.abs() <= k {
        1.0
    } else if r < 0.0 {
        k / -r
    } else {
        (k / r).powi(2)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use crate::calibrate::survey::{AnchorSurvey, MAX_SURVEY_TAGS, SurveyOptions, WalkOutcome};
    use crate::sim::rng::Rng;
    use glam::DVec3;

    /// Three floor anchors 3 m apart and one lifted 2 m.
    fn anchors() -> Vec<DVec3> {
        vec![
            DVec3::ZERO,
            DVec3::new(3.0, 0.0, 0.0),
            DVec3::new(0.0, 0.0, 3.0),
            DVec3::new(3.0, 2.0, 3.0),
        ]
    }

    /// Tag `tag` (a head, a wrist, a foot) at `t` seconds of a walk around a circle through the anchors
    /// (once around in 10.5 s).
    fn tag_at(tag: usize, t: f64) -> DVec3 {
        let heading = 0.6 * t;
        let centre = DVec3::new(1.5 + 1.2 * heading.cos(), 0.0, 1.5 + 1.2 * heading.sin());
        let swing = (2.0 * std::f64::consts::PI * t).sin();
        match tag {
            0 => centre + DVec3::new(0.0, 1.65, 0.0),
            1 => centre + DVec3::new(0.25 * swing, 0.9 + 0.1 * swing, 0.2),
            _ => centre + DVec3::new(-0.2 * swing, 0.08 + 0.08 * swing.max(0.0), -0.1),
        }
    }

    /// A survey of `anchors()` whose every sample reads `offset(pair)` long, the anchors ranging each other
    /// and, for `walk_s` seconds, the tags ranging the anchors and each other, all at 30 Hz.
    fn surveyed(walk_s: f64, offset: impl FnMut(usize) -> f64) -> AnchorSurvey {
        surveyed_over(&anchors(), walk_s, offset)
    }

    /// The same for the anchors at `truth`.
    fn surveyed_over(
        truth: &[DVec3],
        walk_s: f64,
        mut offset: impl FnMut(usize) -> f64,
    ) -> AnchorSurvey {
        let n = truth.len();
        let names: Vec<String> = (0..n).map(|k| format!("a{k}")).collect();
        let tags: Vec<String> = (0..3).map(|k| format!("tag{k}")).collect();
        let mut s = AnchorSurvey::new(names.clone());
        let mut pair = 0;
        for i in 0..n {
            for j in i + 1..n {
                for f in 0..300 {
                    let d = (truth[i] - truth[j]).length() + offset(pair);
                    s.add(f as f64 / 30.0, &names[i], &names[j], d);
                }
                pair += 1;
            }
        }
        for f in 0..(walk_s * 30.0) as usize {
            let t = f as f64 / 30.0;
            let mut pair = 100;
            for a in 0..3 {
                for (k, anchor) in truth.iter().enumerate() {
                    let d = (tag_at(a, t) - *anchor).length() + offset(pair);
                    assert!(s.add(t, &tags[a], &names[k], d));
                    pair += 1;
                }
                for b in a + 1..3 {
                    let d = (tag_at(a, t) - tag_at(b, t)).length() + offset(pair);
                    assert!(s.add(t, &tags[a], &tags[b], d));
                    pair += 1;
                }
            }
        }
        s
    }

    fn worst_error(s: &AnchorSurvey) -> (f64, WalkOutcome) {
        worst_error_over(s, &anchors())
    }

    fn worst_error_over(s: &AnchorSurvey, truth: &[DVec3]) -> (f64, WalkOutcome) {
        let r = s.solve(&SurveyOptions::default()).unwrap();
        let worst = r
            .anchors
            .iter()
            .zip(truth)
            .map(|(a, t)| (a.position - *t).length())
            .fold(0.0, f64::max);
        (worst, r.walk)
    }

    #[test]
    fn a_walk_tells_each_pairs_offset_from_the_anchors_places() {
        // Antenna delays of up to ±6 cm on every pair, which the anchors' own ranges cannot show.
        let offset = |pair: usize| 0.06 * ((pair as f64 * 2.39).sin());
        let (alone, outcome) = worst_error(&surveyed(0.0, offset));
        assert_eq!(outcome, WalkOutcome::NoTags);
        let (walked, outcome) = worst_error(&surveyed(10.0, offset));
        let WalkOutcome::Refined(summary) = outcome else {
            panic!("the walk did not refine the survey: {outcome:?}");
        };
        assert!(
            alone > 0.08 && walked < 0.02,
            "worst anchor {alone} m off by its own ranges, {walked} m with the walk"
        );
        assert_eq!((summary.tags, summary.anchor_residuals_m.len()), (3, 4));
        assert!(summary.extent_m > 2.0, "{summary:?}");
        assert!(summary.anchor_offset_sigma_m > 0.02, "{summary:?}");
    }

    #[test]
    fn radios_without_offsets_get_none_between_anchors() {
        let mut rng = Rng::stream(5, 1);
        // Half-centimetre noise and no offsets: the anchors' own triangle stands as it is.
        let (walked, outcome) = worst_error(&surveyed(10.0, |_| 0.005 * rng.normal()));
        let WalkOutcome::Refined(summary) = outcome else {
            panic!("{outcome:?}");
        };
        assert_eq!(summary.anchor_offset_sigma_m, 0.0, "{summary:?}");
        assert!(walked < 0.01, "{walked}");
    }

    #[test]
    fn three_anchors_keep_their_own_triangle_unless_the_walk_finds_offsets_in_it() {
        let three = &anchors()[..3];
        // No offsets: the walk's fit is not used, and the anchors stand where their own ranges put them.
        let noise = |seed| {
            let mut rng = Rng::stream(seed, 1);
            move |_: usize| 0.005 * rng.normal()
        };
        let alone = surveyed_over(three, 0.0, noise(7))
            .solve(&SurveyOptions::default())
            .unwrap();
        let walked = surveyed_over(three, 10.0, noise(7))
            .solve(&SurveyOptions::default())
            .unwrap();
        let WalkOutcome::Kept(summary) = &walked.walk else {
            panic!("{:?}", walked.walk);
        };
        assert_eq!(summary.anchor_offset_sigma_m, 0.0, "{summary:?}");
        assert_eq!(walked.anchors, alone.anchors);
        // Antenna delays between the anchors (8 cm, −6 cm, 10 cm): the tags' ranges to each other do not
        // fit the triangle they make, the walk finds them, and its fit is used.
        let offset = |pair: usize| [0.08, -0.06, 0.1].get(pair).copied().unwrap_or(0.0);
        let (alone, _) = worst_error_over(&surveyed_over(three, 0.0, offset), three);
        let (walked, outcome) = worst_error_over(&surveyed_over(three, 10.0, offset), three);
        assert!(matches!(outcome, WalkOutcome::Refined(_)), "{outcome:?}");
        assert!(
            alone > 0.04 && walked < 0.02,
            "worst anchor {alone} m off by its own ranges, {walked} m with the walk"
        );
    }

    #[test]
    fn a_walk_too_short_leaves_the_survey_to_the_anchors_ranges() {
        let offset = |pair: usize| 0.03 * ((pair as f64 * 1.7).cos());
        let alone = surveyed(0.0, offset)
            .solve(&SurveyOptions::default())
            .unwrap();
        let short = surveyed(1.0, offset)
            .solve(&SurveyOptions::default())
            .unwrap();
        let WalkOutcome::TooShort { seconds } = short.walk else {
            panic!("{:?}", short.walk);
        };
        assert!(seconds > 0.5 && seconds < 1.1, "{seconds}");
        assert_eq!(short.anchors, alone.anchors);
    }

    #[test]
    fn a_flood_of_tag_ids_is_bounded_and_counted() {
        let mut s = AnchorSurvey::new(vec!["a0".into(), "a1".into(), "a2".into()]);
        for k in 0..MAX_SURVEY_TAGS + 8 {
            s.add(0.0, &format!("forged{k}"), "a0", 2.0);
        }
        assert_eq!(s.tags().len(), MAX_SURVEY_TAGS);
        assert_eq!(s.ignored(), 8);
    }

    #[test]
    fn correlated_noise_counts_for_less() {
        let mut rng = Rng::stream(3, 0);
        let white: Vec<f64> = (0..4000).map(|_| rng.normal()).collect();
        // The paper's noise: a centred mean over five draws.
        let averaged: Vec<(usize, f64)> = (0..white.len() - 5)
            .map(|k| (k, white[k..k + 5].iter().sum::<f64>() / 5.0))
            .collect();
        let white: Vec<(usize, f64)> = white.into_iter().enumerate().collect();
        let f_white = super::correlation_factor(&[white]);
        let f_averaged = super::correlation_factor(&[averaged]);
        assert!(f_white < 1.2, "{f_white}");
        assert!((4.0..6.0).contains(&f_averaged), "{f_averaged}");
    }
}
