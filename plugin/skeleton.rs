//! Joint sets, sensor layouts and ground anchors.
//!
//! A [`JointSet`] names the joints a pose carries and how they hang together (parents). Full human bodies use
//! [`JointSet::smpl24`]. A [`SensorLayout`] says which joints carry a UWB tag (the *sites*); its
//! end-effectors are the sites other than the root. [`Anchors`] are the three fixed ground nodes whose
//! frame is the world frame (origin at `anchor_o`, +X towards `anchor_x`, floor through all three, +Y up).
//!
//! Other morphologies (animals) are declared the same way, by name, through [`LayoutRegistry`].

use glam::DVec3;
use std::collections::BTreeMap;

/// SMPL-24 joint names in SMPL order. Index `i` here is joint `i` everywhere in the project.
pub const SMPL24_NAMES: [&str; 24] = [
    "pelvis",
    "l_hip",
    "r_hip",
    "spine1",
    "l_knee",
    "r_knee",
    "spine2",
    "l_ankle",
    "r_ankle",
    "spine3",
    "l_foot",
    "r_foot",
    "neck",
    "l_collar",
    "r_collar",
    "head",
    "l_shoulder",
    "r_shoulder",
    "l_elbow",
    "r_elbow",
    "l_wrist",
    "r_wrist",
    "l_hand",
    "r_hand",
];

/// SMPL-24 parents (`-1` for the root).
pub const SMPL24_PARENTS: [i32; 24] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
];

/// Named SMPL-24 joint indices, so code reads `smpl::L_FOOT` instead of `10`.
pub mod smpl {
    #![allow(missing_docs)]
    pub const PELVIS: usize = 0;
    pub const L_HIP: usize = 1;
    pub const R_HIP: usize = 2;
    pub const SPINE1: usize = 3;
    pub const L_KNEE: usize = 4;
    pub const R_KNEE: usize = 5;
    pub const SPINE2: usize = 6;
    pub const L_ANKLE: usize = 7;
    pub const R_ANKLE: usize = 8;
    pub const SPINE3: usize = 9;
    pub const L_FOOT: usize = 10;
    pub const R_FOOT: usize = 11;
    pub const NECK: usize = 12;
    pub const L_COLLAR: usize = 13;
    pub const R_COLLAR: usize = 14;
    pub const HEAD: usize = 15;
    pub const L_SHOULDER: usize = 16;
    pub const R_SHOULDER: usize = 17;
    pub const L_ELBOW: usize = 18;
    pub const R_ELBOW: usize = 19;
    pub const L_WRIST: usize = 20;
    pub const R_WRIST: usize = 21;
    pub const L_HAND: usize = 22;
    pub const R_HAND: usize = 23;
    /// Number of SMPL joints.
    pub const COUNT: usize = 24;
}

/// A named set of joints with a parent for each (a tree; the root's parent is `None`).
#[derive(Clone, Debug, PartialEq)]
pub struct JointSet {
    /// Name of the set, e.g. `smpl24` or `quadruped`.
    pub name: String,
    /// Joint names, in index order.
    pub names: Vec<String>,
    /// Parent index of each joint; `None` for the root.
    pub parents: Vec<Option<usize>>,
}

impl JointSet {
    /// The SMPL-24 skeleton used for all full human bodies.
    pub fn smpl24() -> Self {
        Self {
            name: "smpl24".into(),
            names: SMPL24_NAMES.iter().map(|s| s.to_string()).collect(),
            parents: SMPL24_PARENTS
                .iter()
                .map(|&p| (p >= 0).then_some(p as usize))
                .collect(),
        }
    }

    /// Declares a joint set. Fails when a parent index is out of range or not earlier in the list (which
    /// also rules out cycles), or when names repeat.
    pub fn new(name: &str, joints: &[(&str, Option<usize>)]) -> Result<Self, LayoutError> {
        let mut seen = std::collections::HashSet::new();
        for (i, (n, p)) in joints.iter().enumerate() {
            if !seen.insert(*n) {
                return Err(format!("joint set `{name}`: joint `{n}` is declared twice").into());
            }
            if let Some(p) = p
                && *p >= i
            {
                return Err(format!(
                    "joint set `{name}`: parent {p} of joint `{n}` (index {i}) must come before it"
                )
                .into());
            }
        }
        Ok(Self {
            name: name.into(),
            names: joints.iter().map(|(n, _)| n.to_string()).collect(),
            parents: joints.iter().map(|(_, p)| *p).collect(),
        })
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True when the set has no joints.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Index of a joint by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Bones as `(parent, child)` index pairs, in child order.
    pub fn bones(&self) -> Vec<(usize, usize)> {
        self.parents
            .iter()
            .enumerate()
            .filter_map(|(c, p)| p.map(|p| (p, c)))
            .collect()
    }
}

/// One UWB tag on the body: the site is named after the joint it sits on.
#[derive(Clone, Debug, PartialEq)]
pub struct Site {
    /// Site name (the joint's name).
    pub name: String,
    /// Index of the joint in the layout's joint set.
    pub joint: usize,
}

/// Where the tags sit on a body of a given joint set.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorLayout {
    /// Layout name (`feet`, `knees`, or a declared one).
    pub name: String,
    /// The joint set the layout's sites index into.
    pub joints: JointSet,
    /// The sites, root first.
    pub sites: Vec<Site>,
}

impl SensorLayout {
    /// The paper's placement: pelvis, head, wrists, feet.
    pub fn feet() -> Self {
        Self::on_smpl(
            "feet",
            &[
                smpl::PELVIS,
                smpl::HEAD,
                smpl::L_WRIST,
                smpl::R_WRIST,
                smpl::L_FOOT,
                smpl::R_FOOT,
            ],
        )
    }

    /// Pelvis, head, wrists and knees (the placement of UIP and others).
    pub fn knees() -> Self {
        Self::on_smpl(
            "knees",
            &[
                smpl::PELVIS,
                smpl::HEAD,
                smpl::L_WRIST,
                smpl::R_WRIST,
                smpl::L_KNEE,
                smpl::R_KNEE,
            ],
        )
    }

    fn on_smpl(name: &str, joints: &[usize]) -> Self {
        let set = JointSet::smpl24();
        let sites = joints
            .iter()
            .map(|&j| Site {
                name: set.names[j].clone(),
                joint: j,
            })
            .collect();
        Self {
            name: name.into(),
            joints: set,
            sites,
        }
    }

    /// A layout of bare sites, nothing known of the body between them: each site is a joint of its own,
    /// the first the root and the parent of the others. What a recording of an unknown body (an animal's
    /// withers, head and paws, named as its recorder named them) replays as; only sites-only solvers
    /// (the site tracker, MDS, WiP-SI for six sites) can reconstruct it.
    pub fn sites_only(name: &str, site_names: &[String]) -> Result<Self, LayoutError> {
        if site_names.len() < 2 {
            return Err(format!(
                "layout `{name}` needs at least two sites, got {}",
                site_names.len()
            )
            .into());
        }
        let joints = JointSet {
            name: "sites".into(),
            names: site_names.to_vec(),
            parents: (0..site_names.len())
                .map(|k| (k > 0).then_some(0))
                .collect(),
        };
        let names: Vec<&str> = site_names.iter().map(String::as_str).collect();
        Self::new(name, joints, &names)
    }

    /// The six sites of a quadruped as a capture setup names them (`layout = "quadruped"`): `withers`,
    /// `head`, `front_left`, `front_right`, `rear_left`, `rear_right` — the order the quadruped pipeline and
    /// `MocapQuadruped` read them in — as bare sites ([`SensorLayout::sites_only`]).
    pub fn quadruped_sites() -> Self {
        let names: Vec<String> = [
            "withers",
            "head",
            "front_left",
            "front_right",
            "rear_left",
            "rear_right",
        ]
        .map(String::from)
        .to_vec();
        Self::sites_only("quadruped", &names).expect("six sites")
    }

    /// Declares a layout on any joint set, sites given by joint name; the first site is the root site.
    pub fn new(name: &str, joints: JointSet, site_joints: &[&str]) -> Result<Self, LayoutError> {
        if site_joints.len() < 2 {
            return Err(format!(
                "layout `{name}` needs at least two sites, got {}",
                site_joints.len()
            )
            .into());
        }
        let mut sites = Vec::new();
        for s in site_joints {
            let joint = joints.index(s).ok_or_else(|| {
                format!(
                    "layout `{name}`: site `{s}` is not a joint of `{}`",
                    joints.name
                )
            })?;
            if sites.iter().any(|x: &Site| x.joint == joint) {
                return Err(format!("layout `{name}`: site `{s}` is listed twice").into());
            }
            sites.push(Site {
                name: s.to_string(),
                joint,
            });
        }
        Ok(Self {
            name: name.into(),
            joints,
            sites,
        })
    }

    /// Joint indices of the sites, in site order.
    pub fn site_joints(&self) -> Vec<usize> {
        self.sites.iter().map(|s| s.joint).collect()
    }

    /// Joint indices of the end-effectors: every site except the root site.
    pub fn end_effectors(&self) -> Vec<usize> {
        self.sites.iter().skip(1).map(|s| s.joint).collect()
    }

    /// The sites on a person's feet or ankles (SMPL-24 layouts only; none on other bodies), in site order:
    /// where the site tracker tests a person's stance.
    pub fn person_foot_sites(&self) -> Vec<usize> {
        if self.joints.name != "smpl24" {
            return Vec::new();
        }
        let feet = [smpl::L_FOOT, smpl::R_FOOT, smpl::L_ANKLE, smpl::R_ANKLE];
        self.sites
            .iter()
            .enumerate()
            .filter(|(_, site)| feet.contains(&site.joint))
            .map(|(k, _)| k)
            .collect()
    }

    /// Site names, in order.
    pub fn site_names(&self) -> Vec<String> {
        self.sites.iter().map(|s| s.name.clone()).collect()
    }
}

/// The ground anchors: three reference anchors that define the world frame, then any number of others.
///
/// The reference anchors are `(0,0,0)`, `(x_spacing, 0, 0)` and a point on the floor on the +Z side (usually
/// `(0, 0, z_spacing)`); WiP's input holds these three. Further anchors may sit anywhere, a wall or a
/// tripod included: the site tracker and the geometric solvers range against all of them, and one lifted off
/// the floor is what makes a site's height well observed.
#[derive(Clone, Debug, PartialEq)]
pub struct Anchors {
    /// Names of the anchor nodes, `[origin, +X, +Z, extra…]`.
    pub names: Vec<String>,
    /// Positions in the world frame, metres, in the order of `names`.
    pub positions: Vec<DVec3>,
}

/// Why a set of anchors cannot serve as a capture setup.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum AnchorError {
    /// A position that is NaN or infinite.
    #[error("anchor `{name}`: position {position} is not finite")]
    NotFinite {
        /// The anchor.
        name: String,
        /// Its position.
        position: DVec3,
    },
    /// Two anchors closer than [`Anchors::MIN_SEPARATION_M`].
    #[error(
        "anchors `{a}` and `{b}` are {distance_m:.3} m apart; anchors must be at least 0.2 m apart"
    )]
    TooClose {
        /// One anchor.
        a: String,
        /// The other.
        b: String,
        /// Their distance.
        distance_m: f64,
    },
    /// The reference anchors (nearly) on one line: the side of their line a site is on is unobservable.
    #[error("the reference anchors are (nearly) on one line ({area_m2:.3} m² of triangle)")]
    Collinear {
        /// The triangle's area.
        area_m2: f64,
    },
    /// Two anchors with one name.
    #[error("anchor name `{0}` is used twice")]
    DuplicateName(String),
}

impl Anchors {
    /// The least distance between two anchors, metres.
    pub const MIN_SEPARATION_M: f64 = 0.2;
    /// The least area of the reference triangle, m².
    pub const MIN_REFERENCE_AREA_M2: f64 = 0.05;

    /// Anchors at the origin, `spacing` metres along +X and `spacing` metres along +Z.
    pub fn square(spacing: f64) -> Self {
        Self::new(spacing, DVec3::new(0.0, 0.0, spacing))
    }

    /// Reference anchors at the origin, `x_spacing` along +X and at `z_anchor` (y is forced to 0: the
    /// reference anchors lie on the floor). Not validated; see [`Anchors::validate`].
    pub fn new(x_spacing: f64, z_anchor: DVec3) -> Self {
        Self {
            names: vec!["anchor_o".into(), "anchor_x".into(), "anchor_z".into()],
            positions: vec![
                DVec3::ZERO,
                DVec3::new(x_spacing, 0.0, 0.0),
                DVec3::new(z_anchor.x, 0.0, z_anchor.z),
            ],
        }
    }

    /// The same anchors with one more, anywhere (a wall or a tripod), validated.
    pub fn with_extra(
        mut self,
        name: impl Into<String>,
        position: DVec3,
    ) -> Result<Self, AnchorError> {
        self.names.push(name.into());
        self.positions.push(position);
        self.validate()?;
        Ok(self)
    }

    /// Checks what every solver relies on: finite positions, distinct names, anchors at least
    /// [`Anchors::MIN_SEPARATION_M`] apart and a reference triangle that is not (nearly) a line.
    pub fn validate(&self) -> Result<(), AnchorError> {
        for (n, p) in self.names.iter().zip(&self.positions) {
            if !p.is_finite() {
                return Err(AnchorError::NotFinite {
                    name: n.clone(),
                    position: *p,
                });
            }
        }
        for i in 0..self.len() {
            for j in i + 1..self.len() {
                if self.names[i] == self.names[j] {
                    return Err(AnchorError::DuplicateName(self.names[i].clone()));
                }
                let d = self.positions[i].distance(self.positions[j]);
                if d < Self::MIN_SEPARATION_M {
                    return Err(AnchorError::TooClose {
                        a: self.names[i].clone(),
                        b: self.names[j].clone(),
                        distance_m: d,
                    });
                }
            }
        }
        let [o, x, z] = self.reference();
        let area_m2 = (x - o).cross(z - o).length() / 2.0;
        if area_m2 < Self::MIN_REFERENCE_AREA_M2 {
            return Err(AnchorError::Collinear { area_m2 });
        }
        Ok(())
    }

    /// Number of anchors (at least the three reference ones).
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether there are none (never for anchors that pass [`Anchors::validate`]).
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The three reference anchors `o`, `x`, `z`.
    pub fn reference(&self) -> [DVec3; 3] {
        [self.positions[0], self.positions[1], self.positions[2]]
    }

    /// The reference anchors alone (what WiP's input holds).
    pub fn reference_only(&self) -> Self {
        Self {
            names: self.names[..3].to_vec(),
            positions: self.positions[..3].to_vec(),
        }
    }

    /// The reference anchors' centroid on the floor, where a simulated subject is placed by default.
    pub fn centroid(&self) -> DVec3 {
        let [o, x, z] = self.reference();
        (o + x + z) / 3.0
    }
}

impl Default for Anchors {
    /// A 3 m square corner, typical of a living-room setup.
    fn default() -> Self {
        Self::square(3.0)
    }
}

/// Layouts by name: the built-in human ones plus any the application declares (animals).
#[derive(Clone, Debug)]
pub struct LayoutRegistry {
    layouts: BTreeMap<String, SensorLayout>,
}

impl Default for LayoutRegistry {
    fn default() -> Self {
        let mut layouts = BTreeMap::new();
        for l in [SensorLayout::feet(), SensorLayout::knees()] {
            layouts.insert(l.name.clone(), l);
        }
        Self { layouts }
    }
}

impl LayoutRegistry {
    /// Adds or replaces a layout under its own name.
    pub fn declare(&mut self, layout: SensorLayout) {
        self.layouts.insert(layout.name.clone(), layout);
    }

    /// Looks a layout up by name; the error lists the known names.
    pub fn get(&self, name: &str) -> Result<&SensorLayout, LayoutError> {
        self.layouts.get(name).ok_or_else(|| {
            format!(
                "unknown layout `{name}`; known layouts: {}",
                self.layouts.keys().cloned().collect::<Vec<_>>().join(", ")
            )
            .into()
        })
    }

    /// Names of all known layouts.
    pub fn names(&self) -> Vec<String> {
        self.layouts.keys().cloned().collect()
    }
}

crate::error::message_error! {
    /// A sensor layout that cannot be declared or is not known: its text names the layout and what was wrong
    /// (a site on no joint, too few sites, a name no registry has).
    LayoutError
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn anchors_beyond_the_reference_three_are_checked_like_them() {
        let a = Anchors::square(3.0)
            .with_extra("wall", DVec3::new(3.0, 2.0, 3.0))
            .unwrap();
        assert_eq!(a.len(), 4);
        assert_eq!(a.reference_only(), Anchors::square(3.0));
        assert_eq!(
            a.centroid(),
            DVec3::new(1.0, 0.0, 1.0),
            "the reference triangle's"
        );
        let e = |r: Result<Anchors, AnchorError>| r.unwrap_err().to_string();
        assert_eq!(
            e(a.clone().with_extra("low", DVec3::new(3.0, 1.9, 3.0))),
            "anchors `wall` and `low` are 0.100 m apart; anchors must be at least 0.2 m apart"
        );
        assert!(e(a.clone().with_extra("wall", DVec3::new(9.0, 0.0, 0.0))).contains("used twice"));
        assert!(e(a.with_extra("nan", DVec3::new(f64::NAN, 0.0, 0.0))).contains("not finite"));
        let flat = Anchors::new(3.0, DVec3::new(6.0, 0.0, 0.01));
        assert!(matches!(
            flat.validate(),
            Err(AnchorError::Collinear { .. })
        ));
        assert_eq!(Anchors::square(0.5).validate(), Ok(()));
    }

    #[test]
    fn smpl_parents_form_a_tree_rooted_at_pelvis() {
        let s = JointSet::smpl24();
        assert_eq!(s.len(), 24);
        assert_eq!(s.bones().len(), 23);
        for (c, p) in s.parents.iter().enumerate() {
            if let Some(p) = p {
                assert!(*p < c, "parent of {} comes after it", s.names[c]);
            }
        }
        assert_eq!(s.names[s.parents[smpl::L_WRIST].unwrap()], "l_elbow");
        assert_eq!(s.names[s.parents[smpl::HEAD].unwrap()], "neck");
    }

    #[test]
    fn layouts_have_the_documented_sites() {
        assert_eq!(
            SensorLayout::feet().site_joints(),
            vec![0, 15, 20, 21, 10, 11]
        );
        assert_eq!(
            SensorLayout::knees().site_joints(),
            vec![0, 15, 20, 21, 4, 5]
        );
        assert_eq!(
            SensorLayout::feet().end_effectors(),
            vec![15, 20, 21, 10, 11]
        );
        // A person's stance is tested on the feet; the knees layout has none, nor does a bare-site body
        // whose joint indices happen to be the SMPL feet's.
        assert_eq!(SensorLayout::feet().person_foot_sites(), vec![4, 5]);
        assert!(SensorLayout::knees().person_foot_sites().is_empty());
        let names: Vec<String> = (0..12).map(|k| format!("s{k}")).collect();
        let bare = SensorLayout::sites_only("bare", &names).unwrap();
        assert!(bare.person_foot_sites().is_empty());
    }

    #[test]
    fn an_animal_layout_can_be_declared_by_name() {
        let set = JointSet::new(
            "quadruped",
            &[
                ("pelvis", None),
                ("withers", Some(0)),
                ("head", Some(1)),
                ("lf_foot", Some(1)),
                ("rf_foot", Some(1)),
                ("lh_foot", Some(0)),
                ("rh_foot", Some(0)),
            ],
        )
        .unwrap();
        let layout = SensorLayout::new(
            "quadruped",
            set,
            &["pelvis", "head", "lf_foot", "rf_foot", "lh_foot", "rh_foot"],
        )
        .unwrap();
        let mut reg = LayoutRegistry::default();
        reg.declare(layout);
        assert_eq!(reg.get("quadruped").unwrap().sites.len(), 6);
        let err = reg.get("camel").unwrap_err();
        assert!(
            err.to_string().contains("feet") && err.to_string().contains("quadruped"),
            "{err}"
        );
        assert!(
            SensorLayout::new("bad", JointSet::smpl24(), &["pelvis", "tail"])
                .unwrap_err()
                .to_string()
                .contains("tail")
        );
        assert!(JointSet::new("bad", &[("a", Some(0))]).is_err());
    }
}
