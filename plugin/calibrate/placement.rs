//! The placement check: a few seconds of the performer standing still — upright, arms hanging at the
//! sides, feet about hip-width apart — tell whether the tags sit where the capture setup says.
//!
//! From every pair's ranges over the check:
//! - **dead links**: a pair with under [`PlacementOptions::dead_share`] of the median pair's samples;
//! - **swapped tags**: the sites placed from the mean ranges must stand as a body does — the head the
//!   highest, the feet (or knees) the two lowest, the pelvis nearest the body's axis, each wrist on the
//!   side of its foot. A site that another tag's place fits better is named with that tag's site; a wrist
//!   pair on the wrong side of the foot pair says that one of the two pairs is crossed (which one, only
//!   the assignment's prompt, a raised hand and a lifted knee, can tell);
//! - **a tag off its place** (slid along its limb): the body is nearly symmetric, so the left and right
//!   wrists (and feet) are about as far from the head and the other tags. The vertical part of that
//!   asymmetry beyond [`PlacementOptions::wrist_shift_m`] or [`PlacementOptions::lower_shift_m`] names the
//!   pair: for the wrists, half the difference of their asymmetries to the lower pair and to the head and
//!   the pelvis (a wrist slid up its forearm comes nearer the head and goes further from the feet; an arm
//!   held further out goes further from both); for the lower pair, their mean asymmetry to the head, the
//!   pelvis and the wrists, which stand above them;
//! - **loose tags**: a tag whose ranges to the other tags and the anchors move over time (the scatter of
//!   their 0.2 s means beyond what the scatter within each bin accounts for, as an RMS over its lines)
//!   [`PlacementOptions::loose_ratio`] times more than the other tags' do, and by more than
//!   [`PlacementOptions::loose_m`]. Standing still, a body hardly moves its tags against each other; a
//!   tag swinging on its strap does. Lines the radios report weak
//!   ([`PlacementOptions::weak_link_quality`]) are left out: they run through the body and read long by
//!   an amount the body's sway moves. Noise correlated over several samples (the paper's) looks like
//!   motion too, which hides all but large swings.
//!
//! Site–site ranges carry most of the evidence: they do not depend on where the anchors are, and a
//! standing body keeps them constant.

use crate::skeleton::{Anchors, SensorLayout};
use crate::solve::multilateration::{Multilateration, place_sites};
use glam::DVec3;

/// Width of the bins whose means the loose-tag test follows over time, seconds.
const MOTION_BIN_S: f64 = 0.2;

/// Thresholds of the check.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacementOptions {
    /// A pair with fewer samples than this share of the median pair's is dead.
    pub dead_share: f64,
    /// Height margin by which the head must top, and the lower pair undercut, every other tag, metres.
    pub height_margin_m: f64,
    /// Left–right asymmetry of the wrists (vertical part) that marks one off its place, metres.
    pub wrist_shift_m: f64,
    /// The same for the lower pair (feet or knees), metres: larger, since the lines that show it (to the
    /// head, the pelvis and the wrists) run through or along the body and read long by amounts a standing
    /// check cannot tell from the body's shape.
    pub lower_shift_m: f64,
    /// Lines whose mean reported link quality is below this run through the body (a weak first path): the
    /// loose-tag test leaves them out of a tag's motion where at least three of its lines are clear, since
    /// the body's sway moves such a line's excess length too.
    pub weak_link_quality: f32,
    /// How many times more a loose tag's ranges move than the other tags' (median).
    pub loose_ratio: f64,
    /// ... and by at least this much more, metres (standard deviation of the motion).
    pub loose_m: f64,
    /// Shortest check, seconds.
    pub min_seconds: f64,
}

impl Default for PlacementOptions {
    fn default() -> Self {
        Self {
            dead_share: 0.2,
            height_margin_m: 0.1,
            wrist_shift_m: 0.08,
            lower_shift_m: 0.10,
            weak_link_quality: 0.9,
            loose_ratio: 1.8,
            loose_m: 0.015,
            min_seconds: 2.0,
        }
    }
}

/// Why the check could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlacementError {
    /// The layout is not a human one with pelvis, head, wrists and feet or knees.
    #[error(
        "the placement check knows the human layouts `feet` and `knees` (pelvis, head, wrists, feet or knees), not `{0}`"
    )]
    UnsupportedLayout(String),
    /// Another number of tag ids than the layout has sites.
    #[error("the layout has {expected} sites, the setup names {got} tags")]
    TagCount {
        /// Sites in the layout.
        expected: usize,
        /// Tags given.
        got: usize,
    },
    /// Too short a check.
    #[error("{seconds:.1} s of ranges; the check needs at least {needed:.1} s of standing still")]
    TooShort {
        /// Seconds received.
        seconds: f64,
        /// Seconds needed.
        needed: f64,
    },
}

/// One thing the check found wrong.
#[derive(Clone, Debug, PartialEq)]
pub enum Finding {
    /// A pair of devices that (almost) never ranged each other.
    DeadLink {
        /// Its two device ids (a tag and a tag, or a tag and an anchor).
        a: String,
        /// The other.
        b: String,
        /// Samples it delivered.
        samples: usize,
        /// The median pair's samples.
        typical: usize,
    },
    /// The tag the setup puts on `site` stands where `other`'s should: the two are probably swapped.
    Swapped {
        /// A site.
        site: String,
        /// The site whose place its tag takes.
        other: String,
        /// The evidence, in words.
        why: String,
    },
    /// The wrists and the feet (or knees) disagree on which side is left: one of the two pairs is crossed.
    SidesCrossed {
        /// The two pairs, e.g. `["l_wrist/r_wrist", "l_foot/r_foot"]`.
        pairs: [String; 2],
    },
    /// A left–right pair is asymmetric: one of its tags sits off its place along the limb.
    OffPlace {
        /// The pair, left first.
        pair: [String; 2],
        /// The asymmetry's vertical part, metres (positive: the left tag sits higher).
        shift_m: f64,
    },
    /// A tag whose distances to the other tags wander: loosely attached.
    Loose {
        /// Its site.
        site: String,
        /// Its device id.
        tag: String,
        /// How much its ranges to the other tags and the anchors move (RMS over them), metres.
        spread_m: f64,
        /// The other tags' (median), metres.
        others_m: f64,
    },
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Finding::DeadLink {
                a,
                b,
                samples,
                typical,
            } => write!(
                f,
                "dead link {a}–{b}: {samples} samples where pairs typically gave {typical}"
            ),
            Finding::Swapped { site, other, why } => {
                write!(f, "{site} and {other} look swapped: {why}")
            }
            Finding::SidesCrossed { pairs } => write!(
                f,
                "{} or {} is crossed: the wrists and the lower tags disagree on which side is left (raise your right hand to tell which)",
                pairs[0], pairs[1]
            ),
            Finding::OffPlace { pair, shift_m } => {
                let (high, low) = if *shift_m > 0.0 {
                    (&pair[0], &pair[1])
                } else {
                    (&pair[1], &pair[0])
                };
                write!(
                    f,
                    "{high} sits {:.0} cm higher along its limb than {low}: one of the two is off its place",
                    shift_m.abs() * 100.0
                )
            }
            Finding::Loose {
                site,
                tag,
                spread_m,
                others_m,
            } => write!(
                f,
                "{site} ({tag}) looks loose: its distances to the other tags and the anchors move by {:.1} cm, the other tags' by {:.1} cm",
                spread_m * 100.0,
                others_m * 100.0
            ),
        }
    }
}

/// What the check found.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacementReport {
    /// Everything found wrong (empty: the placement looks right).
    pub findings: Vec<Finding>,
    /// Seconds of ranges checked.
    pub seconds: f64,
    /// Where each site stands (layout order), from the mean ranges.
    pub sites: Vec<DVec3>,
}

/// Collects a standing check's ranges for one subject and checks them.
#[derive(Clone, Debug)]
pub struct PlacementCheck {
    layout: SensorLayout,
    /// Site names (layout order), then anchor names.
    names: Vec<String>,
    /// Device ids: the sites' tags, then the anchors.
    ids: Vec<String>,
    sites: usize,
    anchors: Anchors,
    /// Per node pair (a < b, row-major over `ids`): the samples (t, distance).
    samples: Vec<Vec<(f64, f64)>>,
    /// Per node pair: the sum of its samples' link qualities (for their mean).
    quality_sums: Vec<f64>,
    t_range: Option<(f64, f64)>,
}

impl PlacementCheck {
    /// A check of `layout` (`feet` or `knees`) with the tag ids the setup gives its sites (layout order)
    /// and the anchors with their device ids.
    pub fn new(
        layout: &SensorLayout,
        site_ids: &[String],
        anchors: Anchors,
        anchor_ids: &[String],
    ) -> Result<Self, PlacementError> {
        if !matches!(layout.name.as_str(), "feet" | "knees") {
            return Err(PlacementError::UnsupportedLayout(layout.name.clone()));
        }
        if site_ids.len() != layout.sites.len() {
            return Err(PlacementError::TagCount {
                expected: layout.sites.len(),
                got: site_ids.len(),
            });
        }
        let ids: Vec<String> = site_ids.iter().chain(anchor_ids).cloned().collect();
        let names: Vec<String> = layout
            .site_names()
            .into_iter()
            .chain(anchors.names.iter().cloned())
            .collect();
        let n = ids.len();
        Ok(Self {
            layout: layout.clone(),
            names,
            ids,
            sites: site_ids.len(),
            anchors,
            samples: vec![Vec::new(); n * n],
            quality_sums: vec![0.0; n * n],
            t_range: None,
        })
    }

    /// Adds a range between devices `a` and `b` at time `t` with the link quality the radios reported
    /// (0–1; 1 where a device reports none); devices the setup does not name, anchor–anchor ranges and
    /// values no radio measures are ignored.
    pub fn add(&mut self, t: f64, a: &str, b: &str, distance_m: f64, quality: f32) {
        if !(t.is_finite() && distance_m.is_finite() && distance_m > 0.0 && distance_m < 1000.0) {
            return;
        }
        let (Some(i), Some(j)) = (
            self.ids.iter().position(|x| x == a),
            self.ids.iter().position(|x| x == b),
        ) else {
            return;
        };
        if i == j || (i >= self.sites && j >= self.sites) {
            return;
        }
        let n = self.ids.len();
        self.samples[i.min(j) * n + i.max(j)].push((t, distance_m));
        let quality = if quality.is_finite() {
            quality.clamp(0.0, 1.0)
        } else {
            1.0
        };
        self.quality_sums[i.min(j) * n + i.max(j)] += f64::from(quality);
        self.t_range = Some(match self.t_range {
            None => (t, t),
            Some((lo, hi)) => (lo.min(t), hi.max(t)),
        });
    }

    fn site(&self, name: &str) -> usize {
        self.layout
            .sites
            .iter()
            .position(|s| s.name == name)
            .expect("the layout has the site")
    }

    fn pair(&self, i: usize, j: usize) -> &[(f64, f64)] {
        &self.samples[i.min(j) * self.ids.len() + i.max(j)]
    }

    /// The mean reported link quality of a pair (0 where it never ranged).
    fn link_quality(&self, i: usize, j: usize) -> f64 {
        let count = self.pair(i, j).len();
        if count == 0 {
            0.0
        } else {
            self.quality_sums[i.min(j) * self.ids.len() + i.max(j)] / count as f64
        }
    }

    fn mean(&self, i: usize, j: usize) -> Option<f64> {
        let s = self.pair(i, j);
        (!s.is_empty()).then(|| s.iter().map(|x| x.1).sum::<f64>() / s.len() as f64)
    }

    /// Checks what was collected.
    pub fn check(&self, opts: &PlacementOptions) -> Result<PlacementReport, PlacementError> {
        let seconds = self.t_range.map_or(0.0, |(lo, hi)| hi - lo);
        if seconds < opts.min_seconds {
            return Err(PlacementError::TooShort {
                seconds,
                needed: opts.min_seconds,
            });
        }
        let n = self.ids.len();
        let mut findings = Vec::new();
        // Dead links, against the median of the pairs a standing body should give.
        let mut counts: Vec<(usize, usize, usize)> = Vec::new();
        for i in 0..self.sites {
            for j in i + 1..n {
                counts.push((i, j, self.pair(i, j).len()));
            }
        }
        let mut sorted: Vec<usize> = counts.iter().map(|c| c.2).collect();
        sorted.sort_unstable();
        let typical = sorted[sorted.len() / 2];
        for &(i, j, c) in &counts {
            if (c as f64) < opts.dead_share * typical as f64 {
                findings.push(Finding::DeadLink {
                    a: self.ids[i].clone(),
                    b: self.ids[j].clone(),
                    samples: c,
                    typical,
                });
            }
        }
        // Where the sites stand, from the mean ranges.
        let mut d = vec![0.0; n * n];
        let mut ok = vec![false; n * n];
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let v = if i >= self.sites && j >= self.sites {
                    Some(
                        (self.anchors.positions[i - self.sites]
                            - self.anchors.positions[j - self.sites])
                            .length(),
                    )
                } else {
                    self.mean(i, j)
                };
                if let Some(v) = v {
                    d[i * n + j] = v;
                    ok[i * n + j] = true;
                }
            }
        }
        // A tag with a dead anchor link is placed from the ranges it has.
        let settings = Multilateration {
            partial_sites: true,
            ..Multilateration::default()
        };
        let placed = place_sites(&d, &ok, self.sites, &self.anchors, &settings);
        let p = placed.sites;
        let dist = |i: usize, j: usize| d[i * n + j];

        let (pelvis, head) = (self.site("pelvis"), self.site("head"));
        let (lw, rw) = (self.site("l_wrist"), self.site("r_wrist"));
        let (ll, rl) = match self.layout.name.as_str() {
            "knees" => (self.site("l_knee"), self.site("r_knee")),
            _ => (self.site("l_foot"), self.site("r_foot")),
        };
        let name = |k: usize| self.names[k].clone();
        let sites: Vec<usize> = (0..self.sites).collect();
        // The head: the highest.
        if let Some(&top) = sites
            .iter()
            .filter(|&&k| k != head)
            .max_by(|&&a, &&b| p[a].y.total_cmp(&p[b].y))
            && p[top].y > p[head].y - opts.height_margin_m
        {
            findings.push(Finding::Swapped {
                site: name(head),
                other: name(top),
                why: format!(
                    "the {} tag stands {:.2} m high, the {} tag {:.2} m",
                    name(head),
                    p[head].y,
                    name(top),
                    p[top].y
                ),
            });
        }
        // The lower pair: the two lowest.
        for low in [ll, rl] {
            let pair_mate = if low == ll { rl } else { ll };
            if let Some(&under) = sites
                .iter()
                .filter(|&&k| k != ll && k != rl)
                .min_by(|&&a, &&b| p[a].y.total_cmp(&p[b].y))
                && p[under].y < p[low].y + opts.height_margin_m
                && p[low].y > p[pair_mate].y
            {
                findings.push(Finding::Swapped {
                    site: name(low),
                    other: name(under),
                    why: format!(
                        "the {} tag stands {:.2} m high, the {} tag {:.2} m",
                        name(low),
                        p[low].y,
                        name(under),
                        p[under].y
                    ),
                });
            }
        }
        // The pelvis: nearest the body's axis (the head over the lower pair's midpoint), horizontally.
        let base = (p[ll] + p[rl]) * 0.5;
        let axis_distance = |k: usize| {
            let t = ((p[k].y - base.y) / (p[head].y - base.y).max(0.1)).clamp(0.0, 1.0);
            let on_axis = base.lerp(p[head], t);
            DVec3::new(p[k].x - on_axis.x, 0.0, p[k].z - on_axis.z).length()
        };
        for w in [lw, rw] {
            if axis_distance(w) < 0.6 * axis_distance(pelvis) && axis_distance(pelvis) > 0.08 {
                findings.push(Finding::Swapped {
                    site: name(pelvis),
                    other: name(w),
                    why: format!(
                        "the {} tag stands {:.0} cm from the body's axis, the {} tag {:.0} cm",
                        name(pelvis),
                        axis_distance(pelvis) * 100.0,
                        name(w),
                        axis_distance(w) * 100.0
                    ),
                });
            }
        }
        // One finding per swapped pair, whichever test saw it first.
        let mut seen: Vec<(String, String)> = Vec::new();
        findings.retain(|f| match f {
            Finding::Swapped { site, other, .. } => {
                let key = if site < other {
                    (site.clone(), other.clone())
                } else {
                    (other.clone(), site.clone())
                };
                let new = !seen.contains(&key);
                seen.push(key);
                new
            }
            _ => true,
        });
        let swapped = !seen.is_empty();
        if !swapped {
            // Sides: each wrist on its own lower tag's side.
            let across = |a: DVec3, b: DVec3| DVec3::new(a.x - b.x, 0.0, a.z - b.z);
            let lower = across(p[ll], p[rl]);
            let wrists = across(p[lw], p[rw]);
            if lower.length() > 0.05 && wrists.dot(lower) < 0.0 {
                findings.push(Finding::SidesCrossed {
                    pairs: [
                        format!("{}/{}", name(lw), name(rw)),
                        format!("{}/{}", name(ll), name(rl)),
                    ],
                });
            } else {
                // Symmetry. A wrist slid up its forearm comes nearer the head and the pelvis (a hanging
                // wrist sits a little below the pelvis tag) and goes further from the lower pair; an arm
                // held out moves away from all of them alike. Half the difference of the asymmetries is
                // the vertical part.
                let asym =
                    |l: usize, r: usize, reference: usize| dist(l, reference) - dist(r, reference);
                let wrist_shift = 0.5
                    * (0.5 * (asym(lw, rw, ll) + asym(lw, rw, rl))
                        - asym(lw, rw, head)
                        - 0.5 * asym(lw, rw, pelvis));
                // Everything else stands above the lower pair: a tag slid up its leg comes nearer to all of
                // it, a foot set further out barely changes its distance to what stands above it. The four
                // lines' mean halves the share of each line's own constant error (its antenna delays).
                let lower_shift = -0.25
                    * (asym(ll, rl, head)
                        + asym(ll, rl, pelvis)
                        + asym(ll, rl, lw)
                        + asym(ll, rl, rw));
                for (pair, shift, limit) in [
                    ([lw, rw], wrist_shift, opts.wrist_shift_m),
                    ([ll, rl], lower_shift, opts.lower_shift_m),
                ] {
                    if shift.abs() > limit {
                        findings.push(Finding::OffPlace {
                            pair: [name(pair[0]), name(pair[1])],
                            shift_m: shift,
                        });
                    }
                }
            }
        }
        // Loose tags: how much each tag's ranges to the other tags move over time. Within 0.2 s bins the
        // ranging noise (of whatever size: a path through the body is noisier) sets how much the bins'
        // means should scatter; what they scatter beyond that is motion, which a body standing still has
        // little of and a swinging tag has.
        let wander = |i: usize, j: usize| -> Option<f64> {
            let t0 = self.t_range?.0;
            // Gross outliers (a reflection, a glitch) would read as motion: samples further from the
            // pair's median than four robust standard deviations are left out.
            let mut sorted: Vec<f64> = self.pair(i, j).iter().map(|x| x.1).collect();
            if sorted.len() < 10 {
                return None;
            }
            sorted.sort_by(f64::total_cmp);
            let mid = sorted[sorted.len() / 2];
            let mut dev: Vec<f64> = sorted.iter().map(|x| (x - mid).abs()).collect();
            dev.sort_by(f64::total_cmp);
            let limit = 4.0 * 1.4826 * dev[dev.len() / 2] + 1e-3;
            let mut bins: std::collections::BTreeMap<i64, Vec<f64>> = Default::default();
            for &(t, v) in self.pair(i, j) {
                if (v - mid).abs() <= limit {
                    bins.entry(((t - t0) / MOTION_BIN_S).floor() as i64)
                        .or_default()
                        .push(v);
                }
            }
            let full: Vec<&Vec<f64>> = bins.values().filter(|b| b.len() >= 2).collect();
            if full.len() < 5 {
                return None;
            }
            let mean = |b: &[f64]| b.iter().sum::<f64>() / b.len() as f64;
            let means: Vec<f64> = full.iter().map(|b| mean(b)).collect();
            let m = mean(&means);
            let scatter =
                means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (means.len() - 1) as f64;
            // The noise's share of that scatter: each bin's own variance over its count.
            let noise = full
                .iter()
                .map(|b| {
                    let bm = mean(b);
                    b.iter().map(|x| (x - bm).powi(2)).sum::<f64>()
                        / ((b.len() - 1) * b.len()) as f64
                })
                .sum::<f64>()
                / full.len() as f64;
            Some((scatter - noise).max(0.0).sqrt())
        };
        // Each tag's motion along all its lines (to the other tags and to the anchors), as an RMS: a swing
        // shows on the lines it runs along, whichever they are. A tag is compared with the others' motion
        // measured without their line to it.
        let motion: Vec<Vec<Option<f64>>> = (0..self.sites)
            .map(|i| {
                (0..n)
                    .map(|j| if i == j { None } else { wander(i, j) })
                    .collect()
            })
            .collect();
        let weak = |i: usize, j: usize| self.link_quality(i, j) < f64::from(opts.weak_link_quality);
        let rms = |i: usize, without: usize| -> Option<f64> {
            let clear_lines = (0..n)
                .filter(|&j| j != i && !weak(i, j) && motion[i][j].is_some())
                .count();
            let v: Vec<f64> = (0..n)
                .filter(|&j| j != without)
                .filter(|&j| clear_lines < 3 || !weak(i, j))
                .filter_map(|j| motion[i][j])
                .collect();
            (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
        };
        for i in 0..self.sites {
            let Some(s) = rms(i, i) else { continue };
            let mut others: Vec<f64> = (0..self.sites)
                .filter(|&k| k != i)
                .filter_map(|k| rms(k, i))
                .collect();
            if others.is_empty() {
                continue;
            }
            others.sort_by(f64::total_cmp);
            let typical = others[others.len() / 2];
            if s > opts.loose_ratio * typical && s - typical > opts.loose_m {
                findings.push(Finding::Loose {
                    site: name(i),
                    tag: self.ids[i].clone(),
                    spread_m: s,
                    others_m: typical,
                });
            }
        }
        Ok(PlacementReport {
            findings,
            seconds,
            sites: p[..self.sites].to_vec(),
        })
    }
}
