//! The capture setup: which device sits where (the TOML file that `wip-mocap record --setup` and the Bevy
//! plugin read).
//!
//! ```toml
//! # The reference anchors define the world frame: anchor_o at the origin, anchor_x on +X, anchor_z on the
//! # floor at +Z. Any other name is a further anchor, anywhere (here one on a wall, 2 m up).
//! [anchors]
//! anchor_o = { id = "4E:21:0100", position = [0.0, 0.0, 0.0] }
//! anchor_x = { id = "4E:21:0101", position = [3.0, 0.0, 0.0] }
//! anchor_z = { id = "4E:21:0102", position = [0.0, 0.0, 3.0] }
//! wall = { id = "4E:21:0103", position = [3.0, 2.0, 3.0] }
//!
//! [[subject]]
//! name = "performer"
//! layout = "feet"
//! sites = { pelvis = "4E:21:0001", head = "4E:21:0002", l_wrist = "4E:21:0003",
//!           r_wrist = "4E:21:0004", l_foot = "4E:21:0005", r_foot = "4E:21:0006" }
//! ```
//!
//! Optional: `sources = ["cdp://239.255.76.67:7667"]` at the top lists the sources to open (the Bevy plugin
//! opens them at start-up), and `solver = "wip" | "wip-si" | "mds" | "track" | "PATH.onnx"` on a subject
//! picks its solver. An animal is `layout = "quadruped"` with the sites `withers`, `head`, `front_left`,
//! `front_right`, `rear_left` and `rear_right` ([`SensorLayout::quadruped_sites`]; a sites-only solver:
//! `track`, `mds` or `wip-si`).
//!
//! Device ids are strings: a CDP serial as printed (`4E:21:0001`), an NLink id with its role (`T1`, `A0`),
//! or a text board's label. Several subjects share the anchors. Every error names the file and line.

use crate::assemble::RangeBounds;
use crate::pwd::node_names;
use crate::sim::RangeSample;
use crate::skeleton::{AnchorError, Anchors, LayoutRegistry, SensorLayout};
use glam::DVec3;
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};

use super::DeviceSample;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    #[serde(default)]
    sources: Vec<String>,
    #[serde(default)]
    max_range_m: Option<f64>,
    anchors: BTreeMap<String, AnchorEntry>,
    #[serde(default, rename = "subject")]
    subjects: Vec<SubjectEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AnchorEntry {
    id: String,
    position: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SubjectEntry {
    name: String,
    #[serde(default = "default_layout")]
    layout: String,
    #[serde(default)]
    solver: Option<String>,
    #[serde(default)]
    max_body_m: Option<f64>,
    sites: BTreeMap<String, String>,
}

fn default_layout() -> String {
    "feet".into()
}

/// One subject of a capture setup.
#[derive(Clone, Debug, PartialEq)]
pub struct SetupSubject {
    /// Subject name.
    pub name: String,
    /// Its sensor layout.
    pub layout: SensorLayout,
    /// Device id of each site, in layout order.
    pub site_ids: Vec<String>,
    /// The solver the file asks for (`wip`, `wip-si`, `mds` or a model path), if any.
    pub solver: Option<String>,
    /// The longest distance between two of its sites, metres (`max_body_m`; 5 m by default): longer
    /// site–site ranges are rejected.
    pub max_body_m: f64,
}

impl SetupSubject {
    /// Node names of this subject's frames (sites, then anchors).
    pub fn node_names(&self, anchors: &Anchors) -> Vec<String> {
        node_names(&self.layout.site_names(), anchors)
    }
}

/// A validated capture setup: the anchors, the subjects and which device sits where.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureSetup {
    /// Anchor names and positions (the world frame).
    pub anchors: Anchors,
    /// Device ids of the anchors, in the order of `anchors` (`o`, `x`, `z`, then the others by name).
    pub anchor_ids: Vec<String>,
    /// The subjects.
    pub subjects: Vec<SetupSubject>,
    /// Source URIs the file lists (`sources = ["cdp://…"]`), opened by the Bevy plugin at start-up.
    pub sources: Vec<String>,
    /// The longest site–anchor distance, metres (`max_range_m`; [`crate::pwd::MAX_RANGE_M`] by default):
    /// longer ranges are rejected.
    pub max_range_m: f64,
}

/// A capture setup error with its location.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}:{line}: {message}")]
pub struct SetupError {
    /// The file.
    pub path: String,
    /// 1-based line (0 when not known).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl CaptureSetup {
    /// Reads and validates a capture setup file.
    pub fn read(path: &std::path::Path, layouts: &LayoutRegistry) -> Result<Self, SetupError> {
        let text = std::fs::read_to_string(path).map_err(|e| SetupError {
            path: path.display().to_string(),
            line: 0,
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string(), layouts)
    }

    /// Parses and validates capture setup TOML; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str, layouts: &LayoutRegistry) -> Result<Self, SetupError> {
        // The first non-comment line that mentions `needle` (serde's spans do not reach validation errors).
        let line_of = |needle: &str| {
            text.lines()
                .position(|l| !l.trim_start().starts_with('#') && l.contains(needle))
                .map_or(0, |i| i + 1)
        };
        let err = |line: usize, message: String| SetupError {
            path: origin.into(),
            line,
            message,
        };
        let file: RigFile = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start].lines().count().max(1))
                .unwrap_or(0);
            err(line, e.message().to_string())
        })?;
        let reference = ["anchor_o", "anchor_x", "anchor_z"];
        let mut names: Vec<&str> = reference.to_vec();
        names.extend(
            file.anchors
                .keys()
                .map(String::as_str)
                .filter(|k| !reference.contains(k)),
        );
        let mut pos = Vec::with_capacity(names.len());
        let mut ids = Vec::with_capacity(names.len());
        for n in &names {
            let a = file.anchors.get(*n).ok_or_else(|| {
                err(
                    line_of("[anchors]"),
                    format!("anchor `{n}` is missing (the reference anchors are anchor_o, anchor_x and anchor_z)"),
                )
            })?;
            if a.position.iter().any(|v| !v.is_finite()) {
                return Err(err(
                    line_of(n),
                    format!("anchor `{n}`: position is not finite"),
                ));
            }
            pos.push(DVec3::from_array(a.position));
            ids.push(a.id.clone());
        }
        let tol = 1e-6;
        if pos[0].length() > tol {
            return Err(err(
                line_of("anchor_o"),
                "anchor_o must be at [0, 0, 0]: its position defines the world origin".into(),
            ));
        }
        if pos[1].x <= 0.2 || pos[1].y.abs() > tol || pos[1].z.abs() > tol {
            return Err(err(
                line_of("anchor_x"),
                "anchor_x must be at [x, 0, 0] with x > 0.2 m: it defines +X".into(),
            ));
        }
        if pos[2].y.abs() > tol || pos[2].z <= 0.2 {
            return Err(err(
                line_of("anchor_z"),
                "anchor_z must lie on the floor (y = 0) at z > 0.2 m".into(),
            ));
        }
        let mut anchors = Anchors::new(pos[1].x, pos[2]);
        for (n, p) in names.iter().zip(&pos).skip(3) {
            anchors.names.push((*n).to_string());
            anchors.positions.push(*p);
        }
        if let Err(e) = anchors.validate() {
            let line = match &e {
                AnchorError::TooClose { b, .. } => line_of(b),
                AnchorError::NotFinite { name, .. } => line_of(name),
                _ => line_of("[anchors]"),
            };
            return Err(err(line, e.to_string()));
        }
        let mut seen: HashMap<String, String> = HashMap::new();
        for (k, id) in ids.iter().enumerate() {
            if let Some(other) = seen.insert(id.clone(), names[k].to_string()) {
                return Err(err(
                    line_of(id),
                    format!("device `{id}` is used twice ({other} and {})", names[k]),
                ));
            }
        }
        if file.subjects.is_empty() {
            return Err(err(0, "the rig has no [[subject]]".into()));
        }
        let mut subjects = Vec::new();
        for s in &file.subjects {
            if subjects.iter().any(|x: &SetupSubject| x.name == s.name) {
                return Err(err(
                    line_of(&s.name),
                    format!("subject `{}` is declared twice", s.name),
                ));
            }
            // An animal's six tags, unless the registry declares a layout of that name.
            let layout = match layouts.get(&s.layout) {
                Ok(layout) => layout.clone(),
                Err(_) if s.layout == "quadruped" => SensorLayout::quadruped_sites(),
                Err(m) => return Err(err(line_of(&s.layout), m.to_string())),
            };
            for k in s.sites.keys() {
                if !layout.sites.iter().any(|x| &x.name == k) {
                    return Err(err(
                        line_of(k),
                        format!(
                            "subject `{}`: `{k}` is not a site of layout `{}` ({})",
                            s.name,
                            layout.name,
                            layout.site_names().join(", ")
                        ),
                    ));
                }
            }
            let mut site_ids = Vec::new();
            for site in &layout.sites {
                let id = s.sites.get(&site.name).ok_or_else(|| {
                    err(
                        line_of(&s.name),
                        format!("subject `{}`: site `{}` has no device", s.name, site.name),
                    )
                })?;
                if let Some(other) = seen.insert(id.clone(), format!("{}.{}", s.name, site.name)) {
                    return Err(err(
                        line_of(id),
                        format!(
                            "device `{id}` is used twice ({other} and {}.{})",
                            s.name, site.name
                        ),
                    ));
                }
                site_ids.push(id.clone());
            }
            let max_body_m = s.max_body_m.unwrap_or(RangeBounds::default().max_body_m);
            if !(max_body_m.is_finite() && max_body_m > 0.0) {
                return Err(err(
                    line_of("max_body_m"),
                    format!(
                        "subject `{}`: max_body_m must be a positive number of metres",
                        s.name
                    ),
                ));
            }
            subjects.push(SetupSubject {
                name: s.name.clone(),
                layout,
                site_ids,
                solver: s.solver.clone(),
                max_body_m,
            });
        }
        let max_range_m = file
            .max_range_m
            .unwrap_or(RangeBounds::default().max_range_m);
        if !(max_range_m.is_finite() && max_range_m > 0.0) {
            return Err(err(
                line_of("max_range_m"),
                "max_range_m must be a positive number of metres".into(),
            ));
        }
        Ok(Self {
            anchors,
            anchor_ids: ids,
            subjects,
            sources: file.sources,
            max_range_m,
        })
    }

    /// The range bounds of subject `k`'s frames (see [`RangeBounds`]).
    pub fn bounds(&self, k: usize) -> RangeBounds {
        RangeBounds {
            max_body_m: self
                .subjects
                .get(k)
                .map_or(RangeBounds::default().max_body_m, |s| s.max_body_m),
            max_range_m: self.max_range_m,
            ..RangeBounds::default()
        }
    }

    /// A setup whose device ids are the node names themselves (the simulator and replays of simulated
    /// recordings use it).
    pub fn by_name(layout: SensorLayout, anchors: Anchors) -> Self {
        let site_ids = layout.site_names();
        let anchor_ids = anchors.names.clone();
        Self {
            anchors,
            anchor_ids,
            subjects: vec![SetupSubject {
                name: "subject".into(),
                layout,
                site_ids,
                solver: None,
                max_body_m: RangeBounds::default().max_body_m,
            }],
            sources: Vec::new(),
            max_range_m: RangeBounds::default().max_range_m,
        }
    }
}

/// How many distinct unknown device ids a [`Router`] names; samples from any further ones are counted in
/// [`Router::unknown_other`] (a flood of forged ids must not grow memory without bound).
pub const MAX_UNKNOWN_IDS: usize = 64;

/// Maps device samples onto subjects' nodes.
#[derive(Clone, Debug)]
pub struct Router {
    nodes: HashMap<String, Vec<(usize, u16)>>,
    sites: Vec<u16>,
    /// Samples with a device id the setup does not know, by id (the first [`MAX_UNKNOWN_IDS`] ids).
    pub unknown: BTreeMap<String, u64>,
    /// Sightings of unknown device ids beyond the first [`MAX_UNKNOWN_IDS`] (one per id and sample: a
    /// sample between two unknown devices counts twice).
    pub unknown_other: u64,
}

impl Router {
    /// A router for `setup`.
    pub fn new(rig: &CaptureSetup) -> Self {
        let mut nodes: HashMap<String, Vec<(usize, u16)>> = HashMap::new();
        for (si, s) in rig.subjects.iter().enumerate() {
            for (k, id) in s.site_ids.iter().enumerate() {
                nodes.entry(id.clone()).or_default().push((si, k as u16));
            }
            for (k, id) in rig.anchor_ids.iter().enumerate() {
                nodes
                    .entry(id.clone())
                    .or_default()
                    .push((si, (s.site_ids.len() + k) as u16));
            }
        }
        Self {
            nodes,
            sites: rig
                .subjects
                .iter()
                .map(|s| s.site_ids.len() as u16)
                .collect(),
            unknown: BTreeMap::new(),
            unknown_other: 0,
        }
    }

    /// Whether the setup names device `id`.
    pub fn knows(&self, id: &str) -> bool {
        self.nodes.contains_key(id)
    }

    /// The subject samples for one device sample: one per subject that has both devices (anchor–anchor
    /// pairs and pairs across subjects give none).
    pub fn route(&mut self, s: &DeviceSample, mut out: impl FnMut(usize, RangeSample)) {
        let (Some(a), Some(b)) = (self.nodes.get(&s.a), self.nodes.get(&s.b)) else {
            for id in [&s.a, &s.b] {
                if !self.nodes.contains_key(id) {
                    let room = self.unknown.len() < MAX_UNKNOWN_IDS;
                    match self.unknown.get_mut(id) {
                        Some(n) => *n += 1,
                        None if room => {
                            self.unknown.insert(id.clone(), 1);
                        }
                        None => self.unknown_other += 1,
                    }
                }
            }
            return;
        };
        for &(sa, na) in a {
            for &(sb, nb) in b {
                // Anchor–anchor distances come from the setup, never from measurements.
                if sa == sb && na != nb && na.min(nb) < self.sites[sa] {
                    out(
                        sa,
                        RangeSample {
                            t: s.t,
                            node_a: na,
                            node_b: nb,
                            distance_m: s.distance_m,
                            quality: s.quality,
                        },
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RIG: &str = r#"
[anchors]
anchor_o = { id = "A0", position = [0.0, 0.0, 0.0] }
anchor_x = { id = "A1", position = [4.0, 0.0, 0.0] }
anchor_z = { id = "A2", position = [0.5, 0.0, 3.0] }

[[subject]]
name = "alice"
sites = { pelvis = "T0", head = "T1", l_wrist = "T2", r_wrist = "T3", l_foot = "T4", r_foot = "T5" }

[[subject]]
name = "bob"
layout = "knees"
sites = { pelvis = "T10", head = "T11", l_wrist = "T12", r_wrist = "T13", l_knee = "T14", r_knee = "T15" }
"#;

    #[test]
    fn a_two_subject_rig_routes_samples_to_the_right_nodes() {
        let rig = CaptureSetup::parse(RIG, "rig.toml", &LayoutRegistry::default()).unwrap();
        assert_eq!(rig.subjects.len(), 2);
        assert_eq!(rig.anchors.positions[2], DVec3::new(0.5, 0.0, 3.0));
        let mut r = Router::new(&rig);
        let s = |a: &str, b: &str| DeviceSample {
            t: 1.0,
            a: a.into(),
            b: b.into(),
            distance_m: 2.0,
            quality: 1.0,
            rssi_dbm: None,
        };
        let mut got = Vec::new();
        for x in [
            s("T1", "T0"),
            s("T14", "A1"),
            s("T0", "T10"),
            s("A0", "A1"),
            s("Z9", "T0"),
        ] {
            r.route(&x, |subj, rs| got.push((subj, rs.node_a, rs.node_b)));
        }
        assert_eq!(got, vec![(0, 1, 0), (1, 4, 7)]);
        assert_eq!(r.unknown.get("Z9"), Some(&1));
        // A flood of invented ids names the first MAX_UNKNOWN_IDS and counts the rest.
        for k in 0..10_000 {
            r.route(&s(&format!("forged{k}"), "T0"), |_, _| {
                panic!("routed a forged id")
            });
        }
        assert_eq!(r.unknown.len(), MAX_UNKNOWN_IDS);
        assert_eq!(r.unknown_other, 10_000 - (MAX_UNKNOWN_IDS as u64 - 1));
        assert!(r.knows("T0") && !r.knows("Z9"));
    }

    #[test]
    fn further_anchors_sit_anywhere_and_route_after_the_reference_ones() {
        let reg = LayoutRegistry::default();
        let text = RIG.replace(
            "anchor_z = { id = \"A2\", position = [0.5, 0.0, 3.0] }",
            "anchor_z = { id = \"A2\", position = [0.5, 0.0, 3.0] }\nwall = { id = \"A3\", position = [4.0, 2.0, 3.0] }",
        );
        let rig = CaptureSetup::parse(&text, "rig.toml", &reg).unwrap();
        assert_eq!(
            rig.anchors.names,
            ["anchor_o", "anchor_x", "anchor_z", "wall"]
        );
        assert_eq!(rig.anchors.positions[3], DVec3::new(4.0, 2.0, 3.0));
        assert_eq!(rig.anchor_ids, ["A0", "A1", "A2", "A3"]);
        let mut r = Router::new(&rig);
        let mut got = Vec::new();
        let sample = DeviceSample {
            t: 1.0,
            a: "T12".into(),
            b: "A3".into(),
            distance_m: 2.0,
            quality: 1.0,
            rssi_dbm: None,
        };
        r.route(&sample, |subj, rs| got.push((subj, rs.node_a, rs.node_b)));
        assert_eq!(
            got,
            vec![(1, 2, 9)],
            "bob's l_wrist to the fourth anchor, node 6 + 3"
        );
        // One too close to another is refused on its own line.
        let e = CaptureSetup::parse(
            &text.replace("[4.0, 2.0, 3.0]", "[0.5, 0.1, 3.0]"),
            "rig.toml",
            &reg,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("rig.toml:6: anchors `anchor_z` and `wall` are 0.100 m apart"),
            "{e}"
        );
    }

    #[test]
    fn the_shipped_example_rig_parses() {
        let rig = CaptureSetup::parse(
            include_str!("../../assets/config/setup.example.toml"),
            "setup.example.toml",
            &LayoutRegistry::default(),
        )
        .unwrap();
        assert_eq!(rig.subjects[0].site_ids[0], "4E:21:0001");
        assert_eq!(rig.anchor_ids[2], "4E:21:0102");
    }

    #[test]
    fn a_quadruped_subject_names_its_six_tags() {
        let text = "[anchors]\n\
            anchor_o = { id = \"A0\", position = [0.0, 0.0, 0.0] }\n\
            anchor_x = { id = \"A1\", position = [8.0, 0.0, 0.0] }\n\
            anchor_z = { id = \"A2\", position = [0.0, 0.0, 8.0] }\n\
            [[subject]]\nname = \"dog\"\nlayout = \"quadruped\"\nsolver = \"track\"\n\
            sites = { withers = \"T1\", head = \"T2\", front_left = \"T3\", front_right = \"T4\", \
                      rear_left = \"T5\", rear_right = \"T6\" }\n";
        let setup = CaptureSetup::parse(text, "dog.toml", &LayoutRegistry::default()).unwrap();
        let dog = &setup.subjects[0];
        assert_eq!(dog.layout, SensorLayout::quadruped_sites());
        assert_eq!(dog.site_ids, vec!["T1", "T2", "T3", "T4", "T5", "T6"]);
        let e = CaptureSetup::parse(
            &text.replace("front_left", "paw"),
            "dog.toml",
            &LayoutRegistry::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("`paw` is not a site of layout `quadruped`"),
            "{e}"
        );
    }

    #[test]
    fn rig_errors_name_file_line_and_what() {
        let reg = LayoutRegistry::default();
        let e = |t: &str| {
            CaptureSetup::parse(t, "rig.toml", &reg)
                .unwrap_err()
                .to_string()
        };
        assert!(
            e(&RIG.replace("[4.0, 0.0, 0.0]", "[4.0, 1.0, 0.0]"))
                .starts_with("rig.toml:4: anchor_x must be")
        );
        assert!(e(&RIG.replace("\"T5\"", "\"T4\"")).contains("device `T4` is used twice"));
        assert!(e(&RIG.replace("l_foot = \"T4\", ", "")).contains("site `l_foot` has no device"));
        assert!(
            e(&RIG.replace("l_knee", "l_elbow"))
                .contains("`l_elbow` is not a site of layout `knees`")
        );
        assert!(e(&RIG.replace("knees", "tripod")).contains("unknown layout `tripod`"));
        assert!(
            e(&RIG.replace("position = [0.0, 0.0, 0.0]", "position = [0.0, 0.0]"))
                .starts_with("rig.toml:3:")
        );
        assert!(e("[anchors]\n").contains("anchor `anchor_o` is missing"));
        let bad = RIG.replace("name = \"bob\"", "name = \"bob\"\nmax_body_m = -1");
        assert!(
            e(&bad).contains("max_body_m must be a positive"),
            "{}",
            e(&bad)
        );
    }

    #[test]
    fn range_bounds_come_from_the_file_or_the_defaults() {
        let reg = LayoutRegistry::default();
        let rig = CaptureSetup::parse(RIG, "rig.toml", &reg).unwrap();
        assert_eq!(rig.bounds(1), RangeBounds::default());
        let text = format!(
            "max_range_m = 25.0\n{}",
            RIG.replace("name = \"bob\"", "name = \"bob\"\nmax_body_m = 2.4")
        );
        let rig = CaptureSetup::parse(&text, "rig.toml", &reg).unwrap();
        assert_eq!(
            (rig.bounds(0), rig.bounds(1)),
            (
                RangeBounds {
                    max_body_m: 5.0,
                    max_range_m: 25.0,
                    ..RangeBounds::default()
                },
                RangeBounds {
                    max_body_m: 2.4,
                    max_range_m: 25.0,
                    ..RangeBounds::default()
                }
            )
        );
    }
}
