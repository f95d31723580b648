//! Animals: quadruped sensor layouts, foot contacts and locking, gait cycles, and the quadruped evaluation.
//!
//! ```text
//! skeleton (rig or BVH) ─▶ QuadrupedParts (legs, spine, neck, tail found by shape and names)
//!     ─▶ quadruped layout (withers, head, four feet [+ pelvis, tail, knees]) ─▶ sim / devices ─▶ solver
//!     (WiP-SI or MDS: sites only) ─▶ ContactDetector ─▶ FootLock ─▶ GaitAnalysis (cycles, template, pattern)
//!     ─▶ animal::retarget (two-bone legs, FABRIK spine / neck / tail)
//! ```
//!
//! Everything here works on any quadruped skeleton: [`QuadrupedParts::detect`] finds the parts from the
//! skeleton's shape (the four lowest leaves are the feet; legs run up to where they branch off the body; the
//! branch nearer the head is the withers) and name hints (`head`, `tail`, and `left` / `right` for the side
//! of a leg; without them the side is where the leg leaves the body), any case.

pub mod contact;
pub mod gait;
pub mod procedural;
pub mod retarget;

use crate::skeleton::{JointSet, SensorLayout};
use glam::DVec3;

/// Foot order used everywhere in this module: front left, front right, rear left, rear right.
pub const FEET: [&str; 4] = ["front_left", "front_right", "rear_left", "rear_right"];

/// The four feet's places among a quadruped layout's sites ([`quadruped_layout`]: withers, head, then the
/// feet in [`FEET`] order).
pub const FOOT_SITES: [usize; 4] = [2, 3, 4, 5];

/// The parts of a quadruped skeleton, as joint indices.
#[derive(Clone, Debug, PartialEq)]
pub struct QuadrupedParts {
    /// Each leg from its first joint below the body to the foot (a leaf), in [`FEET`] order.
    pub legs: [Vec<usize>; 4],
    /// From the pelvis (where the rear legs branch off) to the withers (where the front legs do), inclusive.
    pub spine: Vec<usize>,
    /// From the first joint after the withers to the head, inclusive.
    pub neck: Vec<usize>,
    /// Tail joints root first (empty when the skeleton has none named `tail`).
    pub tail: Vec<usize>,
    /// The skeleton's root joint (an ancestor of the pelvis, or the pelvis itself).
    pub root: usize,
}

impl QuadrupedParts {
    /// Finds the parts of a quadruped from joint names, parents (parents before children) and rest world
    /// positions (Y up). The error says which part could not be found.
    pub fn detect(
        names: &[String],
        parents: &[Option<usize>],
        rest: &[DVec3],
    ) -> Result<Self, crate::rig::RigMapError> {
        let n = names.len();
        let mut children = vec![Vec::new(); n];
        for (c, p) in parents.iter().enumerate() {
            if let Some(p) = p {
                children[*p].push(c);
            }
        }
        let lower: Vec<String> = names.iter().map(|s| s.to_lowercase()).collect();
        let ancestors = |mut j: usize| {
            let mut v = vec![j];
            while let Some(p) = parents[j] {
                v.push(p);
                j = p;
            }
            v
        };
        let head = (0..n)
            .find(|&j| lower[j].contains("head") && !lower[j].ends_with(".end"))
            .ok_or("no joint is named like a head (`head` in the name)")?;
        let in_head = |j: usize| ancestors(j).contains(&head);
        let is_tail = |j: usize| ancestors(j).iter().any(|&a| lower[a].contains("tail"));
        let mut leaves: Vec<usize> = (0..n)
            .filter(|&j| children[j].is_empty() && !in_head(j) && !is_tail(j))
            .collect();
        leaves.sort_by(|&a, &b| rest[a].y.total_cmp(&rest[b].y));
        if leaves.len() < 4 {
            return Err(format!(
                "a quadruped needs four feet (leaf joints outside the head and tail); found {}",
                leaves.len()
            )
            .into());
        }
        let feet = &leaves[..4];
        // Each leg runs up from its foot to where it branches off the body.
        let mut chains = Vec::new();
        for &f in feet {
            let mut chain = vec![f];
            let mut j = f;
            while let Some(p) = parents[j] {
                if children[p].len() > 1 {
                    break;
                }
                chain.push(p);
                j = p;
            }
            let attach = parents[j]
                .ok_or_else(|| format!("the leg of `{}` reaches the skeleton's root", names[f]))?;
            chain.reverse();
            chains.push((attach, chain));
        }
        let mut attaches: Vec<usize> = chains.iter().map(|c| c.0).collect();
        attaches.sort();
        attaches.dedup();
        if attaches.len() != 2 || chains.iter().filter(|c| c.0 == attaches[0]).count() != 2 {
            return Err(format!(
                "the four feet ({}) must branch off the body in two pairs; they branch off at {}",
                feet.iter()
                    .map(|&f| names[f].as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                attaches
                    .iter()
                    .map(|&a| names[a].as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
            .into());
        }
        // The withers is the attachment nearer the head, the pelvis the other.
        let horiz = |v: DVec3| DVec3::new(v.x, 0.0, v.z);
        let (withers, pelvis) = if horiz(rest[attaches[0]] - rest[head]).length()
            < horiz(rest[attaches[1]] - rest[head]).length()
        {
            (attaches[0], attaches[1])
        } else {
            (attaches[1], attaches[0])
        };
        let forward = horiz(rest[withers] - rest[pelvis]).normalize_or(DVec3::Z);
        let left = DVec3::Y.cross(forward);
        let mut legs: [Vec<usize>; 4] = Default::default();
        for (attach, chain) in chains {
            let front = attach == withers;
            let foot = *chain.last().unwrap();
            // The side: from the names when they say it, else where the leg leaves the body.
            let named = chain.iter().find_map(|&j| {
                if lower[j].contains("left") {
                    Some(true)
                } else if lower[j].contains("right") {
                    Some(false)
                } else {
                    None
                }
            });
            let is_left = named.unwrap_or_else(|| (rest[chain[0]] - rest[attach]).dot(left) > 0.0);
            let slot = match (front, is_left) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            };
            if !legs[slot].is_empty() {
                return Err(format!(
                    "two feet are the {} foot (`{}` and `{}`)",
                    FEET[slot],
                    names[*legs[slot].last().unwrap()],
                    names[foot]
                )
                .into());
            }
            legs[slot] = chain;
        }
        let path = |from: usize, to: usize| -> Option<Vec<usize>> {
            let a = ancestors(to);
            let k = a.iter().position(|&j| j == from)?;
            Some(a[..=k].iter().rev().copied().collect())
        };
        let spine = path(pelvis, withers).ok_or_else(|| {
            format!(
                "the withers (`{}`) is not below the pelvis (`{}`) in the hierarchy",
                names[withers], names[pelvis]
            )
        })?;
        let neck_path = path(withers, head).ok_or_else(|| {
            format!(
                "the head (`{}`) is not below the withers (`{}`)",
                names[head], names[withers]
            )
        })?;
        let neck = neck_path[1..].to_vec();
        if neck.is_empty() {
            return Err("the head is the withers itself".into());
        }
        let tail: Vec<usize> = (0..n)
            .filter(|&j| lower[j].contains("tail") || (is_tail(j) && children[j].is_empty()))
            .collect();
        let root = *ancestors(pelvis).last().unwrap();
        Ok(Self {
            legs,
            spine,
            neck,
            tail,
            root,
        })
    }

    /// The withers joint (where the front legs branch off).
    pub fn withers(&self) -> usize {
        *self.spine.last().unwrap()
    }

    /// The pelvis joint (where the rear legs branch off).
    pub fn pelvis(&self) -> usize {
        self.spine[0]
    }

    /// The head joint.
    pub fn head(&self) -> usize {
        *self.neck.last().unwrap()
    }

    /// The foot (last joint) of each leg.
    pub fn feet(&self) -> [usize; 4] {
        [0, 1, 2, 3].map(|k| *self.legs[k].last().unwrap())
    }
}

/// Optional extra tags of a quadruped layout, beyond withers, head and four feet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QuadrupedExtras {
    /// A tag on the pelvis.
    pub pelvis: bool,
    /// A tag on the tail's tip.
    pub tail: bool,
    /// Tags on the four knees (the joint two above each foot).
    pub knees: bool,
}

impl QuadrupedExtras {
    /// Parses a layout name: `quadruped`, optionally followed by `+pelvis`, `+tail`, `+knees` in any order.
    pub fn parse(layout: &str) -> Result<Self, crate::SettingError> {
        let mut parts = layout.split('+');
        if parts.next() != Some("quadruped") {
            return Err(format!(
                "`{layout}` is not a quadruped layout (`quadruped`, `quadruped+pelvis`, `quadruped+tail+knees`, …)"
            ).into());
        }
        let mut x = Self::default();
        for p in parts {
            match p {
                "pelvis" => x.pelvis = true,
                "tail" => x.tail = true,
                "knees" => x.knees = true,
                other => {
                    return Err(format!(
                        "unknown extra `{other}` in layout `{layout}` (known: pelvis, tail, knees)"
                    )
                    .into());
                }
            }
        }
        Ok(x)
    }

    /// What each site of the layout is, in [`quadruped_layout`]'s order: `withers`, `head`, the feet
    /// ([`FEET`]), then `pelvis`, `tail`, and the knees (`front_left_knee`, …) where present.
    pub fn site_roles(&self) -> Vec<String> {
        let mut roles = vec!["withers".to_string(), "head".to_string()];
        roles.extend(FEET.iter().map(|f| f.to_string()));
        if self.pelvis {
            roles.push("pelvis".into());
        }
        if self.tail {
            roles.push("tail".into());
        }
        if self.knees {
            roles.extend(FEET.iter().map(|f| format!("{f}_knee")));
        }
        roles
    }
}

/// The quadruped layout on `skeleton`: withers (the root site), head, the four feet in [`FEET`] order,
/// then the extras (pelvis, tail tip, knees). Six sites without extras: what WiP-SI measures; more sites
/// need the geometric solver.
pub fn quadruped_layout(
    name: &str,
    skeleton: &JointSet,
    parts: &QuadrupedParts,
    extras: QuadrupedExtras,
) -> Result<SensorLayout, crate::rig::RigMapError> {
    let mut sites = vec![parts.withers(), parts.head()];
    sites.extend(parts.feet());
    if extras.pelvis {
        sites.push(parts.pelvis());
    }
    if extras.tail {
        let tip = *parts
            .tail
            .last()
            .ok_or("layout asks for a tail tag but the skeleton has no tail")?;
        sites.push(tip);
    }
    if extras.knees {
        for leg in &parts.legs {
            if leg.len() < 3 {
                return Err(format!(
                    "layout asks for knee tags but the leg ending at `{}` has only {} joints",
                    skeleton.names[*leg.last().unwrap()],
                    leg.len()
                )
                .into());
            }
            sites.push(leg[leg.len() - 3]);
        }
    }
    let names: Vec<&str> = sites.iter().map(|&j| skeleton.names[j].as_str()).collect();
    Ok(SensorLayout::new(name, skeleton.clone(), &names)?)
}

/// A quadruped clip's skeleton, parts and layout together (what the evaluation and `drive` need).
#[derive(Clone, Debug)]
pub struct QuadrupedSetup {
    /// The parts found on the clip's skeleton.
    pub parts: QuadrupedParts,
    /// The sensor layout on the clip's skeleton.
    pub layout: SensorLayout,
}

impl QuadrupedSetup {
    /// Finds the parts on `clip`'s skeleton (from its first frame) and builds the layout named `layout`
    /// (see [`QuadrupedExtras::parse`]).
    pub fn for_clip(
        clip: &crate::motion::Clip,
        layout: &str,
    ) -> Result<Self, crate::rig::RigMapError> {
        let extras = QuadrupedExtras::parse(layout)?;
        let parts =
            QuadrupedParts::detect(&clip.skeleton.names, &clip.skeleton.parents, clip.frame(0))
                .map_err(|e| format!("{}: {e}", clip.source))?;
        let layout = quadruped_layout(layout, &clip.skeleton, &parts, extras)?;
        Ok(Self { parts, layout })
    }

    /// The layout named `layout` on a quadruped rig's own skeleton (for captures and recordings whose
    /// tags are named after the rig's joints).
    pub fn for_rig(
        rig: &crate::animal::retarget::QuadrupedRetargeter,
        layout: &str,
    ) -> Result<Self, crate::rig::RigMapError> {
        let extras = QuadrupedExtras::parse(layout)?;
        let set = rig.skeleton().joint_set("rig");
        let parts = rig.parts().clone();
        let layout = quadruped_layout(layout, &set, &parts, extras)?;
        Ok(Self { parts, layout })
    }
}

/// A body frame on the ground: origin under the withers, +Z along the heading (from the rear feet to the
/// front feet and from the withers to the head), +Y up. Gait templates are kept in it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyFrame {
    /// The origin (y = 0).
    pub origin: DVec3,
    /// Heading, a horizontal unit vector.
    pub forward: DVec3,
}

impl BodyFrame {
    /// The frame of one set of quadruped sites (withers, head, four feet first, as in [`quadruped_layout`]).
    pub fn from_sites(sites: &[DVec3]) -> Self {
        let horiz = |v: DVec3| DVec3::new(v.x, 0.0, v.z);
        let front = 0.5 * (sites[2] + sites[3]);
        let rear = 0.5 * (sites[4] + sites[5]);
        let f = horiz(front - rear) + 0.5 * horiz(sites[1] - sites[0]);
        Self {
            origin: horiz(sites[0]),
            forward: f.normalize_or(DVec3::Z),
        }
    }

    fn left(&self) -> DVec3 {
        DVec3::Y.cross(self.forward)
    }

    /// World → body coordinates.
    pub fn to_body(&self, p: DVec3) -> DVec3 {
        let d = p - self.origin;
        DVec3::new(d.dot(self.left()), d.y, d.dot(self.forward))
    }

    /// Body → world coordinates.
    pub fn to_world(&self, b: DVec3) -> DVec3 {
        self.origin + self.left() * b.x + DVec3::Y * b.y + self.forward * b.z
    }
}

/// Withers height above the feet (sites in the `quadruped` layout's order: withers, head, four feet),
/// median over frames: the scale the pipeline's thresholds (stance, contacts) were chosen with. A body
/// that rests for much of a take gets a smaller one than it stands at, which holds its resting paws to
/// the floor more firmly; scaling them by [`standing_withers_height`] instead was measured and not kept
/// (`docs/measurements.md`).
pub fn withers_height(frames: &[Vec<DVec3>]) -> f64 {
    let mut v = heights_over_feet(frames);
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// The height the withers stand above the feet (layout order as [`withers_height`]): the median over the
/// frames where the body stands, those at least half as high as its 95th-percentile height. An animal
/// that lies down for much of a take (a resting dog's withers sit a tenth to a fifth as high as they
/// stand) keeps its standing body's height. The metrics' contact rule is scaled by it
/// (`docs/metrics.md`).
pub fn standing_withers_height(frames: &[Vec<DVec3>]) -> f64 {
    let mut v = heights_over_feet(frames);
    v.sort_by(f64::total_cmp);
    let Some(&high) = v.get(v.len() * 19 / 20) else {
        return 0.0;
    };
    let standing: Vec<f64> = v.into_iter().filter(|&h| h >= 0.5 * high).collect();
    standing.get(standing.len() / 2).copied().unwrap_or(high)
}

/// The withers' height over the mean of the four feet, frame by frame (finite ones only).
fn heights_over_feet(frames: &[Vec<DVec3>]) -> Vec<f64> {
    frames
        .iter()
        .map(|s| s[0].y - (s[2].y + s[3].y + s[4].y + s[5].y) / 4.0)
        .filter(|h| h.is_finite())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{RigSkeleton, generate};

    fn rig_parts(spec: &generate::RigSpec) -> (RigSkeleton, QuadrupedParts) {
        let sk = RigSkeleton::from_gltf(&spec.to_glb().unwrap(), spec.name).unwrap();
        let rest: Vec<DVec3> = sk.rest_positions().iter().map(|p| p.as_dvec3()).collect();
        let parts = QuadrupedParts::detect(&sk.names, &sk.parents, &rest).unwrap();
        (sk, parts)
    }

    #[test]
    fn the_project_quadrupeds_are_found_by_shape() {
        for spec in [generate::camel(), generate::donkey()] {
            let (sk, p) = rig_parts(&spec);
            let name = |j: usize| sk.names[j].as_str();
            assert_eq!(name(p.withers()), "Withers", "{}", spec.name);
            assert_eq!(name(p.pelvis()), "Pelvis");
            assert_eq!(name(p.head()), "Head");
            assert_eq!(
                p.feet().map(name),
                [
                    "FrontLeftHoof",
                    "FrontRightHoof",
                    "RearLeftHoof",
                    "RearRightHoof"
                ]
            );
            assert_eq!(p.legs[0].len(), 4);
            assert_eq!(
                p.tail.iter().map(|&j| name(j)).collect::<Vec<_>>(),
                ["Tail1", "Tail2"]
            );
        }
    }

    #[test]
    fn layouts_take_extras_and_refuse_unknown_ones() {
        let spec = generate::camel();
        let (sk, p) = rig_parts(&spec);
        let set = JointSet {
            name: "camel".into(),
            names: sk.names.clone(),
            parents: sk.parents.clone(),
        };
        let l = quadruped_layout("quadruped", &set, &p, QuadrupedExtras::default()).unwrap();
        assert_eq!(l.sites.len(), 6);
        assert_eq!(l.sites[0].name, "Withers");
        let x = QuadrupedExtras::parse("quadruped+tail+knees+pelvis").unwrap();
        let l = quadruped_layout("q", &set, &p, x).unwrap();
        assert_eq!(l.sites.len(), 12);
        assert!(l.site_names().contains(&"Tail2".to_string()));
        assert!(l.site_names().contains(&"RearLeftStifle".to_string()));
        let e = QuadrupedExtras::parse("quadruped+wings").unwrap_err();
        assert!(e.to_string().contains("wings"), "{e}");
        assert!(QuadrupedExtras::parse("feet").is_err());
    }

    #[test]
    fn skeletons_without_a_head_or_four_feet_are_refused_with_a_reason() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let y = |v: f64| DVec3::new(0.0, v, 0.0);
        // A snake: a head but no legs.
        let e = QuadrupedParts::detect(
            &names(&["Body", "Neck", "Head"]),
            &[None, Some(0), Some(1)],
            &[y(0.1), y(0.1), y(0.1)],
        )
        .unwrap_err();
        assert!(e.to_string().contains("four feet"), "{e}");
        // Legs but nothing named like a head.
        let e = QuadrupedParts::detect(
            &names(&["Body", "A", "B", "C", "D"]),
            &[None, Some(0), Some(0), Some(0), Some(0)],
            &[y(1.0), y(0.0), y(0.0), y(0.0), y(0.0)],
        )
        .unwrap_err();
        assert!(e.to_string().contains("head"), "{e}");
    }

    #[test]
    fn the_withers_height_is_the_standing_bodys_though_it_lies_down_for_most_of_the_take() {
        // Withers 0.45 m above the paws for 30 frames, then lying (0.08 m) for 70.
        let frame = |h: f64| {
            let mut s = vec![
                DVec3::new(0.0, h + 0.03, 0.0),
                DVec3::new(0.0, h + 0.1, 0.3),
            ];
            s.extend([DVec3::new(0.0, 0.03, 0.0); 4]);
            s
        };
        let frames: Vec<Vec<DVec3>> = (0..100)
            .map(|f| frame(if f < 30 { 0.45 } else { 0.08 }))
            .collect();
        assert!((standing_withers_height(&frames) - 0.45).abs() < 1e-12);
        assert!((standing_withers_height(&frames[30..]) - 0.08).abs() < 1e-12);
        assert!((standing_withers_height(&frames[..1]) - 0.45).abs() < 1e-12);
        assert_eq!(standing_withers_height(&[]), 0.0);
        // The pipeline's scale is the plain median.
        assert!((withers_height(&frames) - 0.08).abs() < 1e-12);
    }

    #[test]
    fn body_frames_round_trip() {
        let sites = [
            DVec3::new(1.0, 1.0, 2.0),
            DVec3::new(1.5, 1.2, 2.5),
            DVec3::new(1.4, 0.0, 2.2),
            DVec3::new(1.2, 0.0, 2.4),
            DVec3::new(0.4, 0.0, 1.4),
            DVec3::new(0.2, 0.0, 1.6),
        ];
        let bf = BodyFrame::from_sites(&sites);
        for s in sites {
            assert!((bf.to_world(bf.to_body(s)) - s).length() < 1e-12);
        }
        assert!(bf.to_body(sites[1]).z > 0.0, "the head is ahead");
    }
}
