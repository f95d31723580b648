//! Tag-to-site assignment: which tag is the pelvis, the head, each wrist and each foot (or knee), or a
//! quadruped's withers, head and feet, from a few seconds of ordinary movement, with a confidence for every
//! decision.
//!
//! Every 0.1 s the tags are placed from their binned ranges ([`crate::solve::multilateration::place_sites`],
//! identities unneeded). Then, in turn:
//! - **feet** (or knees): the two lowest tags on average;
//! - **head**: the top of the spine, which keeps its length and stands upright: of the pairs of the other
//!   tags with one well above the other, the pair whose measured distance varies least and whose upper
//!   tag stands most nearly above the lower (a hand held above the head makes it the highest tag, not
//!   the head);
//! - **pelvis**: of the three left, the one nearest the body's axis (head to the feet's midpoint), where
//!   the wrists hang or reach beside it; the head's partner in that pair is a second witness. A hand
//!   resting by the hip can fool both, and the prompt below settles it: the pelvis stays low while both
//!   hands rise;
//! - **sides**: each wrist goes with the foot on its side (their offsets across the body, across the
//!   path where the pelvis travels, point the same way in most moments); where it walks or runs, an arm
//!   that does not swing against the leg it was paired with casts doubt on the pairing;
//! - **left and right**: the body's forward is the pelvis's direction of travel where it walks (over 0.3
//!   m/s), its left is up × forward, and the side further to that left is the left one. Where the
//!   performer never walks, nothing in the ranges tells left from right, and the confidence says so:
//!   [`Assignment::settle_by_raised_hand`] settles it from a prompt ([`PROMPT`]: the right hand above
//!   the head, the left at the shoulder, the right knee lifted; the higher wrist and the lifted foot are
//!   the right ones).
//!
//! A quadruped's six tags (withers, head, four feet) are told apart by [`TagAssigner::assign`] too: the
//! feet are the four lowest, the head the upper tag further from the feet's centre (held no lower than the
//! withers, leading where the animal walks), the front feet ahead of the rear along the body, left from
//! up × the body's axis. A sitting or lying animal, or a head held at the feet's height, leaves it
//! undecided, and the confidence says so.
//!
//! Each decision's confidence is a logistic of its margin (the height gap, the ratio of the distances to
//! the axis, the lateral offset and how consistently the moments agree on it); the assignment's is the
//! least of them. A wrong assignment comes with a low confidence.

use super::robust::robust_sigma;
use crate::skeleton::{Anchors, SensorLayout};
use crate::solve::multilateration::{Multilateration, place_sites};
use glam::DVec3;
use std::collections::BTreeMap;

/// How the words of the decision between left and right begin ([`Decision::what`]).
const LEFT_AND_RIGHT: &str = "left and right";

/// How the words of the decision on which foot (or knee) goes with which wrist begin ([`Decision::what`]).
const PAIRING: &str = "each wrist with the";

/// Feet and hands further behind the pelvis than this along the direction of travel, metres (summed),
/// cast doubt on the direction: forward walks mostly put them ahead (0–15 cm on simulated Bandai Namco
/// walks), backward ones 10–35 cm behind; but so does the built-in demo walk, forwards.
const BACKWARDS_M: f64 = -0.06;

/// The head further behind the pelvis than this along the direction of travel, metres, casts doubt on
/// the direction too: a walk leans the torso into its travel, a walk backwards away from it (on Bandai
/// Namco dataset 1 under paper noise forward walks put the head 7 cm behind to 15 cm ahead, two backward
/// walks whose feet did not trail 13–15 cm behind).
const HEAD_BEHIND_M: f64 = -0.10;

/// Above this mean walking speed, m/s, the travel is taken as forwards whatever the feet say.
const RUNNING_SPEED_M_S: f64 = 1.6;

/// The wrist–foot pairing is doubted where, over at least [`MIN_SWING_MOMENTS`] walking moments, fewer
/// than this share show each arm swinging against the leg on its side (set on the four human sets of
/// `assign --simulate`, where it leaves no sure and wrong pairing under paper or realistic noise).
const SWING_DOUBT_BELOW: f64 = 0.4;

/// Walking moments the swing cue needs before it may doubt the pairing.
const MIN_SWING_MOMENTS: usize = 10;

/// How far the head stands above the pelvis at least, on average, metres: pairs of tags less far apart in
/// height are not taken for the spine when the head is sought by its steady distance.
const SPINE_RISE_M: f64 = 0.25;

/// The ratio between the spine's fit and the best rival's at which the head's confidence is one half
/// (set on Bandai Namco dataset 1 and 2 and the CMU sampler: the true spine fitted at least 1.27× better
/// than any rival in every take of 10 s under paper noise).
const SPINE_RATIO_MID: f64 = 1.2;

/// The same ratio for the head's partner, against the best fit of the head with another tag, at which the
/// partner's confidence of being the pelvis is one half (on the same sets, no take whose ratio
/// reached 2 had another tag for the pelvis).
const PARTNER_RATIO_MID: f64 = 1.5;

/// Bins in one window of the distance spread's means.
const SPREAD_WINDOW_BINS: i64 = 5;

/// Windows a pair of tags must have ranged in for its distance's spread to count.
const MIN_SPREAD_WINDOWS: usize = 4;

/// Width of a time bin, seconds.
pub const BIN_S: f64 = 0.1;

/// Below this pelvis speed, m/s, a bin says nothing about where the body faces.
pub const WALKING_SPEED_M_S: f64 = 0.3;

/// Seconds of ranges the raised-hand prompt listens to ([`Assignment::settle_by_raised_hand`]).
pub const RAISED_HAND_S: f64 = 3.0;

/// Less than this between the lowest of the pelvis's and the wrists' tags during the prompt and the next,
/// metres, and the left hand was not raised: the pelvis is left as decided. By an adult's proportions a
/// hand hanging by the side stands about 10 cm below the pelvis's tag and one at the shoulder about 50 cm
/// above it; on Bandai Namco dataset 1's stooping walks the shoulder stood 30 cm above.
pub const SHOULDER_RISE_MIN_M: f64 = 0.2;

/// How far the next of those tags must stand above the lowest for the pelvis's confidence to be 1, metres.
pub const SHOULDER_RISE_SURE_M: f64 = 0.3;

/// What the prompt asks the performer to do, and hold for [`RAISED_HAND_S`]: the pelvis is the tag that
/// stays low, the higher hand the right one, the lifted foot the right one.
pub const PROMPT: &str = "raise your right hand above your head, your left hand to your shoulder, and lift your right knee";

/// Less than this between the wrists' heights, metres, and no hand was raised.
pub const RAISED_MIN_M: f64 = 0.2;

/// How far the raised hand must stand above the other for a confidence of 1, metres (a hand above the
/// head stands about 40 cm over one at the shoulder).
pub const RAISED_MARGIN_M: f64 = 0.3;

/// Less than this between the lifted-knee scores of the two feet (or knees) during the prompt, metres
/// ([`Assignment::settle_by_raised_hand`]), and no knee was lifted (a foot set forwards in a stride
/// scores a few centimetres more): the feet then follow the wrists they were paired with.
pub const LIFTED_MIN_M: f64 = 0.15;

/// How much the lifted foot (or knee) must score above the other for a confidence of 1, metres (a thigh
/// lifted 60° raises the foot 30 cm and brings it 25 cm nearer the pelvis, and raises the knee 20 cm).
pub const LIFTED_MARGIN_M: f64 = 0.2;

/// Why tags cannot be assigned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AssignError {
    /// The layout is not one whose sites this can tell apart.
    #[error(
        "cannot decide the sites of layout `{0}`: only the human layouts `feet` and `knees` (pelvis, head, wrists, feet or knees) and the six tags of `quadruped` (withers, head, four feet) are told apart from their ranges"
    )]
    UnsupportedLayout(String),
    /// Another number of tags than the layout has sites.
    #[error("the layout has {expected} sites but {} tags ranged the anchors: {}", found.len(), found.join(", "))]
    TagCount {
        /// Sites in the layout.
        expected: usize,
        /// The tags seen.
        found: Vec<String>,
    },
    /// A tag that is neither wrist's, given as the right wrist.
    #[error("`{tag}` is not one of the wrists' tags ({wrists})")]
    NotAWrist {
        /// The tag given.
        tag: String,
        /// The wrists' tags.
        wrists: String,
    },
    /// A tag that is neither the pelvis's nor a wrist's, given as the pelvis.
    #[error("`{tag}` is not the pelvis's or a wrist's tag ({tags})")]
    NotPelvisOrWrist {
        /// The tag given.
        tag: String,
        /// The pelvis's and the wrists' tags.
        tags: String,
    },
    /// The raised-hand prompt heard no hand raised.
    #[error(
        "no hand was raised (the wrists' tags stood {margin_m:.2} m apart in height; raise the right hand above the head, the left to the shoulder, and hold them)"
    )]
    NoHandRaised {
        /// How far the higher wrist stood above the other, metres.
        margin_m: f64,
    },
    /// Too few moments where every tag ranged three reference anchors.
    #[error(
        "{bins} moments (of {BIN_S} s) had every tag ranged by the three reference anchors; at least {needed} are needed"
    )]
    TooLittle {
        /// Usable bins.
        bins: usize,
        /// Bins needed.
        needed: usize,
    },
}

/// One site's tag.
#[derive(Clone, Debug, PartialEq)]
pub struct SiteTag {
    /// The site (a layout site name).
    pub site: String,
    /// The tag's device id.
    pub tag: String,
}

/// Which question of the assignment a [`Decision`] answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DecisionKind {
    /// People: which two tags are the lower sites (the feet, or the knees).
    LowerSites,
    /// People: which tag is the pelvis.
    Pelvis,
    /// Which tag is the head (of a person; of a quadruped, see [`DecisionKind::WithersAndHead`]).
    Head,
    /// People: which lower site goes with which wrist (the two on one side).
    Pairing,
    /// People: which side is left.
    LeftAndRight,
    /// Quadrupeds: which four tags are the feet.
    Feet,
    /// Quadrupeds: which of the two upper tags is the withers and which the head.
    WithersAndHead,
    /// Quadrupeds: which two feet are the front pair.
    FrontAndRear,
    /// Quadrupeds: the front feet's left and right.
    FrontSides,
    /// Quadrupeds: the rear feet's left and right.
    RearSides,
}

/// One decision and how sure it is.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// The question it answers.
    pub kind: DecisionKind,
    /// What was decided and on what evidence, in words (a prompt's decision names the prompt).
    pub what: String,
    /// Confidence in [0, 1].
    pub confidence: f64,
}

/// An assignment of tags to sites.
#[derive(Clone, Debug, PartialEq)]
pub struct Assignment {
    /// Every site with its tag, in layout order.
    pub sites: Vec<SiteTag>,
    /// The decisions, in the order they were taken.
    pub decisions: Vec<Decision>,
    /// The least of the decisions' confidences.
    pub confidence: f64,
    /// Bins (of [`BIN_S`]) the decision rests on, and how many of them had the pelvis walking.
    pub bins: usize,
    /// Bins with the pelvis over [`WALKING_SPEED_M_S`].
    pub walking_bins: usize,
}

impl Assignment {
    /// Settles left and right from the tag known to be the right wrist (after a prompt to raise the right
    /// hand, [`TagAssigner::raised_tag`]): where it was taken for the left wrist, every left site swaps
    /// tags with its right one. The sides' decision then rests on the prompt, with `confidence`. An error
    /// when `tag` is neither wrist's.
    pub fn with_right_wrist(mut self, tag: &str, confidence: f64) -> Result<Self, AssignError> {
        let wrists = [self.tag_of("l_wrist"), self.tag_of("r_wrist")];
        if !wrists.contains(&Some(tag)) {
            return Err(AssignError::NotAWrist {
                tag: tag.into(),
                wrists: wrists
                    .iter()
                    .map(|w| w.unwrap_or("none"))
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        if self.tag_of("l_wrist") == Some(tag) {
            let tags: BTreeMap<String, String> = self
                .sites
                .iter()
                .map(|s| (s.site.clone(), s.tag.clone()))
                .collect();
            for s in &mut self.sites {
                let mirror = if let Some(rest) = s.site.strip_prefix("l_") {
                    format!("r_{rest}")
                } else if let Some(rest) = s.site.strip_prefix("r_") {
                    format!("l_{rest}")
                } else {
                    continue;
                };
                if let Some(t) = tags.get(&mirror) {
                    s.tag = t.clone();
                }
            }
        }
        self.replace_decision(Decision {
            kind: DecisionKind::LeftAndRight,
            what: format!("{LEFT_AND_RIGHT}: the raised right hand"),
            confidence,
        });
        Ok(self)
    }

    /// Settles the pelvis from the tag known to be it (after the prompt, where both hands rose and it
    /// stayed low): where a wrist held it, the pelvis and that wrist exchange tags, the pelvis's decision
    /// rests on the prompt, with `confidence`, and the wrists' pairing with the feet, decided with a wrist
    /// taken for the pelvis, is no longer sure; where the pelvis held it already, the two witnesses agree
    /// and the decision keeps the higher of their confidences. An error
    /// ([`AssignError::NotPelvisOrWrist`]) when `tag` is neither the pelvis's nor a wrist's.
    pub fn with_pelvis(mut self, tag: &str, confidence: f64) -> Result<Self, AssignError> {
        let held_by = ["pelvis", "l_wrist", "r_wrist"]
            .into_iter()
            .find(|site| self.tag_of(site) == Some(tag));
        let Some(site) = held_by else {
            return Err(AssignError::NotPelvisOrWrist {
                tag: tag.into(),
                tags: [
                    self.tag_of("pelvis"),
                    self.tag_of("l_wrist"),
                    self.tag_of("r_wrist"),
                ]
                .iter()
                .map(|w| w.unwrap_or("none"))
                .collect::<Vec<_>>()
                .join(", "),
            });
        };
        if site != "pelvis" {
            self.exchange_tags("pelvis", site);
            if let Some(pairing) = self.decision(DecisionKind::Pairing).cloned() {
                self.replace_decision(Decision {
                    what: format!(
                        "{}; decided with a wrist taken for the pelvis",
                        pairing.what
                    ),
                    confidence: 0.0,
                    ..pairing
                });
            }
        }
        let confidence = match (site, self.decision(DecisionKind::Pelvis)) {
            ("pelvis", Some(before)) => confidence.max(before.confidence),
            _ => confidence,
        };
        self.replace_decision(Decision {
            kind: DecisionKind::Pelvis,
            what: "pelvis: the tag that stayed low while both hands rose".into(),
            confidence,
        });
        Ok(self)
    }

    /// Replaces the decision of `settled`'s kind by it (a prompt's), and the assignment's confidence by
    /// the least of its decisions' again.
    fn replace_decision(&mut self, settled: Decision) {
        if let Some(k) = self.decisions.iter().position(|d| d.kind == settled.kind) {
            self.decisions[k] = settled;
        }
        self.confidence = least_confidence(&self.decisions);
    }

    /// Whether the pelvis, left and right, or which foot (or knee) goes with which wrist, are less sure
    /// than `min_confidence`: what the prompt settles ([`Assignment::settle_by_raised_hand`]). A performer
    /// who never walked leaves the sides in doubt, a runner who crosses the feet the pairing, a hand
    /// resting by the hip the pelvis. Other decisions may be in doubt too: the prompt settles these
    /// whatever they are, and the assignment then stays as unsure as its least sure decision.
    pub fn needs_prompt(&self, min_confidence: f64) -> bool {
        [
            DecisionKind::Pelvis,
            DecisionKind::LeftAndRight,
            DecisionKind::Pairing,
        ]
        .into_iter()
        .filter_map(|kind| self.decision(kind))
        .any(|d| d.confidence < min_confidence)
    }

    /// Settles the pelvis, left and right, and the feet from [`RAISED_HAND_S`] seconds of ranges
    /// (`raised`, a [`TagAssigner`] fed them) while the performer held the right hand above the head, the
    /// left hand at the shoulder and the right knee lifted ([`PROMPT`]):
    /// - of the pelvis's and the wrists' tags the lowest is the pelvis, where the next stood at least
    ///   [`SHOULDER_RISE_MIN_M`] above it (confidence 1 at [`SHOULDER_RISE_SURE_M`]): a hand resting by
    ///   the hip, which the take may have taken for the pelvis, rises with the other
    ///   ([`Assignment::with_pelvis`]); where nothing stood that far above the lowest (the left hand kept
    ///   down), the pelvis stays as decided;
    /// - the higher wrist is the right one, with a confidence that grows with how far it stood above the
    ///   other (1 at [`RAISED_MARGIN_M`]);
    /// - the lifted foot (or knee: higher, and for a foot nearer the pelvis) is the right one, settling the
    ///   feet on their own where it scores at least [`LIFTED_MIN_M`] above the other (confidence 1 at
    ///   [`LIFTED_MARGIN_M`]), so a wrong pairing of feet with wrists is corrected; a knee not lifted
    ///   leaves the feet with the wrists they were paired with.
    ///
    /// Returns the settled assignment and the right hand's height margin over the left, metres: where
    /// that margin is below [`RAISED_MIN_M`] the sides and the feet are left as they were (and as unsure),
    /// and it is an error unless the pelvis was settled. An error too where the tags were not heard.
    pub fn settle_by_raised_hand(self, raised: &TagAssigner) -> Result<(Self, f64), AssignError> {
        let (Some(p), Some(l), Some(r)) = (
            self.tag_of("pelvis"),
            self.tag_of("l_wrist"),
            self.tag_of("r_wrist"),
        ) else {
            return Err(AssignError::UnsupportedLayout(
                "(a layout without a pelvis and wrists)".into(),
            ));
        };
        let heights = raised
            .mean_heights(&[p, l, r])
            .ok_or(AssignError::TooLittle { bins: 0, needed: 1 })?;
        let mut by_height: Vec<(String, f64)> = [p, l, r]
            .into_iter()
            .map(String::from)
            .zip(heights)
            .collect();
        by_height.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (lowest, rise) = (by_height[0].0.clone(), by_height[1].1 - by_height[0].1);
        let pelvis_settled = rise >= SHOULDER_RISE_MIN_M;
        let mut settled = if pelvis_settled {
            let sure = (rise - SHOULDER_RISE_MIN_M) / (SHOULDER_RISE_SURE_M - SHOULDER_RISE_MIN_M);
            self.with_pelvis(&lowest, sure.clamp(0.0, 1.0))?
        } else {
            self
        };
        // The wrists are the other two, lower first: the higher is the right one.
        let pelvis = settled.tag_of("pelvis").unwrap_or_default();
        let wrists: Vec<&(String, f64)> = by_height.iter().filter(|(t, _)| t != pelvis).collect();
        let (tag, margin) = (wrists[1].0.clone(), wrists[1].1 - wrists[0].1);
        if margin < RAISED_MIN_M {
            // Hands too close in height to tell the right one: the pelvis, where it was settled, stays
            // settled, and left and right as unsure as they were.
            return match pelvis_settled {
                true => Ok((settled, margin)),
                false => Err(AssignError::NoHandRaised { margin_m: margin }),
            };
        }
        let confidence = (margin / RAISED_MARGIN_M).clamp(0.0, 1.0);
        settled = settled.with_right_wrist(&tag, confidence)?;
        if let Some((lifted, lead)) = settled.lifted_foot(raised)
            && lead >= LIFTED_MIN_M
        {
            settled = settled.with_right_foot(&lifted, (lead / LIFTED_MARGIN_M).min(1.0));
        }
        Ok((settled, margin))
    }

    /// The layout's two lower sites: `l_foot`/`r_foot` or `l_knee`/`r_knee`.
    fn lower_sites(&self) -> Option<[&'static str; 2]> {
        [["l_foot", "r_foot"], ["l_knee", "r_knee"]]
            .into_iter()
            .find(|pair| pair.iter().all(|s| self.tag_of(s).is_some()))
    }

    /// Of the two lower sites' tags, the lifted one over `raised`'s samples, and by how much, metres: a
    /// lifted knee raises its foot and brings it towards the hip (the foot's range to the pelvis shortens),
    /// and raises the knee itself (whose range to the pelvis, the thigh, stays), so each tag scores its
    /// mean height less its mean range to the pelvis, and the margin is the difference of the scores.
    fn lifted_foot(&self, raised: &TagAssigner) -> Option<(String, f64)> {
        let [l, r] = self.lower_sites()?;
        let pelvis = self.tag_of("pelvis")?;
        let tags = [self.tag_of(l)?, self.tag_of(r)?];
        let heights = raised.mean_heights(&tags)?;
        let mut scores: Vec<(&str, f64)> = tags
            .iter()
            .zip(heights)
            .map(|(&tag, y)| Some((tag, y - raised.mean_range(tag, pelvis)?)))
            .collect::<Option<_>>()?;
        scores.sort_by(|a, b| b.1.total_cmp(&a.1));
        Some((scores[0].0.to_string(), scores[0].1 - scores[1].1))
    }

    /// Settles the feet (or knees) alone from the tag known to be the right one: where it was taken for
    /// the left, the two swap tags; the pairing decision then rests on the lifted knee, with `confidence`.
    fn with_right_foot(mut self, tag: &str, confidence: f64) -> Self {
        let Some([l, r]) = self.lower_sites() else {
            return self;
        };
        if self.tag_of(l) == Some(tag) {
            self.exchange_tags(l, r);
        }
        self.replace_decision(Decision {
            kind: DecisionKind::Pairing,
            what: format!("{}: the lifted right knee", r.trim_start_matches("r_")),
            confidence,
        });
        self
    }

    /// Sites `a` and `b` exchange their tags.
    fn exchange_tags(&mut self, a: &str, b: &str) {
        let (ta, tb) = (
            self.tag_of(a).unwrap_or_default().to_string(),
            self.tag_of(b).unwrap_or_default().to_string(),
        );
        for s in &mut self.sites {
            if s.site == a {
                s.tag = tb.clone();
            } else if s.site == b {
                s.tag = ta.clone();
            }
        }
    }

    /// The tag on `site`.
    pub fn tag_of(&self, site: &str) -> Option<&str> {
        self.sites
            .iter()
            .find(|s| s.site == site)
            .map(|s| s.tag.as_str())
    }

    /// The decision that answers `kind`'s question, where the layout asks it.
    pub fn decision(&self, kind: DecisionKind) -> Option<&Decision> {
        self.decisions.iter().find(|d| d.kind == kind)
    }
}

/// Collects the samples of tags (any device that is not a named anchor) and assigns them to sites.
#[derive(Clone, Debug)]
pub struct TagAssigner {
    anchors: Anchors,
    anchor_ids: Vec<String>,
    tags: Vec<String>,
    // (bin, node a, node b) → (sum, count); nodes are tags then anchors, a < b.
    bins: BTreeMap<(i64, usize, usize), (f64, u32)>,
    t0: Option<f64>,
}

impl TagAssigner {
    /// An assigner for a capture setup's anchors and their device ids (in the anchors' order).
    pub fn new(anchors: Anchors, anchor_ids: Vec<String>) -> Self {
        Self {
            anchors,
            anchor_ids,
            tags: Vec::new(),
            bins: BTreeMap::new(),
            t0: None,
        }
    }

    /// The tags seen so far, in order of appearance.
    pub fn tags(&self) -> &[String] {
        &self.tags
    }

    /// Adds a range sample at time `t`, seconds. Anchor–anchor and non-finite samples are ignored.
    pub fn add(&mut self, t: f64, a: &str, b: &str, distance_m: f64) {
        if !(distance_m.is_finite() && distance_m > 0.0 && t.is_finite()) || a == b {
            return;
        }
        let (na, nb) = (self.node(a), self.node(b));
        if na >= self.tags.len() && nb >= self.tags.len() {
            return; // two anchors
        }
        let t0 = *self.t0.get_or_insert(t);
        let bin = ((t - t0) / BIN_S).floor() as i64;
        let e = self.bins.entry((bin, na.min(nb), na.max(nb))).or_default();
        e.0 += distance_m;
        e.1 += 1;
    }

    /// The node of a device: a tag (added when first seen) or an anchor, numbered after the tags. Anchor
    /// numbers shift as tags appear, so they are kept as `usize::MAX - k` until [`Self::assign`].
    fn node(&mut self, id: &str) -> usize {
        if let Some(k) = self.anchor_ids.iter().position(|a| a == id) {
            return usize::MAX - k;
        }
        if let Some(k) = self.tags.iter().position(|t| t == id) {
            return k;
        }
        self.tags.push(id.to_string());
        self.tags.len() - 1
    }

    /// Assigns the tags to the layout's sites.
    pub fn assign(&self, layout: &SensorLayout) -> Result<Assignment, AssignError> {
        let names = layout.site_names();
        // A quadruped's six tags (withers, head, four feet: `animal::quadruped_layout`'s order); its
        // layouts with extra tags are not told apart.
        let quadruped = layout.name == "quadruped" && names.len() == 6;
        let lower = match layout.name.as_str() {
            "feet" => ["l_foot", "r_foot"],
            "knees" => ["l_knee", "r_knee"],
            _ if quadruped => ["", ""],
            other => return Err(AssignError::UnsupportedLayout(other.to_string())),
        };
        let n = self.tags.len();
        if n != names.len() {
            return Err(AssignError::TagCount {
                expected: names.len(),
                found: self.tags.clone(),
            });
        }
        let track = self.track();
        let needed = (2.0 / BIN_S) as usize;
        if track.len() < needed {
            return Err(AssignError::TooLittle {
                bins: track.len(),
                needed,
            });
        }
        if quadruped {
            return Ok(self.assign_quadruped(&names, &track));
        }
        let mut decisions = Vec::new();

        // Heights.
        let mean_y: Vec<f64> = (0..n)
            .map(|k| track.iter().map(|b| b.pos[k].y).sum::<f64>() / track.len() as f64)
            .collect();
        let mut by_height: Vec<usize> = (0..n).collect();
        by_height.sort_by(|&a, &b| mean_y[b].total_cmp(&mean_y[a]));
        let low = [by_height[n - 1], by_height[n - 2]];
        let upper = &by_height[..n - 2];
        let (head, spine_partner, head_decision) = self.head(upper, &mean_y, &track);
        decisions.push(head_decision);
        let middle: Vec<usize> = upper.iter().copied().filter(|&k| k != head).collect();
        let low_gap = mean_y[by_height[n - 3]] - mean_y[by_height[n - 2]];
        decisions.push(Decision {
            kind: DecisionKind::LowerSites,
            what: format!(
                "{} and {}: the two lowest tags, {low_gap:.2} m below the next",
                lower[0], lower[1]
            ),
            confidence: logistic(low_gap, 0.15, 0.04),
        });

        // Pelvis: on the body's axis (head to the feet's midpoint), where the wrists hang beside it.
        let off_axis: Vec<(usize, f64)> = middle
            .iter()
            .map(|&k| {
                let d: f64 = track
                    .iter()
                    .map(|b| {
                        let foot = 0.5 * (b.pos[low[0]] + b.pos[low[1]]);
                        distance_to_segment(b.pos[k], b.pos[head], foot)
                    })
                    .sum::<f64>()
                    / track.len() as f64;
                (k, d)
            })
            .collect();
        let mut sorted = off_axis.clone();
        sorted.sort_by(|a, b| a.1.total_cmp(&b.1));
        let pelvis = sorted[0].0;
        let ratio = sorted[1].1 / sorted[0].1.max(1e-3);
        // The head's steady partner is a second witness for the pelvis, where the head was found by it;
        // it counts half when it agrees, because a hand resting on the hip can fool both.
        let axis = logistic(ratio, 1.6, 0.15);
        let (partner_agrees, confidence) = match spine_partner {
            None => (true, axis),
            Some((p, sure)) if p == pelvis => (true, 1.0 - (1.0 - axis) * (1.0 - 0.5 * sure)),
            Some((_, sure)) => (false, axis * (1.0 - sure)),
        };
        decisions.push(Decision {
            kind: DecisionKind::Pelvis,
            what: format!(
                "pelvis: {:.1} cm off the body's axis, the next tag {:.1} cm{}",
                sorted[0].1 * 100.0,
                sorted[1].1 * 100.0,
                if partner_agrees {
                    "; it keeps the head's steadiest distance"
                } else {
                    "; but another tag keeps the head's steadiest distance"
                }
            ),
            confidence,
        });
        let wrists: Vec<usize> = middle.iter().copied().filter(|&k| k != pelvis).collect();

        // Which wrist is on the same side as which foot: across the body, their offsets point the same way.
        // Means over two seconds cancel most of the swing along the body (arms swing against the legs)
        // and keep the offsets across it; where the pelvis travels, only the offsets across its path
        // count, because at a run the swing is larger than the body is wide and two seconds do not always
        // cancel it.
        let flat = |v: DVec3| DVec3::new(v.x, 0.0, v.z);
        let wrist_offsets: Vec<DVec3> = track
            .iter()
            .map(|b| flat(b.pos[wrists[0]] - b.pos[wrists[1]]))
            .collect();
        let low_offsets: Vec<DVec3> = track
            .iter()
            .map(|b| flat(b.pos[low[0]] - b.pos[low[1]]))
            .collect();
        let half = (1.0 / BIN_S).round() as usize;
        let (wrist_means, low_means) = (
            moving_mean(&wrist_offsets, half),
            moving_mean(&low_offsets, half),
        );
        let (lefts, walking_bins, speed) = lefts(&track, pelvis);
        let across: Vec<f64> = wrist_means
            .iter()
            .zip(&low_means)
            .zip(&lefts)
            .map(|((w, f), l)| match l {
                Some(l) => w.dot(*l) * f.dot(*l),
                None => w.dot(*f),
            })
            .collect();
        let (paired, pairing) = sign_evidence(&across);
        // A second cue, which a runner who sets each foot across the body's midline cannot fool: at a
        // walk or a run each arm swings forward with the other leg, so along the path a wrist's offset
        // runs against the offset of the foot on its side. It only doubts the pairing (dancers travel
        // without that swing).
        let swing: Vec<f64> = wrist_offsets
            .iter()
            .zip(&low_offsets)
            .zip(&lefts)
            .filter_map(|((w, f), l)| {
                l.map(|l| {
                    let along = DVec3::new(-l.z, 0.0, l.x);
                    let same_side = -w.dot(along) * f.dot(along);
                    if paired { same_side } else { -same_side }
                })
            })
            .collect();
        let swing_agree =
            swing.iter().filter(|v| **v > 0.0).count() as f64 / swing.len().max(1) as f64;
        let swing_doubt = if swing.len() >= MIN_SWING_MOMENTS {
            logistic(swing_agree, SWING_DOUBT_BELOW, 0.05)
        } else {
            1.0
        };
        // `side_a` is one side of the body (a wrist and the foot beside it), `side_b` the other.
        let side_a = [wrists[0], if paired { low[0] } else { low[1] }];
        let side_b = [wrists[1], if paired { low[1] } else { low[0] }];
        decisions.push(Decision {
            kind: DecisionKind::Pairing,
            what: format!(
                "{PAIRING} {} on its side: {:.0} % of the moments agree, and the arms swing against the legs in {:.0} % of {} walking moments",
                lower[0].trim_start_matches("l_"),
                pairing.agree * 100.0,
                swing_agree * 100.0,
                swing.len()
            ),
            confidence: logistic(pairing.agree, 0.75, 0.04) * swing_doubt,
        });

        // Which side is left: up × the direction of travel, wherever the pelvis walks.
        let lateral: Vec<f64> = track
            .iter()
            .zip(&lefts)
            .filter_map(|(b, l)| {
                l.map(|l| {
                    (b.pos[side_a[0]] - b.pos[side_b[0]] + b.pos[side_a[1]] - b.pos[side_b[1]])
                        .dot(l)
                })
            })
            .collect();
        let (a_is_left, chirality) = sign_evidence(&lateral);
        // Walking backwards turns the direction of travel against the body, and left and right with it.
        // The feet sites (on the forefoot) and the hands mostly stay ahead of the pelvis, and the head does
        // not lean far behind it: where they trail it at a walk, the performer may be walking backwards,
        // and the decision is doubted (not reversed: the cues are too weak to act on). Running leaves the
        // feet behind a leaning body, and nobody runs backwards: at a run the cues are ignored.
        // Per walking moment: how far the feet and hands (summed) and the head lie ahead of the pelvis.
        let ahead: Vec<(f64, f64)> = track
            .iter()
            .zip(&lefts)
            .filter_map(|(b, l)| {
                l.map(|l| {
                    let travel = DVec3::new(-l.z, 0.0, l.x);
                    let p = b.pos[pelvis];
                    let limbs = 0.5 * (b.pos[low[0]] + b.pos[low[1]]) - p
                        + 0.5 * (b.pos[wrists[0]] + b.pos[wrists[1]])
                        - p;
                    (limbs.dot(travel), (b.pos[head] - p).dot(travel))
                })
            })
            .collect();
        let moments = ahead.len().max(1) as f64;
        let facing = ahead.iter().map(|a| a.0).sum::<f64>() / moments;
        let head_ahead = ahead.iter().map(|a| a.1).sum::<f64>() / moments;
        let backwards =
            (facing < BACKWARDS_M || head_ahead < HEAD_BEHIND_M) && speed < RUNNING_SPEED_M_S;
        decisions.push(Decision {
            kind: DecisionKind::LeftAndRight,
            what: format!(
                "{LEFT_AND_RIGHT}: wrist and foot offsets of {:.1} cm across the direction of travel over {} walking moments, {:.0} % of them agreeing; feet and hands {:.1} cm ahead of the pelvis along it, the head {:.1} cm ({})",
                chirality.mean.abs() * 100.0,
                lateral.len(),
                chirality.agree * 100.0,
                facing * 100.0,
                head_ahead * 100.0,
                if backwards { "walking backwards?" } else { "walking forwards" }
            ),
            confidence: if lateral.len() < 10 {
                0.0
            } else {
                let facing_margin = if speed < RUNNING_SPEED_M_S {
                    logistic(facing - BACKWARDS_M, 0.03, 0.01)
                        * logistic(head_ahead - HEAD_BEHIND_M, 0.0, 0.01)
                } else {
                    1.0
                };
                logistic(chirality.mean.abs(), 0.06, 0.02)
                    * logistic(chirality.agree, 0.6, 0.04)
                    * facing_margin
            },
        });
        let (left, right) = if a_is_left {
            (side_a, side_b)
        } else {
            (side_b, side_a)
        };
        let [l_wrist, l_low] = left;
        let [r_wrist, r_low] = right;

        let tag_for = |site: &str| -> usize {
            match site {
                "pelvis" => pelvis,
                "head" => head,
                "l_wrist" => l_wrist,
                "r_wrist" => r_wrist,
                s if s == lower[0] => l_low,
                _ => r_low,
            }
        };
        let sites = names
            .iter()
            .map(|s| SiteTag {
                site: s.clone(),
                tag: self.tags[tag_for(s)].clone(),
            })
            .collect();
        let confidence = least_confidence(&decisions);
        Ok(Assignment {
            sites,
            decisions,
            confidence,
            bins: track.len(),
            walking_bins,
        })
    }

    /// The head among the `upper` tags (all but the two lowest), and the decision. The spine stands upright
    /// and keeps its length while an arm moves and reaches out: of the pairs of upper tags with one
    /// standing at least [`SPINE_RISE_M`] above the other on average, the one whose measured distance
    /// varies least and whose upper tag stands most nearly above the lower ([`TagAssigner::range_spread`]
    /// plus their mean horizontal offset, metres) is the pelvis and the head, and the head is its upper
    /// tag. The highest tag alone is fooled by a hand held above the head, or at the ear; it decides only
    /// where no pair stands that far apart (a body lying down).
    fn head(
        &self,
        upper: &[usize],
        mean_y: &[f64],
        track: &[Bin],
    ) -> (usize, Option<(usize, f64)>, Decision) {
        let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
        for &h in upper {
            for &p in upper {
                if mean_y[h] - mean_y[p] < SPINE_RISE_M {
                    continue;
                }
                let Some(spread) = self.range_spread(h, p) else {
                    continue;
                };
                let across = track
                    .iter()
                    .map(|b| {
                        let d = b.pos[h] - b.pos[p];
                        d.x.hypot(d.z)
                    })
                    .sum::<f64>()
                    / track.len() as f64;
                pairs.push((h, p, spread + across));
            }
        }
        pairs.sort_by(|a, b| a.2.total_cmp(&b.2));
        let Some(&(head, pelvis, cost)) = pairs.first() else {
            let highest = upper[0];
            let gap = mean_y[highest] - mean_y[upper[1]];
            return (
                highest,
                None,
                Decision {
                    kind: DecisionKind::Head,
                    what: format!(
                        "head: the highest tag, {:.2} m on average, {gap:.2} m above the next (no two upper tags stand {SPINE_RISE_M} m apart in height)",
                        mean_y[highest]
                    ),
                    confidence: logistic(gap, 0.15, 0.04),
                },
            );
        };
        // The best pair with another tag on top: how much worse it fits; and the best with this head on
        // another tag, which says how sure the partner is the pelvis.
        let rival = pairs
            .iter()
            .find(|q| q.0 != head)
            .map_or(f64::INFINITY, |q| q.2);
        let ratio = rival / cost.max(1e-3);
        let other_partner = pairs
            .iter()
            .find(|q| q.0 == head && q.1 != pelvis)
            .map_or(f64::INFINITY, |q| q.2);
        let partner = logistic(other_partner / cost.max(1e-3), PARTNER_RATIO_MID, 0.1);
        (
            head,
            Some((pelvis, partner)),
            Decision {
                kind: DecisionKind::Head,
                what: format!(
                    "head: {:.2} m above tag {} on average, their distance and offset varying {:.1} cm, {ratio:.2}× less than with any other upper tag on top{}",
                    mean_y[head] - mean_y[pelvis],
                    self.tags[pelvis],
                    cost * 100.0,
                    if head == upper[0] {
                        ""
                    } else {
                        " (a higher tag is taken for a raised hand)"
                    }
                ),
                confidence: logistic(ratio, SPINE_RATIO_MID, 0.06),
            },
        )
    }

    /// How much two tags' measured distance varies over the take: the median absolute deviation of its
    /// means over windows of [`SPREAD_WINDOW_BINS`] bins, scaled to a σ (robust to a few outliers),
    /// metres; `None` with fewer than [`MIN_SPREAD_WINDOWS`] windows.
    fn range_spread(&self, a: usize, b: usize) -> Option<f64> {
        // Means over half a second: the range noise (correlated over a few frames) averages down there,
        // while the motion of an arm, slower, stays.
        let mut windows: BTreeMap<i64, (f64, u32)> = BTreeMap::new();
        for (bin, (sum, count)) in self.pair_bins(a, b) {
            let w = windows
                .entry(bin.div_euclid(SPREAD_WINDOW_BINS))
                .or_default();
            w.0 += sum / count as f64;
            w.1 += 1;
        }
        let d: Vec<f64> = windows
            .values()
            .filter(|w| w.1 as i64 * 2 > SPREAD_WINDOW_BINS)
            .map(|&(sum, count)| sum / count as f64)
            .collect();
        if d.len() < MIN_SPREAD_WINDOWS {
            return None;
        }
        Some(robust_sigma(&d))
    }

    /// A quadruped's tags onto `names` (withers, head, front left, front right, rear left, rear right):
    /// - **feet**: the four lowest tags;
    /// - **withers and head**: the withers stand over the front legs and the head beyond them, so the head
    ///   is the upper tag further (across the floor) from the feet's centroid; where the animal walks its
    ///   head leads, and a walk that says otherwise makes the decision doubtful;
    /// - **front and rear**: along the body's axis (withers to head) the front feet stand ahead;
    /// - **left and right** in each pair: left is up × that axis (no walk needed: an animal's body points
    ///   where it faces).
    fn assign_quadruped(&self, names: &[String], track: &[Bin]) -> Assignment {
        let n = names.len();
        let bins = track.len() as f64;
        let mean = |f: &dyn Fn(&Bin) -> f64| track.iter().map(f).sum::<f64>() / bins;
        let flat = |v: DVec3| DVec3::new(v.x, 0.0, v.z);
        let mut decisions = Vec::new();

        let mean_y: Vec<f64> = (0..n).map(|k| mean(&|b: &Bin| b.pos[k].y)).collect();
        let mut by_height: Vec<usize> = (0..n).collect();
        by_height.sort_by(|&a, &b| mean_y[b].total_cmp(&mean_y[a]));
        let upper = [by_height[0], by_height[1]];
        let feet = [by_height[2], by_height[3], by_height[4], by_height[5]];
        let gap = mean_y[upper[1]] - mean_y[feet[0]];
        decisions.push(Decision {
            kind: DecisionKind::Feet,
            what: format!("feet: the four lowest tags, {gap:.2} m below the next"),
            confidence: logistic(gap, 0.12, 0.03),
        });

        // The withers stand over the legs, the head beyond them: the head is the upper tag further (across
        // the floor) from the feet's centre.
        let centroid = |b: &Bin| feet.iter().map(|&f| b.pos[f]).sum::<DVec3>() / 4.0;
        let reach = |k: usize| mean(&|b: &Bin| flat(b.pos[k] - centroid(b)).length());
        let (r0, r1) = (reach(upper[0]), reach(upper[1]));
        let (withers, head) = if r0 <= r1 {
            (upper[0], upper[1])
        } else {
            (upper[1], upper[0])
        };
        // Where the animal walks (its withers over 0.3 m/s across a second), does the head lead?
        let half = (0.5 / BIN_S).round() as usize;
        let (ahead, walking) = (0..track.len()).fold((0usize, 0usize), |(ahead, walking), k| {
            let (Some(early), Some(late)) =
                (k.checked_sub(half).map(|e| &track[e]), track.get(k + half))
            else {
                return (ahead, walking);
            };
            let dt = (late.index - early.index) as f64 * BIN_S;
            let v = flat(late.pos[withers] - early.pos[withers]) / dt.max(BIN_S);
            if v.length() < WALKING_SPEED_M_S {
                return (ahead, walking);
            }
            let leads = flat(track[k].pos[head] - track[k].pos[withers]).dot(v) > 0.0;
            (ahead + usize::from(leads), walking + 1)
        });
        let leading = ahead as f64 / walking.max(1) as f64;
        // Three cues, which must agree: the reach; a head held no lower than the withers; a head that
        // leads the walk (where there is one).
        let rise = mean_y[head] - mean_y[withers];
        let lead_factor = if walking >= 20 {
            logistic(leading, 0.5, 0.08)
        } else {
            1.0
        };
        decisions.push(Decision {
            kind: DecisionKind::WithersAndHead,
            what: format!(
                "withers and head: the head {:.0} cm further from the feet's centre across the floor and {:.0} cm higher; it led in {:.0} % of {walking} walking moments",
                (r0 - r1).abs() * 100.0,
                rise * 100.0,
                leading * 100.0
            ),
            confidence: logistic((r0 - r1).abs(), 0.06, 0.015)
                * logistic(rise, -0.05, 0.02)
                * lead_factor,
        });

        // Along and across the body's axis, each foot's place relative to the withers.
        let axis = |b: &Bin| flat(b.pos[head] - b.pos[withers]).normalize_or_zero();
        let along = |f: usize| mean(&|b: &Bin| flat(b.pos[f] - b.pos[withers]).dot(axis(b)));
        let across = |f: usize| {
            mean(&|b: &Bin| flat(b.pos[f] - b.pos[withers]).dot(DVec3::Y.cross(axis(b))))
        };
        let mut by_along = feet;
        by_along.sort_by(|&a, &b| along(b).total_cmp(&along(a)));
        let margin = along(by_along[1]) - along(by_along[2]);
        decisions.push(Decision {
            kind: DecisionKind::FrontAndRear,
            what: format!(
                "front and rear feet: the front pair {:.0} cm ahead of the rear along the body",
                margin * 100.0
            ),
            confidence: logistic(margin, 0.12, 0.03),
        });
        let sides = |pair: [usize; 2], kind: DecisionKind, decisions: &mut Vec<Decision>| {
            let (a, b) = (across(pair[0]), across(pair[1]));
            let what = if kind == DecisionKind::FrontSides {
                "front"
            } else {
                "rear"
            };
            decisions.push(Decision {
                kind,
                what: format!(
                    "the {what} feet's left and right: {:.0} cm apart across the body",
                    (a - b).abs() * 100.0
                ),
                confidence: logistic((a - b).abs(), 0.04, 0.01),
            });
            if a >= b { pair } else { [pair[1], pair[0]] }
        };
        let [front_left, front_right] = sides(
            [by_along[0], by_along[1]],
            DecisionKind::FrontSides,
            &mut decisions,
        );
        let [rear_left, rear_right] = sides(
            [by_along[2], by_along[3]],
            DecisionKind::RearSides,
            &mut decisions,
        );

        let order = [
            withers,
            head,
            front_left,
            front_right,
            rear_left,
            rear_right,
        ];
        let sites = names
            .iter()
            .zip(order)
            .map(|(site, k)| SiteTag {
                site: site.clone(),
                tag: self.tags[k].clone(),
            })
            .collect();
        let confidence = least_confidence(&decisions);
        Assignment {
            sites,
            decisions,
            confidence,
            bins: track.len(),
            walking_bins: walking,
        }
    }

    /// The mean of every range sample between tags `a` and `b` collected, metres; `None` where the pair
    /// was never heard.
    fn mean_range(&self, a: &str, b: &str) -> Option<f64> {
        let (i, j) = (
            self.tags.iter().position(|t| t == a)?,
            self.tags.iter().position(|t| t == b)?,
        );
        let (sum, count) = self
            .pair_bins(i, j)
            .fold((0.0, 0u32), |(s, c), (_, (sum, count))| {
                (s + sum, c + count)
            });
        (count > 0).then(|| sum / count as f64)
    }

    /// The bins tags `a` and `b` (tag indices, either order) ranged each other in: each bin's index, its
    /// samples' sum (metres) and their count.
    fn pair_bins(&self, a: usize, b: usize) -> impl Iterator<Item = (i64, (f64, u32))> + '_ {
        let key = (a.min(b), a.max(b));
        self.bins
            .iter()
            .filter(move |((_, i, j), _)| (*i, *j) == key)
            .map(|(&(bin, _, _), &v)| (bin, v))
    }

    /// Of `candidates` (tag ids), the one that stood highest on average over the samples collected, and by
    /// how much it stood above the next (metres): after a prompt to raise one hand, that hand's wrist.
    /// `None` when no moment placed every tag, or a candidate is not a tag seen.
    pub fn raised_tag(&self, candidates: &[&str]) -> Option<(String, f64)> {
        let heights = self.mean_heights(candidates)?;
        let mut by_height: Vec<(&str, f64)> = candidates.iter().copied().zip(heights).collect();
        by_height.sort_by(|a, b| b.1.total_cmp(&a.1));
        let margin = by_height.get(1).map_or(0.0, |next| by_height[0].1 - next.1);
        Some((by_height.first()?.0.to_string(), margin))
    }

    /// Each of `tags`' mean height over the moments that placed every tag, metres; `None` when no moment
    /// did, or a tag was not seen.
    fn mean_heights(&self, tags: &[&str]) -> Option<Vec<f64>> {
        let index: Vec<usize> = tags
            .iter()
            .map(|c| self.tags.iter().position(|t| t == c))
            .collect::<Option<_>>()?;
        let track = self.track();
        if track.is_empty() {
            return None;
        }
        Some(
            index
                .iter()
                .map(|&k| track.iter().map(|b| b.pos[k].y).sum::<f64>() / track.len() as f64)
                .collect(),
        )
    }

    /// The tags' places per bin, where every tag ranged the three reference anchors.
    fn track(&self) -> Vec<Bin> {
        let n = self.tags.len();
        let m = n + self.anchors.len();
        let node = |raw: usize| {
            if raw >= n && raw > usize::MAX / 2 {
                n + (usize::MAX - raw)
            } else {
                raw
            }
        };
        let mut out = Vec::new();
        let mut d = vec![0.0; m * m];
        let mut ok = vec![false; m * m];
        let mut flush = |bin: Option<i64>, d: &mut Vec<f64>, ok: &mut Vec<bool>| {
            if bin.is_some() {
                let placed = place_sites(d, ok, n, &self.anchors, &Multilateration::default());
                if placed.ranged.iter().all(|&r| r) {
                    out.push(Bin {
                        index: bin.unwrap_or_default(),
                        pos: placed.sites,
                    });
                }
            }
            d.iter_mut().for_each(|v| *v = 0.0);
            ok.iter_mut().for_each(|v| *v = false);
        };
        let mut current = None;
        for (&(bin, a, b), &(sum, count)) in &self.bins {
            if current != Some(bin) {
                flush(current, &mut d, &mut ok);
                current = Some(bin);
            }
            let (i, j) = (node(a), node(b));
            if i >= m || j >= m {
                continue;
            }
            let v = sum / count as f64;
            d[i * m + j] = v;
            d[j * m + i] = v;
            ok[i * m + j] = true;
            ok[j * m + i] = true;
        }
        flush(current, &mut d, &mut ok);
        out
    }
}

/// One bin's tag places.
struct Bin {
    index: i64,
    pos: Vec<DVec3>,
}

/// Per bin, the body's left (a horizontal unit vector) where the pelvis walks: up × its direction of
/// travel over a second centred on the bin; how many bins walk, and their mean speed (m/s).
fn lefts(track: &[Bin], pelvis: usize) -> (Vec<Option<DVec3>>, usize, f64) {
    let half = (0.5 / BIN_S).round() as usize;
    let mut speeds = 0.0;
    let lefts: Vec<Option<DVec3>> = (0..track.len())
        .map(|k| {
            let (early, late) = (&track[k.checked_sub(half)?], track.get(k + half)?);
            let mut v = late.pos[pelvis] - early.pos[pelvis];
            v.y = 0.0;
            let speed = v.length() / ((late.index - early.index) as f64 * BIN_S);
            (speed > WALKING_SPEED_M_S).then(|| {
                speeds += speed;
                let f = v.normalize();
                DVec3::new(f.z, 0.0, -f.x)
            })
        })
        .collect();
    let walking = lefts.iter().filter(|l| l.is_some()).count();
    (lefts, walking, speeds / walking.max(1) as f64)
}

/// Each value's mean with up to `half` neighbours on either side.
fn moving_mean(v: &[DVec3], half: usize) -> Vec<DVec3> {
    (0..v.len())
        .map(|k| {
            let window = &v[k.saturating_sub(half)..(k + half + 1).min(v.len())];
            window.iter().sum::<DVec3>() / window.len() as f64
        })
        .collect()
}

/// The mean of some per-moment evidence and the share of moments whose sign agrees with it.
struct Evidence {
    mean: f64,
    agree: f64,
}

/// Whether the evidence says "positive", and how strongly.
fn sign_evidence(v: &[f64]) -> (bool, Evidence) {
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let agree = v
        .iter()
        .filter(|x| x.signum() == mean.signum() && **x != 0.0)
        .count() as f64
        / v.len().max(1) as f64;
    (mean >= 0.0, Evidence { mean, agree })
}

/// An assignment's confidence: the least of its decisions'.
fn least_confidence(decisions: &[Decision]) -> f64 {
    decisions.iter().map(|d| d.confidence).fold(1.0, f64::min)
}

/// Distance from `p` to the segment from `a` to `b`.
fn distance_to_segment(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
    (p - (a + ab * t)).length()
}

/// 0.5 at `mid`, rising with slope set by `scale`.
fn logistic(x: f64, mid: f64, scale: f64) -> f64 {
    1.0 / (1.0 + (-(x - mid) / scale).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh};
    use crate::sim::{NoiseModel, SimConfig, simulate};

    /// The demo walk (or, `standing`, a still standing pose with the left and right hands `raised` by
    /// that many metres and the right foot lifted by `lifted`) simulated under paper noise, the tags given
    /// shuffled ids: returns the assigner and the true tag of each site.
    fn take(
        standing: bool,
        raised: [f64; 2],
        lifted: f64,
        seed: u64,
    ) -> (TagAssigner, Vec<String>) {
        let mut clip =
            clip_from_bvh(&demo_bvh(12.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        if standing {
            // Standing facing +Z (left is +X), arms down, feet side by side.
            use crate::skeleton::smpl;
            let mut pose = clip.frame(0).to_vec();
            let p = DVec3::new(pose[smpl::PELVIS].x, 0.0, pose[smpl::PELVIS].z);
            for (joint, at) in [
                (smpl::PELVIS, DVec3::new(0.0, 0.95, 0.0)),
                (smpl::HEAD, DVec3::new(0.0, 1.6, 0.02)),
                (smpl::L_WRIST, DVec3::new(0.22, 0.85 + raised[0], 0.03)),
                (smpl::R_WRIST, DVec3::new(-0.22, 0.85 + raised[1], 0.03)),
                (smpl::L_FOOT, DVec3::new(0.1, 0.05, 0.12)),
                (smpl::R_FOOT, DVec3::new(-0.1, 0.05 + lifted, 0.12)),
            ] {
                pose[joint] = p + at;
            }
            for chunk in clip.joints.chunks_mut(pose.len()) {
                chunk.copy_from_slice(&pose);
            }
        }
        clip.center_at(1.5, 1.5);
        let cfg = SimConfig {
            layout: SensorLayout::feet(),
            anchors: Anchors::square(3.0),
            noise: NoiseModel::paper(),
            seed,
        };
        let sites = cfg.layout.sites.len();
        // Site k wears tag `T{(k * 5 + seed) % 6}`: a different shuffle per seed.
        let tag = |k: usize| format!("T{}", (k * 5 + seed as usize) % sites);
        let ids: Vec<String> = (0..sites + 3)
            .map(|k| {
                if k < sites {
                    tag(k)
                } else {
                    format!("A{}", k - sites)
                }
            })
            .collect();
        let mut assigner = TagAssigner::new(cfg.anchors.clone(), ids[sites..].to_vec());
        for s in simulate(&clip, &cfg) {
            assigner.add(
                s.t,
                &ids[s.node_a as usize],
                &ids[s.node_b as usize],
                s.distance_m,
            );
        }
        (assigner, (0..sites).map(tag).collect())
    }

    /// Exact ranges of a runner along +X (left is −Z) for 10 s: arms and legs swing against each other
    /// along the path; each foot lands `foot_side` metres to its own side of the midline (negative: across
    /// it). Tags `T0`…`T5` are pelvis, head, left and right wrist, left and right foot.
    fn runner(foot_side: f64) -> TagAssigner {
        let anchors = Anchors::square(3.0);
        let ids: Vec<String> = (0..3).map(|k| format!("A{k}")).collect();
        let mut assigner = TagAssigner::new(anchors.clone(), ids.clone());
        let w = 2.0 * std::f64::consts::PI * 1.4;
        for f in 0..300 {
            let t = f as f64 / 30.0;
            let (swing, left) = ((w * t).sin(), DVec3::new(0.0, 0.0, -1.0));
            let pelvis = DVec3::new(-2.0 + 1.0 * t, 1.0, 1.5);
            let along = DVec3::X;
            let sites = [
                pelvis,
                pelvis + DVec3::new(0.0, 0.6, 0.0),
                pelvis + along * (0.3 * swing) + left * 0.25 - DVec3::Y * 0.2,
                pelvis - along * (0.3 * swing) - left * 0.25 - DVec3::Y * 0.2,
                pelvis - along * (0.4 * swing) + left * foot_side - DVec3::Y * 0.95,
                pelvis + along * (0.4 * swing) - left * foot_side - DVec3::Y * 0.95,
            ];
            for (i, a) in sites.iter().enumerate() {
                for (k, anchor) in anchors.positions.iter().enumerate() {
                    assigner.add(t, &format!("T{i}"), &ids[k], (*a - *anchor).length());
                }
                for (j, b) in sites.iter().enumerate().skip(i + 1) {
                    assigner.add(t, &format!("T{i}"), &format!("T{j}"), (*a - *b).length());
                }
            }
        }
        assigner
    }

    #[test]
    fn a_runner_whose_feet_cross_the_midline_is_not_paired_surely_and_wrongly() {
        let pairing = |a: &Assignment| {
            a.decision(DecisionKind::Pairing)
                .expect("a pairing decision")
                .clone()
        };
        // Feet to their own sides: paired rightly and surely, by both cues.
        let a = runner(0.1).assign(&SensorLayout::feet()).unwrap();
        let right =
            |a: &Assignment| a.tag_of("l_foot") == Some("T4") && a.tag_of("l_wrist") == Some("T2");
        assert!(right(&a), "{:#?}", a.decisions);
        assert!(pairing(&a).confidence > 0.9, "{:#?}", a.decisions);
        // Feet landing across the midline turn the offsets across the path over; the swing does not
        // turn, so the pairing is doubted instead of being sure and wrong.
        let a = runner(-0.05).assign(&SensorLayout::feet()).unwrap();
        assert!(
            right(&a) || pairing(&a).confidence < 0.5,
            "{:#?}",
            a.decisions
        );
        assert!(a.confidence < 0.9, "{:#?}", a.decisions);
        // The prompt, which settles the feet on their own, is asked for it.
        assert!(a.needs_prompt(0.9), "{:#?}", a.decisions);
    }

    #[test]
    fn a_walk_is_assigned_rightly() {
        for seed in 0..3 {
            let (assigner, truth) = take(false, [0.0, 0.0], 0.0, seed);
            let a = assigner.assign(&SensorLayout::feet()).unwrap();
            let got: Vec<&str> = a.sites.iter().map(|s| s.tag.as_str()).collect();
            assert_eq!(got, truth, "seed {seed}: {:#?}", a.decisions);
            assert_eq!(a.tag_of("head"), Some(truth[1].as_str()));
            assert!(
                a.walking_bins > a.bins / 2,
                "{} of {}",
                a.walking_bins,
                a.bins
            );
            // One decision per question, each of a person's five asked.
            let mut kinds: Vec<DecisionKind> = a.decisions.iter().map(|d| d.kind).collect();
            kinds.sort_by_key(|k| *k as u8);
            assert_eq!(
                kinds,
                [
                    DecisionKind::LowerSites,
                    DecisionKind::Pelvis,
                    DecisionKind::Head,
                    DecisionKind::Pairing,
                    DecisionKind::LeftAndRight
                ],
                "seed {seed}"
            );
            // Head, feet, pelvis and sides are sure; which side is left rests on the walk.
            for d in a
                .decisions
                .iter()
                .filter(|d| d.kind != DecisionKind::LeftAndRight)
            {
                assert!(d.confidence > 0.9, "seed {seed}: {d:?}");
            }
        }
    }

    #[test]
    fn standing_still_cannot_tell_left_from_right_and_a_raised_hand_can() {
        let (assigner, truth) = take(true, [0.0, 0.0], 0.0, 1);
        let a = assigner.assign(&SensorLayout::feet()).unwrap();
        assert_eq!(a.walking_bins, 0);
        assert!(a.confidence < 0.1, "{:#?}", a.decisions);
        // The prompt: the right hand 60 cm up.
        let (raised, _) = take(true, [0.0, 0.6], 0.0, 1);
        let wrists = [truth[2].as_str(), truth[3].as_str()];
        let (tag, margin) = raised.raised_tag(&wrists).unwrap();
        assert_eq!(tag, truth[3]);
        assert!(margin > 0.4, "{margin}");
        let settled = a.clone().with_right_wrist(&tag, 1.0).unwrap();
        assert_eq!(settled.tag_of("r_wrist"), Some(truth[3].as_str()));
        assert_eq!(settled.tag_of("l_wrist"), Some(truth[2].as_str()));
        // Each foot went with its wrist.
        assert_eq!(settled.tag_of("r_foot"), Some(truth[5].as_str()));
        assert_eq!(settled.tag_of("l_foot"), Some(truth[4].as_str()));
        assert!(matches!(
            settled.clone().with_right_wrist("nobody", 1.0),
            Err(AssignError::NotAWrist { .. })
        ));
        assert_eq!(raised.raised_tag(&["nobody"]), None);
        // The same through the prompt's own rule; hands that hang say nothing was raised.
        assert!(a.needs_prompt(0.9) && !settled.needs_prompt(0.9));
        let (by_prompt, margin) = a.clone().settle_by_raised_hand(&raised).unwrap();
        assert_eq!(by_prompt, settled);
        assert!(margin > 0.4, "{margin}");
        assert!(matches!(
            a.settle_by_raised_hand(&assigner),
            Err(AssignError::NoHandRaised { margin_m }) if margin_m < RAISED_MIN_M
        ));
    }

    #[test]
    fn a_hand_held_above_the_head_is_not_taken_for_it() {
        // The right wrist 25 cm above the head for the whole take: the highest tag is a wrist.
        let (assigner, truth) = take(true, [0.0, 1.0], 0.0, 2);
        let a = assigner.assign(&SensorLayout::feet()).unwrap();
        assert_eq!(
            a.tag_of("head"),
            Some(truth[1].as_str()),
            "{:#?}",
            a.decisions
        );
        assert_eq!(
            a.tag_of("pelvis"),
            Some(truth[0].as_str()),
            "{:#?}",
            a.decisions
        );
        let head = &a.decisions[0];
        assert!(head.what.starts_with("head:"), "{head:?}");
        assert_eq!(head.kind, DecisionKind::Head, "{head:?}");
        assert!(head.confidence > 0.9, "{head:?}");
    }

    #[test]
    fn a_lifted_knee_settles_the_feet_where_the_pairing_was_wrong() {
        let (assigner, truth) = take(true, [0.0, 0.0], 0.0, 1);
        let mut a = assigner.assign(&SensorLayout::feet()).unwrap();
        // Pair the feet with the wrong wrists, as a pairing fooled by crossed feet would.
        let (l, r) = (a.sites[4].tag.clone(), a.sites[5].tag.clone());
        a.sites[4].tag = r;
        a.sites[5].tag = l;
        // The hand alone puts the wrists right and leaves the feet with the wrists they were paired with.
        let (hand_only, _) = take(true, [0.0, 0.6], 0.0, 1);
        let (settled, _) = a.clone().settle_by_raised_hand(&hand_only).unwrap();
        assert_eq!(settled.tag_of("r_wrist"), Some(truth[3].as_str()));
        assert_eq!(settled.tag_of("r_foot"), Some(truth[4].as_str()));
        // With the right foot lifted 30 cm too, the feet are settled on their own.
        let (hand_and_knee, _) = take(true, [0.0, 0.6], 0.3, 1);
        let (settled, _) = a.settle_by_raised_hand(&hand_and_knee).unwrap();
        for (k, site) in settled.sites.iter().enumerate() {
            assert_eq!(
                site.tag, truth[k],
                "{}: {:#?}",
                site.site, settled.decisions
            );
        }
        let feet = settled
            .decision(DecisionKind::Pairing)
            .expect("a pairing decision");
        assert_eq!(feet.what, "foot: the lifted right knee", "{feet:?}");
        assert!(feet.confidence > 0.9, "{feet:?}");
    }

    #[test]
    fn a_wrist_taken_for_the_pelvis_is_put_right_when_both_hands_rise() {
        let (assigner, truth) = take(true, [0.0, 0.0], 0.0, 1);
        let mut a = assigner.assign(&SensorLayout::feet()).unwrap();
        // The pelvis and the left wrist exchanged, as a hand resting by the hip can make them.
        let (p, l) = (a.sites[0].tag.clone(), a.sites[2].tag.clone());
        a.sites[0].tag = l;
        a.sites[2].tag = p;
        // The right hand alone raised: nothing tells the pelvis from the left hand, which stays as it was.
        let (hand_only, _) = take(true, [0.0, 0.6], 0.3, 1);
        let (unchanged, _) = a.clone().settle_by_raised_hand(&hand_only).unwrap();
        assert_eq!(unchanged.tag_of("pelvis"), a.tag_of("pelvis"));
        // The prompt: the left hand at the shoulder (1.4 m), the right above the head (1.9 m), the right
        // knee lifted. The pelvis is the tag that stayed low, and every site is right.
        let (prompt, _) = take(true, [0.55, 1.05], 0.3, 1);
        let (settled, margin) = a.clone().settle_by_raised_hand(&prompt).unwrap();
        for (k, site) in settled.sites.iter().enumerate() {
            assert_eq!(
                site.tag, truth[k],
                "{}: {:#?}",
                site.site, settled.decisions
            );
        }
        assert!(margin > 0.35, "{margin}");
        let pelvis = settled.decision(DecisionKind::Pelvis).unwrap();
        assert!(pelvis.what.contains("stayed low"), "{pelvis:?}");
        assert!(pelvis.confidence > 0.9, "{pelvis:?}");
        assert!(!settled.needs_prompt(0.9), "{:#?}", settled.decisions);
        // A pelvis the prompt confirms keeps the higher of the two confidences.
        let right = settled.clone().with_pelvis(&truth[0], 0.5).unwrap();
        assert_eq!(
            right.decision(DecisionKind::Pelvis).unwrap().confidence,
            pelvis.confidence
        );
        assert!(matches!(
            settled.with_pelvis(&truth[1], 1.0),
            Err(AssignError::NotPelvisOrWrist { .. })
        ));
    }

    #[test]
    fn what_cannot_be_assigned_says_why() {
        let (assigner, _) = take(false, [0.0, 0.0], 0.0, 0);
        let mut other = SensorLayout::feet();
        other.name = "spider".into();
        assert!(matches!(
            assigner.assign(&other),
            Err(AssignError::UnsupportedLayout(_))
        ));
        let mut few = TagAssigner::new(
            Anchors::square(3.0),
            vec!["A0".into(), "A1".into(), "A2".into()],
        );
        few.add(0.0, "T0", "A0", 1.0);
        let e = few.assign(&SensorLayout::feet()).unwrap_err();
        assert!(
            e.to_string()
                .contains("6 sites but 1 tags ranged the anchors: T0"),
            "{e}"
        );
    }
}
