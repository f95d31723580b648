//! The wearer's body in the radios' paths, as the site tracker expects it.
//!
//! A range whose path crosses the body reads long: the direct path is delayed or lost in the body
//! (non-line-of-sight), so the body never makes a range shorter. Seen from floor anchors, a few centimetres
//! common to a site's ranges read as height, the direction three floor anchors see worst; the ranges
//! between sites that cross the torso read tens of centimetres long. The tracker sketches the body from its
//! own estimates of the sites ([`BodySketch`]: the torso a capsule from the pelvis most of the way up to the
//! head, each leg a capsule from the pelvis to its knee or foot site) and takes from each range the excess
//! that a path crossing the sketch is expected to carry ([`BodyShadow`]: a constant for any crossing and a
//! share of the length inside).
//!
//! It applies to a person's layouts (the SMPL skeleton with the pelvis first, a head site and at least one
//! leg site: [`ShadowSites::of`]), and [`ShadowUse`] says for which sources.

use crate::linalg::point_segment_distance_sq;
use crate::skeleton::{SensorLayout, smpl};
use glam::DVec3;

/// Points along a path at which the sketch is tested.
const SAMPLES: usize = 16;
/// Share of the pelvis–head span the torso's capsule covers: the head site sits above the shoulders, and
/// a path between the head and a wrist at the shoulder's height must not count the neck as torso.
const TORSO_SHARE: f64 = 0.85;
/// Most leg sites a sketch holds (knees and feet of both legs).
const MAX_LEGS: usize = 4;

/// For which sources the tracker takes the body's expected excess from the ranges.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShadowUse {
    /// Never: every range is taken as measured.
    Off,
    /// Once a subject's radios have reported a link quality below 1 ([`crate::pwd::PwdFrame::quality`]):
    /// radios that report a weak direct path are radios whose paths the body lengthens, while a source that
    /// reports none (the paper's noise model, whose errors are unbiased; a log without link quality) is
    /// taken as measured.
    WhereQualityReported,
    /// Always.
    On,
}

impl ShadowUse {
    /// Reads `off`, `auto` ([`ShadowUse::WhereQualityReported`]) or `on`.
    pub fn parse(text: &str) -> Result<Self, crate::SettingError> {
        match text.trim() {
            "off" => Ok(Self::Off),
            "auto" => Ok(Self::WhereQualityReported),
            "on" => Ok(Self::On),
            other => Err(format!("body shadow `{other}`: expected off, auto or on").into()),
        }
    }
}

/// The excess a range is expected to carry where its path crosses the sketched body
/// ([`crate::solve::TrackerSettings::shadow`]). The defaults were chosen on simulated Bandai Namco dataset 1
/// under the realistic noise model (docs/measurements.md); real radios' excess through a body differs
/// and can be set here.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyShadow {
    /// For which sources it applies.
    pub when: ShadowUse,
    /// Excess of any range whose path crosses the sketch, metres.
    pub excess_m: f64,
    /// Further excess per metre of the path inside the sketch.
    pub excess_per_m: f64,
    /// Radius of the torso's capsule, metres.
    pub torso_radius_m: f64,
    /// Radius of each leg's capsule, metres (one capsule from the pelvis to the knee or foot stands for a
    /// bent leg, and the hips around the pelvis).
    pub leg_radius_m: f64,
    /// Length at each end of a path never counted inside: a tag sits on the skin, facing out. Metres.
    pub clearance_m: f64,
}

impl Default for BodyShadow {
    fn default() -> Self {
        Self {
            when: ShadowUse::WhereQualityReported,
            excess_m: 0.07,
            excess_per_m: 0.4,
            torso_radius_m: 0.13,
            leg_radius_m: 0.12,
            clearance_m: 0.10,
        }
    }
}

impl BodyShadow {
    /// The numeric values with their names, for validation.
    pub(crate) fn values(&self) -> [(&'static str, f64); 5] {
        [
            ("shadow.excess_m", self.excess_m),
            ("shadow.excess_per_m", self.excess_per_m),
            ("shadow.torso_radius_m", self.torso_radius_m),
            ("shadow.leg_radius_m", self.leg_radius_m),
            ("shadow.clearance_m", self.clearance_m),
        ]
    }

    /// Whether it applies to a subject whose radios have (`quality_reported`) or have not reported a link
    /// quality below 1.
    pub fn applies(&self, quality_reported: bool) -> bool {
        match self.when {
            ShadowUse::Off => false,
            ShadowUse::WhereQualityReported => quality_reported,
            ShadowUse::On => true,
        }
    }
}

/// Which of a layout's sites the sketch is drawn from: the pelvis (site 0), the head and the legs' ends.
#[derive(Clone, Debug, PartialEq)]
pub struct ShadowSites {
    /// The head's site index.
    pub head: usize,
    /// The sites on the knees, ankles or feet, in site order.
    pub legs: Vec<usize>,
}

impl ShadowSites {
    /// The sketch's sites on a person's layout, or `None` where the layout is not a person's (another
    /// skeleton, the pelvis not first, no head or no leg site).
    pub fn of(layout: &SensorLayout) -> Option<Self> {
        if layout.joints.name != "smpl24" || layout.sites.first()?.joint != smpl::PELVIS {
            return None;
        }
        let head = layout.sites.iter().position(|s| s.joint == smpl::HEAD)?;
        let leg_joints = [
            smpl::L_KNEE,
            smpl::R_KNEE,
            smpl::L_ANKLE,
            smpl::R_ANKLE,
            smpl::L_FOOT,
            smpl::R_FOOT,
        ];
        let legs: Vec<usize> = layout
            .sites
            .iter()
            .enumerate()
            .filter(|(_, s)| leg_joints.contains(&s.joint))
            .map(|(k, _)| k)
            .take(MAX_LEGS)
            .collect();
        (!legs.is_empty()).then_some(Self { head, legs })
    }

    /// The sketch from one position per site (`None` where a site it needs has no estimate).
    pub fn sketch(&self, positions: &[Option<DVec3>]) -> Option<BodySketch> {
        let pelvis = (*positions.first()?)?;
        let head = (*positions.get(self.head)?)?;
        let mut legs = [None; MAX_LEGS];
        for (slot, &site) in legs.iter_mut().zip(&self.legs) {
            *slot = Some((*positions.get(site)?)?);
        }
        Some(BodySketch {
            pelvis,
            torso_top: pelvis + (head - pelvis) * TORSO_SHARE,
            legs,
        })
    }
}

/// A person's body sketched from the tracker's estimates of the sites.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodySketch {
    pelvis: DVec3,
    torso_top: DVec3,
    legs: [Option<DVec3>; MAX_LEGS],
}

impl BodySketch {
    /// Length, metres, of the straight path `a → b` inside the sketch, leaving out `clearance_m` at each
    /// end; with `with_legs` false the torso alone counts. A path between two sites runs along the limbs
    /// (the pelvis to a foot down the leg), where a straight leg says the whole path is inside and the body
    /// crosses far less of it: there the torso alone is counted.
    pub fn inside_length(&self, shadow: &BodyShadow, a: DVec3, b: DVec3, with_legs: bool) -> f64 {
        let length = (b - a).length();
        let interior = length - 2.0 * shadow.clearance_m;
        if interior <= 0.0 {
            return 0.0;
        }
        let dir = (b - a) / length;
        let start = a + dir * shadow.clearance_m;
        let step = interior / SAMPLES as f64;
        let (torso_r2, leg_r2) = (
            shadow.torso_radius_m * shadow.torso_radius_m,
            shadow.leg_radius_m * shadow.leg_radius_m,
        );
        let inside =
            (0..SAMPLES)
                .filter(|&k| {
                    let p = start + dir * (step * (k as f64 + 0.5));
                    point_segment_distance_sq(p, self.pelvis, self.torso_top) < torso_r2
                        || (with_legs
                            && self.legs.iter().flatten().any(|&end| {
                                point_segment_distance_sq(p, self.pelvis, end) < leg_r2
                            }))
                })
                .count();
        interior * inside as f64 / SAMPLES as f64
    }

    /// The excess, metres, a range along `a → b` is expected to carry (0 where its path does not cross the
    /// sketch).
    pub fn excess(&self, shadow: &BodyShadow, a: DVec3, b: DVec3, with_legs: bool) -> f64 {
        let inside = self.inside_length(shadow, a, b, with_legs);
        if inside > 0.0 {
            shadow.excess_m + shadow.excess_per_m * inside
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A person standing upright at the origin: pelvis 1 m up, head 1.6 m, wrists at the sides at the
    /// pelvis's height, feet below the hips.
    fn standing() -> Vec<Option<DVec3>> {
        let mut p = vec![None; 6];
        p[0] = Some(DVec3::new(0.0, 1.0, 0.0));
        p[1] = Some(DVec3::new(0.0, 1.6, 0.0));
        p[2] = Some(DVec3::new(0.3, 1.0, 0.0));
        p[3] = Some(DVec3::new(-0.3, 1.0, 0.0));
        p[4] = Some(DVec3::new(0.1, 0.05, 0.0));
        p[5] = Some(DVec3::new(-0.1, 0.05, 0.0));
        p
    }

    #[test]
    fn paths_through_the_torso_or_down_the_legs_carry_an_excess_and_open_ones_none() {
        let sites = ShadowSites::of(&SensorLayout::feet()).expect("a person's layout");
        assert_eq!((sites.head, sites.legs.clone()), (1, vec![4, 5]));
        let body = sites.sketch(&standing()).expect("every site placed");
        let shadow = BodyShadow::default();
        let pos = standing();
        let at = |k: usize| pos[k].unwrap();
        // The pelvis tag to an anchor on the floor half a metre behind it: its path leaves down along the
        // legs; to one 3 m away it leaves the body within the tag's clearance.
        let near = body.excess(&shadow, at(0), DVec3::new(0.0, 0.0, -0.5), true);
        assert!(near > shadow.excess_m, "{near}");
        assert_eq!(
            body.excess(&shadow, at(0), DVec3::new(0.0, 0.0, -3.0), true),
            0.0
        );
        // A wrist at the side to an anchor in front of the body: clear of it.
        assert_eq!(
            body.excess(&shadow, at(2), DVec3::new(0.0, 0.0, 3.0), true),
            0.0
        );
        // The left wrist to the right one across the body crosses the torso; the head to a foot runs
        // down the body, inside the torso's capsule for part of its length.
        assert!(body.excess(&shadow, at(2), at(3), false) > 0.0);
        let head_foot = body.inside_length(&shadow, at(1), at(4), false);
        assert!((0.3..0.9).contains(&head_foot), "{head_foot}");
        // Down the legs: counted against an anchor; between two sites only the torso's few centimetres
        // around the pelvis count.
        let knee_level = DVec3::new(0.1, 0.5, 0.0);
        assert!(body.inside_length(&shadow, at(0), knee_level, true) > 0.2);
        assert!(body.inside_length(&shadow, at(0), knee_level, false) < 0.05);
        // A path shorter than the two clearances is never inside.
        assert_eq!(
            body.inside_length(&shadow, at(0), at(0) + DVec3::X * 0.15, true),
            0.0
        );
    }

    #[test]
    fn only_a_persons_layout_with_its_head_and_a_leg_placed_is_sketched() {
        assert!(ShadowSites::of(&SensorLayout::knees()).is_some_and(|s| s.legs == vec![4, 5]));
        assert_eq!(ShadowSites::of(&SensorLayout::quadruped_sites()), None);
        let sites = ShadowSites::of(&SensorLayout::feet()).unwrap();
        let mut pos = standing();
        pos[5] = None;
        assert_eq!(sites.sketch(&pos), None);
        assert_eq!(
            ShadowUse::parse("auto").unwrap(),
            ShadowUse::WhereQualityReported
        );
        assert!(ShadowUse::parse("maybe").is_err());
        let shadow = BodyShadow::default();
        assert!(shadow.applies(true) && !shadow.applies(false));
        let on = BodyShadow {
            when: ShadowUse::On,
            ..shadow
        };
        assert!(on.applies(false));
    }
}
