//! Skeleton maps: from any source hierarchy to SMPL-24 joint positions.
//!
//! A map gives each SMPL joint as a fixed linear combination of source joint positions (usually one joint
//! with weight 1). Combinations are what make the fill-in rules for joints a source lacks exact and cheap.
//!
//! # Automatic mapping
//!
//! Names are normalised (namespace before `:` and the prefixes `mixamorig`, `CC_Base_`, `DEF-`, `Bip01`
//! removed, lower case, separators dropped) and split into a side and a part. Sides are recognised as
//! `Left…/Right…`, `l…/r…` before a known part (`lThigh`, `rfemur`), `L_…`/`R_…`, and `…_L/…_R/….L/….R`
//! suffixes. Parts, in priority order:
//!
//! | SMPL | source part names |
//! |---|---|
//! | pelvis | `hips`, `pelvis`, `hip` (unsided); else the deepest common ancestor of the thighs |
//! | l/r_hip | `upleg`, `upperleg`, `thigh`, `femur`, `hip` (sided) |
//! | l/r_knee | `leg`, `lowerleg`, `shin`, `calf`, `tibia`, `knee` |
//! | l/r_ankle | `ankle`, `foot` |
//! | l/r_foot | `toebase`, `toes`, `toe`, `ball`; else the ankle's End Site |
//! | l/r_collar | `collar`, `clavicle`, `shoulder` |
//! | l/r_shoulder | `upperarm`, `arm`, `shldr`, `humerus`, `shoulder` (when not taken as collar) |
//! | l/r_elbow | `forearm`, `lowerarm`, `elbow`, `radius` |
//! | l/r_wrist | `wrist`, `hand` |
//! | l/r_hand | `hand` (when `wrist` exists), `mid1`, `middle1`, `handmiddle1`, `fingerbase`, `fingers` |
//! | neck | the joint nearest the pelvis on the path to the head whose name contains `neck` |
//! | head | `head`, `face` |
//!
//! # Rules for SMPL joints a source lacks (and for the spine, always)
//!
//! - `spine1`, `spine2`, `spine3` are placed along the source's pelvis → neck chain at 21 %, 47 % and 58 % of its
//!   rest length (the chain starts above the pelvis where the pelvis is a sibling of the spine) (the SMPL mean shape's proportions). Spine joint definitions differ most between
//!   conversions; arc length gives every source the same definition.
//! - `neck` missing: halfway between the top spine joint and the head.
//! - `l/r_collar` missing: 45 % of the way from the midpoint of `spine3` and `neck` to the shoulder.
//! - `l/r_wrist` missing: the forearm's first child joint (rigs that go from the forearm straight to the
//!   palm or the fingers), or, where it has none, its End Site (exports that drop the hands).
//! - `l/r_hand` missing: the forearm extended beyond the wrist by 32 % of its length.
//! - `l/r_foot` missing and no End Site below the ankle: an error (the feet carry sensors).
//!
//! Pelvis, hips, knees, ankles, shoulders, elbows, wrists and head are required; an unknown rig that lacks
//! them fails with the list of what is missing. A TOML map file ([`MapFile`]) names joints explicitly;
//! what it leaves out is filled automatically.

use super::MotionError;
use super::bvh::BvhJoint;
use crate::skeleton::{SMPL24_NAMES, smpl};
use glam::DVec3;
use serde::Deserialize;
use std::collections::BTreeMap;

/// A weighted sum of source joints that gives one SMPL joint.
pub type Combination = Vec<(usize, f64)>;

/// How each SMPL-24 joint is obtained from a source hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct SmplMap {
    /// The recognised naming family, for reports (`bandai-namco`, `cmu-daz`, `mixamo-like`, …).
    pub family: String,
    /// One combination per SMPL joint.
    pub joints: Vec<Combination>,
    /// Human-readable notes on every fill-in rule that was used.
    pub notes: Vec<String>,
}

impl SmplMap {
    /// Evaluates the map on one frame of source world positions.
    pub fn apply(&self, source: &[DVec3], out: &mut [DVec3]) {
        for (o, c) in out.iter_mut().zip(&self.joints) {
            *o = c
                .iter()
                .fold(DVec3::ZERO, |acc, &(i, w)| acc + source[i] * w);
        }
    }
}

/// An explicit map file (TOML). Entries override automatic matching; see the module docs.
///
/// ```toml
/// units = "cm"            # optional: auto | m | cm | in | cmu
/// up = "y"                # optional: auto | y | z | -y | x | -x | -z
/// [joints]
/// pelvis = "Hips"
/// l_foot = { between = ["LeftFoot", "LeftFoot.end"], t = 0.7 }   # a + t (b - a)
/// [twist]                 # rigs only: roll a bone about its own axis, degrees
/// l_elbow = 90
/// ```
#[derive(Clone, Debug, Default, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MapFile {
    /// Source units, if the file wants to fix them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
    /// Source up axis, if the file wants to fix it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub up: Option<String>,
    /// SMPL joint name → source joint.
    #[serde(default)]
    pub joints: BTreeMap<String, MapEntry>,
    /// Rigs only (BVH loading ignores it): SMPL joint name → degrees to roll that joint's bone about its
    /// own axis (towards the joint it aims at) after retargeting, for a rig whose rest pose twists a
    /// limb's mesh (a forearm rolled 90°, say). The bones' directions, and so every joint's place, stay as
    /// they are.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub twist: BTreeMap<String, f64>,
}

/// One explicit entry of a [`MapFile`].
#[derive(Clone, Debug, Deserialize, serde::Serialize)]
#[serde(untagged)]
pub enum MapEntry {
    /// A source joint by name (End Sites are `<parent>.end`).
    Joint(String),
    /// A point on the line through two source joints: `a + t (b - a)`.
    Between {
        /// The two source joints.
        between: [String; 2],
        /// Position along the line (0 = first, 1 = second; outside [0, 1] extrapolates).
        t: f64,
    },
}

impl MapFile {
    /// The map as the TOML text [`MapFile::read`] reads back: what a user edits and keeps beside a rig.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a map is plain strings and numbers")
    }

    /// Reads and validates a map file; errors name the file and the offending entry.
    pub fn read(path: &std::path::Path) -> Result<Self, MotionError> {
        let text = std::fs::read_to_string(path).map_err(|e| MotionError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let file: MapFile = toml::from_str(&text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start].lines().count().max(1))
                .unwrap_or(0);
            MotionError::Parse {
                path: path.display().to_string(),
                line,
                message: e.message().to_string(),
            }
        })?;
        for k in file.joints.keys() {
            if !SMPL24_NAMES.contains(&k.as_str()) {
                return Err(MotionError::Map {
                    path: path.display().to_string(),
                    message: format!(
                        "`{k}` is not an SMPL-24 joint; expected one of {}",
                        SMPL24_NAMES.join(", ")
                    ),
                });
            }
        }
        Ok(file)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    L,
    R,
}

const PART_WORDS: &[&str] = &[
    "upleg",
    "upperleg",
    "thigh",
    "femur",
    "hip",
    "leg",
    "lowerleg",
    "shin",
    "calf",
    "tibia",
    "knee",
    "ankle",
    "foot",
    "toebase",
    "toes",
    "toe",
    "ball",
    "collar",
    "clavicle",
    "shoulder",
    "upperarm",
    "arm",
    "shldr",
    "humerus",
    "forearm",
    "lowerarm",
    "elbow",
    "radius",
    "wrist",
    "hand",
    "mid1",
    "middle1",
    "handmiddle1",
    "fingerbase",
    "fingers",
    "buttock",
    "hipjoint",
    "thumb",
    "thumb1",
    "index1",
    "eye",
];

fn squash(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect::<String>()
        .to_ascii_lowercase()
}

/// Splits a joint name into (side, normalised part).
fn split_name(raw: &str) -> (Option<Side>, String) {
    let mut name = raw.rsplit(':').next().unwrap_or(raw).to_string();
    let lower = name.to_ascii_lowercase();
    for prefix in [
        "mixamorig",
        "cc_base_",
        "def-",
        "bip01 ",
        "bip01_",
        "bip001 ",
    ] {
        if lower.starts_with(prefix) {
            name = name[prefix.len()..].to_string();
            break;
        }
    }
    let lower = name.to_ascii_lowercase();
    for (p, side) in [("left", Side::L), ("right", Side::R)] {
        if let Some(rest) = lower.strip_prefix(p) {
            return (Some(side), squash(rest));
        }
    }
    for (sfx, side) in [("_left", Side::L), ("_right", Side::R)] {
        if let Some(rest) = lower.strip_suffix(sfx) {
            return (Some(side), squash(rest));
        }
    }
    for (sfx, side) in [
        ("_l", Side::L),
        (".l", Side::L),
        (" l", Side::L),
        ("-l", Side::L),
        ("_r", Side::R),
        (".r", Side::R),
        (" r", Side::R),
        ("-r", Side::R),
    ] {
        if let Some(rest) = lower.strip_suffix(sfx) {
            return (Some(side), squash(rest));
        }
    }
    for (pfx, side) in [
        ("l_", Side::L),
        ("l.", Side::L),
        ("r_", Side::R),
        ("r.", Side::R),
    ] {
        if let Some(rest) = lower.strip_prefix(pfx) {
            return (Some(side), squash(rest));
        }
    }
    let sq = squash(&lower);
    // A bare side letter after a known part (`UpperArmL`, `FootR`, as in RobotExpressive).
    for (sfx, side) in [('l', Side::L), ('r', Side::R)] {
        if let Some(rest) = sq.strip_suffix(sfx)
            && PART_WORDS.contains(&rest)
        {
            return (Some(side), rest.to_string());
        }
    }
    if sq.len() > 1 {
        let side = match sq.as_bytes()[0] {
            b'l' => Some(Side::L),
            b'r' => Some(Side::R),
            _ => None,
        };
        if let Some(side) = side
            && PART_WORDS.contains(&&sq[1..])
        {
            return (Some(side), sq[1..].to_string());
        }
    }
    (None, sq)
}

fn detect_family(names: &[&str]) -> &'static str {
    let has = |n: &str| names.contains(&n);
    if has("joint_Root") && has("UpperLeg_L") {
        "bandai-namco"
    } else if has("lShldr") && has("lThigh") {
        "cmu-daz"
    } else if has("lfemur") && has("lhumerus") {
        "cmu-raw"
    } else if has("LHipJoint") && has("LeftUpLeg") {
        "cmu-motionbuilder"
    } else if has("LHipJoint") && has("LeftHip") {
        "cmu-3dsmax"
    } else if names.iter().any(|n| n.starts_with("CC_Base_")) {
        "reallusion-cc"
    } else if names.iter().any(|n| n.contains("LeftUpLeg")) {
        "mixamo-like"
    } else if has("pelvis") && has("thigh_l") && has("calf_l") {
        "unreal-mannequin"
    } else if names.iter().any(|n| n.ends_with(".L") || n.ends_with(".R")) {
        "rigify-like"
    } else {
        "generic"
    }
}

fn ancestors(joints: &[BvhJoint], mut i: usize) -> Vec<usize> {
    let mut v = vec![i];
    while let Some(p) = joints[i].parent {
        v.push(p);
        i = p;
    }
    v
}

/// Builds the SMPL-24 map for a hierarchy: automatic matching by name, then `file`'s explicit entries, then
/// the fill-in rules for what the source lacks, in this order (each rule only fills joints still missing):
/// wrists from the forearm's child, feet from the ankle's End Site, the spine by arc length, then the neck,
/// collars and hands from their neighbours. Every rule used leaves a note.
pub fn build_map(
    joints: &[BvhJoint],
    file: Option<&MapFile>,
    origin: &str,
) -> Result<SmplMap, MotionError> {
    let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
    let family = detect_family(&names).to_string();
    let found = match_by_name(joints);
    let explicit = explicit_entries(file, &names, origin)?;
    let mut combo: Vec<Option<Combination>> = (0..24)
        .map(|j| {
            explicit[j]
                .clone()
                .or_else(|| found[j].map(|i| vec![(i, 1.0)]))
        })
        .collect();
    let mut notes = Vec::new();
    fill_wrists(joints, &names, &mut combo, &mut notes);
    check_required(&names, &combo, origin)?;
    fill_feet(joints, &names, &mut combo, &mut notes, origin)?;
    fill_spine(joints, &names, &explicit, &mut combo, &mut notes, origin)?;
    fill_neck_collars_hands(&mut combo, &mut notes);
    Ok(SmplMap {
        family,
        joints: combo
            .into_iter()
            .map(|c| c.expect("every joint resolved above"))
            .collect(),
        notes,
    })
}

/// The automatic match: each SMPL joint to the source joint whose side and name part match one of the
/// usual words, a collar only above its upper arm, the pelvis (else the hips' common ancestor), and the
/// neck on the head's path.
fn match_by_name(joints: &[BvhJoint]) -> [Option<usize>; 24] {
    let parsed: Vec<(Option<Side>, String)> = joints
        .iter()
        .map(|j| {
            if j.end_site {
                (None, String::new())
            } else {
                split_name(&j.name)
            }
        })
        .collect();
    let find = |side: Option<Side>, words: &[&str], exclude: &[Option<usize>]| -> Option<usize> {
        for w in words {
            if let Some(i) = parsed
                .iter()
                .enumerate()
                .position(|(i, (s, p))| *s == side && p == w && !exclude.contains(&Some(i)))
            {
                return Some(i);
            }
        }
        None
    };
    let mut found: [Option<usize>; 24] = [None; 24];
    for (side, hip, knee, ankle, foot, collar, shoulder, elbow, wrist, hand) in [
        (
            Side::L,
            smpl::L_HIP,
            smpl::L_KNEE,
            smpl::L_ANKLE,
            smpl::L_FOOT,
            smpl::L_COLLAR,
            smpl::L_SHOULDER,
            smpl::L_ELBOW,
            smpl::L_WRIST,
            smpl::L_HAND,
        ),
        (
            Side::R,
            smpl::R_HIP,
            smpl::R_KNEE,
            smpl::R_ANKLE,
            smpl::R_FOOT,
            smpl::R_COLLAR,
            smpl::R_SHOULDER,
            smpl::R_ELBOW,
            smpl::R_WRIST,
            smpl::R_HAND,
        ),
    ] {
        let s = Some(side);
        found[hip] = find(s, &["upleg", "upperleg", "thigh", "femur", "hip"], &[]);
        found[knee] = find(
            s,
            &["leg", "lowerleg", "shin", "calf", "tibia", "knee"],
            &[],
        );
        found[ankle] = find(s, &["ankle", "foot"], &[]);
        found[foot] = find(s, &["toebase", "toes", "toe", "ball"], &[]);
        found[collar] = find(s, &["collar", "clavicle", "shoulder"], &[]);
        found[shoulder] = find(
            s,
            &["upperarm", "arm", "shldr", "humerus", "shoulder"],
            &[found[collar]],
        );
        found[elbow] = find(s, &["forearm", "lowerarm", "elbow", "radius"], &[]);
        let w = find(s, &["wrist"], &[]);
        if w.is_some() {
            found[wrist] = w;
            found[hand] = find(
                s,
                &[
                    "hand",
                    "mid1",
                    "middle1",
                    "handmiddle1",
                    "fingerbase",
                    "fingers",
                ],
                &[],
            );
        } else {
            found[wrist] = find(s, &["hand"], &[]);
            found[hand] = find(
                s,
                &["mid1", "middle1", "handmiddle1", "fingerbase", "fingers"],
                &[],
            );
        }
        // A collar only counts when it sits above the upper arm in the hierarchy.
        if let (Some(c), Some(sh)) = (found[collar], found[shoulder])
            && !ancestors(joints, sh).contains(&c)
        {
            found[collar] = None;
        }
    }
    // Rigify's exports may name the head bone `face` (the parent of the face rig).
    found[smpl::HEAD] = find(None, &["head", "face"], &[]);
    found[smpl::PELVIS] = find(None, &["hips", "pelvis", "hip"], &[]);
    if found[smpl::PELVIS].is_none()
        && let (Some(l), Some(r)) = (found[smpl::L_HIP], found[smpl::R_HIP])
    {
        let la = ancestors(joints, l);
        found[smpl::PELVIS] = ancestors(joints, r)
            .into_iter()
            .skip(1)
            .find(|a| la.contains(a));
    }
    if let Some(h) = found[smpl::HEAD] {
        let path = ancestors(joints, h);
        found[smpl::NECK] = path
            .iter()
            .rev()
            .copied()
            .find(|&i| parsed[i].0.is_none() && parsed[i].1.contains("neck"));
    }

    found
}

/// The map file's entries, by SMPL joint (they override the automatic match and the fill-in rules).
fn explicit_entries(
    file: Option<&MapFile>,
    names: &[&str],
    origin: &str,
) -> Result<[Option<Combination>; 24], MotionError> {
    let mut explicit: [Option<Combination>; 24] = Default::default();
    if let Some(file) = file {
        let idx = |n: &str| {
            names
                .iter()
                .position(|x| *x == n)
                .ok_or_else(|| MotionError::Map {
                    path: origin.into(),
                    message: format!(
                        "the map file names source joint `{n}`, which `{origin}` does not have"
                    ),
                })
        };
        for (k, e) in &file.joints {
            let j = SMPL24_NAMES
                .iter()
                .position(|n| n == k)
                .expect("validated when the map file was read");
            explicit[j] = Some(match e {
                MapEntry::Joint(n) => vec![(idx(n)?, 1.0)],
                MapEntry::Between { between: [a, b], t } => vec![(idx(a)?, 1.0 - t), (idx(b)?, *t)],
            });
        }
    }
    Ok(explicit)
}

/// Wrists missing (rigs that go straight from the forearm to the palm or fingers): the forearm's first
/// child joint, or its End Site where it has no child (exports without hands).
fn fill_wrists(
    joints: &[BvhJoint],
    names: &[&str],
    combo: &mut [Option<Combination>],
    notes: &mut Vec<String>,
) {
    for (elbow, wrist) in [
        (smpl::L_ELBOW, smpl::L_WRIST),
        (smpl::R_ELBOW, smpl::R_WRIST),
    ] {
        if combo[wrist].is_none()
            && let Some(e) = combo[elbow]
                .as_ref()
                .and_then(|c| (c.len() == 1).then_some(c[0].0))
        {
            let joint_child = joints
                .iter()
                .position(|j| j.parent == Some(e) && !j.end_site);
            let end_site = || {
                joints
                    .iter()
                    .position(|j| j.parent == Some(e) && j.end_site && j.offset.length() > 0.0)
            };
            let (child, what) = match joint_child {
                Some(c) => (c, "the first child"),
                None => match end_site() {
                    Some(c) => (c, "the End Site"),
                    None => continue,
                },
            };
            notes.push(format!(
                "{} = {} ({what} of {})",
                SMPL24_NAMES[wrist], names[child], names[e]
            ));
            combo[wrist] = Some(vec![(child, 1.0)]);
        }
    }
}

/// Every joint of [`REQUIRED_JOINTS`] found, or an error that lists the source's joints.
fn check_required(
    names: &[&str],
    combo: &[Option<Combination>],
    origin: &str,
) -> Result<(), MotionError> {
    let missing: Vec<&str> = REQUIRED_JOINTS
        .iter()
        .filter(|&&j| combo[j].is_none())
        .map(|&j| SMPL24_NAMES[j])
        .collect();
    if !missing.is_empty() {
        let mut shown: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| !n.ends_with(".end"))
            .collect();
        shown.truncate(40);
        return Err(MotionError::Map {
            path: origin.into(),
            message: format!(
                "cannot map this skeleton to SMPL-24: no joint found for {} (source joints: {}); pass a map file with --map",
                missing.join(", "),
                shown.join(", ")
            ),
        });
    }
    Ok(())
}

/// Feet: the ankle's End Site when there is no toe joint.
fn fill_feet(
    joints: &[BvhJoint],
    names: &[&str],
    combo: &mut [Option<Combination>],
    notes: &mut Vec<String>,
    origin: &str,
) -> Result<(), MotionError> {
    for (ankle, foot) in [(smpl::L_ANKLE, smpl::L_FOOT), (smpl::R_ANKLE, smpl::R_FOOT)] {
        if combo[foot].is_none() {
            let a = combo[ankle]
                .as_ref()
                .and_then(|c| (c.len() == 1).then_some(c[0].0));
            let end = a.and_then(|a| {
                joints
                    .iter()
                    .position(|j| j.end_site && j.parent == Some(a) && j.offset.length() > 0.0)
            });
            match end {
                Some(e) => {
                    notes.push(format!(
                        "{} = End Site of {}",
                        SMPL24_NAMES[foot],
                        names[a.unwrap()]
                    ));
                    combo[foot] = Some(vec![(e, 1.0)]);
                }
                None => {
                    return Err(MotionError::Map {
                        path: origin.into(),
                        message: format!(
                            "no toe joint or End Site below the ankle for {}; pass a map file with --map",
                            SMPL24_NAMES[foot]
                        ),
                    });
                }
            }
        }
    }
    Ok(())
}

/// The spine by arc length along pelvis → neck (or pelvis → head when there is no neck joint): spine1, 2
/// and 3 at 21, 47 and 58 % of the chain, unless the map file names them.
fn fill_spine(
    joints: &[BvhJoint],
    names: &[&str],
    explicit: &[Option<Combination>; 24],
    combo: &mut [Option<Combination>],
    notes: &mut Vec<String>,
    origin: &str,
) -> Result<(), MotionError> {
    let pelvis = single(&combo[smpl::PELVIS]);
    let top = single(&combo[smpl::NECK]).or(single(&combo[smpl::HEAD]));
    // The chain starts at the pelvis, or at the deepest joint above both the pelvis and the neck when the
    // pelvis is a sibling of the spine (Reallusion CC: Hip → Pelvis, Hip → Waist → Spine…).
    let start = pelvis.zip(top).and_then(|(p, top)| {
        let up = ancestors(joints, top);
        ancestors(joints, p).into_iter().find(|a| up.contains(a))
    });
    if let (Some(p), Some(top)) = (start, top) {
        let mut chain: Vec<usize> = ancestors(joints, top)
            .into_iter()
            .take_while(|&i| i != p)
            .collect();
        chain.push(p);
        chain.reverse();
        if chain.first() == Some(&p) && chain.len() >= 2 {
            let mut cum = vec![0.0];
            for w in chain.windows(2) {
                let len = segment_length(joints, w[1]);
                cum.push(cum.last().unwrap() + len);
            }
            let total = *cum.last().unwrap();
            for (j, f) in [
                (smpl::SPINE1, 0.21),
                (smpl::SPINE2, 0.47),
                (smpl::SPINE3, 0.58),
            ] {
                if explicit[j].is_some() {
                    continue;
                }
                let s = f * total;
                let k = (0..chain.len() - 1)
                    .find(|&k| cum[k + 1] >= s)
                    .unwrap_or(chain.len() - 2);
                let seg = cum[k + 1] - cum[k];
                let t = if seg > 0.0 { (s - cum[k]) / seg } else { 0.0 };
                combo[j] = Some(vec![(chain[k], 1.0 - t), (chain[k + 1], t)]);
            }
            notes.push(format!(
                "spine1/2/3 at 21/47/58 % of the {}-joint pelvis→{} chain",
                chain.len(),
                names[top]
            ));
        }
    }
    if [smpl::SPINE1, smpl::SPINE2, smpl::SPINE3]
        .iter()
        .any(|&j| combo[j].is_none())
    {
        return Err(MotionError::Map {
            path: origin.into(),
            message: "cannot place the spine: no joint chain links the pelvis to the neck or head; name spine1, spine2 and spine3 in the map file".into(),
        });
    }
    Ok(())
}

/// The neck halfway between spine3 and the head, collars between the spine3/neck midpoint and the
/// shoulders, hands beyond the wrists along the forearms, where the source has none.
fn fill_neck_collars_hands(combo: &mut [Option<Combination>], notes: &mut Vec<String>) {
    if combo[smpl::NECK].is_none() {
        combo[smpl::NECK] = Some(mix(&[
            (combo[smpl::SPINE3].clone().unwrap(), 0.5),
            (combo[smpl::HEAD].clone().unwrap(), 0.5),
        ]));
        notes.push("neck halfway between spine3 and head".into());
    }
    for (collar, shoulder) in [
        (smpl::L_COLLAR, smpl::L_SHOULDER),
        (smpl::R_COLLAR, smpl::R_SHOULDER),
    ] {
        if combo[collar].is_none() {
            let base = mix(&[
                (combo[smpl::SPINE3].clone().unwrap(), 0.5),
                (combo[smpl::NECK].clone().unwrap(), 0.5),
            ]);
            combo[collar] = Some(mix(&[
                (base, 0.55),
                (combo[shoulder].clone().unwrap(), 0.45),
            ]));
            notes.push(format!(
                "{} 45 % of the way from the spine3/neck midpoint to the shoulder",
                SMPL24_NAMES[collar]
            ));
        }
    }
    for (hand, wrist, elbow) in [
        (smpl::L_HAND, smpl::L_WRIST, smpl::L_ELBOW),
        (smpl::R_HAND, smpl::R_WRIST, smpl::R_ELBOW),
    ] {
        if combo[hand].is_none() {
            combo[hand] = Some(mix(&[
                (combo[wrist].clone().unwrap(), 1.32),
                (combo[elbow].clone().unwrap(), -0.32),
            ]));
            notes.push(format!(
                "{} = forearm extended 32 % beyond the wrist",
                SMPL24_NAMES[hand]
            ));
        }
    }
}

/// The SMPL joints every skeleton must provide (the rest have fill-in rules); a rig driven by
/// retargeting needs each of them on a bone of its own.
pub const REQUIRED_JOINTS: [usize; 14] = [
    smpl::PELVIS,
    smpl::L_HIP,
    smpl::R_HIP,
    smpl::L_KNEE,
    smpl::R_KNEE,
    smpl::L_ANKLE,
    smpl::R_ANKLE,
    smpl::HEAD,
    smpl::L_SHOULDER,
    smpl::R_SHOULDER,
    smpl::L_ELBOW,
    smpl::R_ELBOW,
    smpl::L_WRIST,
    smpl::R_WRIST,
];

/// The one source joint a combination is, if it is a single joint with weight 1.
pub fn single_joint(c: &Combination) -> Option<usize> {
    (c.len() == 1 && (c[0].1 - 1.0).abs() < 1e-12).then_some(c[0].0)
}

fn single(c: &Option<Combination>) -> Option<usize> {
    c.as_ref().and_then(|c| (c.len() == 1).then_some(c[0].0))
}

fn segment_length(joints: &[BvhJoint], child: usize) -> f64 {
    joints[child].offset.length()
}

fn mix(parts: &[(Combination, f64)]) -> Combination {
    let mut acc: BTreeMap<usize, f64> = BTreeMap::new();
    for (c, w) in parts {
        for &(i, v) in c {
            *acc.entry(i).or_default() += v * w;
        }
    }
    acc.into_iter().filter(|(_, w)| w.abs() > 1e-12).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_split_into_side_and_part() {
        assert_eq!(split_name("LeftUpLeg"), (Some(Side::L), "upleg".into()));
        assert_eq!(
            split_name("mixamorig:RightForeArm"),
            (Some(Side::R), "forearm".into())
        );
        assert_eq!(split_name("UpperArm_L"), (Some(Side::L), "upperarm".into()));
        assert_eq!(split_name("lShldr"), (Some(Side::L), "shldr".into()));
        assert_eq!(split_name("rfemur"), (Some(Side::R), "femur".into()));
        assert_eq!(
            split_name("CC_Base_L_Thigh"),
            (Some(Side::L), "thigh".into())
        );
        assert_eq!(split_name("thigh.R"), (Some(Side::R), "thigh".into()));
        assert_eq!(
            split_name("upper_arm.L"),
            (Some(Side::L), "upperarm".into())
        );
        assert_eq!(split_name("lowerback"), (None, "lowerback".into()));
        assert_eq!(split_name("LHipJoint"), (Some(Side::L), "hipjoint".into()));
        assert_eq!(split_name("Hips"), (None, "hips".into()));
    }

    fn joint(name: &str, parent: Option<usize>, offset: [f64; 3]) -> BvhJoint {
        BvhJoint {
            name: name.into(),
            parent,
            offset: DVec3::from_array(offset),
            channels: vec![],
            first_channel: 0,
            end_site: name.ends_with(".end"),
        }
    }

    fn mixamo() -> Vec<BvhJoint> {
        vec![
            joint("Hips", None, [0., 100., 0.]),
            joint("Spine", Some(0), [0., 10., 0.]),
            joint("Spine1", Some(1), [0., 15., 0.]),
            joint("Neck", Some(2), [0., 25., 0.]),
            joint("Head", Some(3), [0., 10., 0.]),
            joint("LeftShoulder", Some(2), [5., 20., 0.]),
            joint("LeftArm", Some(5), [12., 0., 0.]),
            joint("LeftForeArm", Some(6), [28., 0., 0.]),
            joint("LeftHand", Some(7), [25., 0., 0.]),
            joint("RightShoulder", Some(2), [-5., 20., 0.]),
            joint("RightArm", Some(9), [-12., 0., 0.]),
            joint("RightForeArm", Some(10), [-28., 0., 0.]),
            joint("RightHand", Some(11), [-25., 0., 0.]),
            joint("LeftUpLeg", Some(0), [9., -5., 0.]),
            joint("LeftLeg", Some(13), [0., -42., 0.]),
            joint("LeftFoot", Some(14), [0., -42., 0.]),
            joint("LeftFoot.end", Some(15), [0., -5., 12.]),
            joint("RightUpLeg", Some(0), [-9., -5., 0.]),
            joint("RightLeg", Some(17), [0., -42., 0.]),
            joint("RightFoot", Some(18), [0., -42., 0.]),
            joint("RightToeBase", Some(19), [0., -5., 12.]),
        ]
    }

    #[test]
    fn mixamo_like_rig_maps_with_documented_fill_ins() {
        let j = mixamo();
        let m = build_map(&j, None, "test").unwrap();
        assert_eq!(m.family, "mixamo-like");
        assert_eq!(m.joints[smpl::PELVIS], vec![(0, 1.0)]);
        assert_eq!(m.joints[smpl::L_HIP], vec![(13, 1.0)]);
        assert_eq!(m.joints[smpl::L_COLLAR], vec![(5, 1.0)]);
        assert_eq!(m.joints[smpl::L_SHOULDER], vec![(6, 1.0)]);
        assert_eq!(m.joints[smpl::L_WRIST], vec![(8, 1.0)]);
        assert_eq!(
            m.joints[smpl::L_FOOT],
            vec![(16, 1.0)],
            "End Site stands in for the missing toe"
        );
        assert_eq!(m.joints[smpl::R_FOOT], vec![(20, 1.0)]);
        assert_eq!(m.joints[smpl::NECK], vec![(3, 1.0)]);
        // pelvis→neck chain 10 + 15 + 25 = 50: spine1 at 10.5 lies just past Spine (10), in Spine→Spine1.
        let s1 = &m.joints[smpl::SPINE1];
        assert_eq!(s1.len(), 2);
        assert_eq!((s1[0].0, s1[1].0), (1, 2));
        assert!((s1[1].1 - 0.5 / 15.0).abs() < 1e-12);
        // Hand from the forearm extension: weights sum to one.
        let h: f64 = m.joints[smpl::L_HAND].iter().map(|x| x.1).sum();
        assert!((h - 1.0).abs() < 1e-12);
        for c in &m.joints {
            let s: f64 = c.iter().map(|x| x.1).sum();
            assert!(
                (s - 1.0).abs() < 1e-9,
                "weights of a combination sum to one: {c:?}"
            );
        }
    }

    #[test]
    fn rigify_like_rig_maps_with_dotted_sides_and_a_pelvis_from_the_thighs() {
        // DEF-spine is the hips bone; no joint is called hips or pelvis.
        let names: [(&str, Option<usize>, [f64; 3]); 21] = [
            ("DEF-spine", None, [0., 1., 0.]),
            ("DEF-spine.001", Some(0), [0., 0.12, 0.]),
            ("DEF-spine.002", Some(1), [0., 0.12, 0.]),
            ("DEF-neck", Some(2), [0., 0.25, 0.]),
            ("DEF-head", Some(3), [0., 0.1, 0.]),
            ("DEF-shoulder.L", Some(2), [0.03, 0.2, 0.]),
            ("DEF-upper_arm.L", Some(5), [0.15, 0., 0.]),
            ("DEF-forearm.L", Some(6), [0.28, 0., 0.]),
            ("DEF-hand.L", Some(7), [0.25, 0., 0.]),
            ("DEF-shoulder.R", Some(2), [-0.03, 0.2, 0.]),
            ("DEF-upper_arm.R", Some(9), [-0.15, 0., 0.]),
            ("DEF-forearm.R", Some(10), [-0.28, 0., 0.]),
            ("DEF-hand.R", Some(11), [-0.25, 0., 0.]),
            ("DEF-thigh.L", Some(0), [0.09, -0.05, 0.]),
            ("DEF-shin.L", Some(13), [0., -0.42, 0.]),
            ("DEF-foot.L", Some(14), [0., -0.42, 0.]),
            ("DEF-toe.L", Some(15), [0., -0.05, 0.12]),
            ("DEF-thigh.R", Some(0), [-0.09, -0.05, 0.]),
            ("DEF-shin.R", Some(17), [0., -0.42, 0.]),
            ("DEF-foot.R", Some(18), [0., -0.42, 0.]),
            ("DEF-toe.R", Some(19), [0., -0.05, 0.12]),
        ];
        let j: Vec<BvhJoint> = names.iter().map(|(n, p, o)| joint(n, *p, *o)).collect();
        let m = build_map(&j, None, "rigify").unwrap();
        assert_eq!(m.family, "rigify-like");
        let one = |k: usize| m.joints[k].clone();
        assert_eq!(one(smpl::PELVIS), vec![(0, 1.0)]);
        assert_eq!(one(smpl::L_HIP), vec![(13, 1.0)]);
        assert_eq!(one(smpl::R_FOOT), vec![(20, 1.0)]);
        assert_eq!(one(smpl::L_COLLAR), vec![(5, 1.0)]);
        assert_eq!(one(smpl::L_SHOULDER), vec![(6, 1.0)]);
        assert_eq!(one(smpl::R_WRIST), vec![(12, 1.0)]);
        assert_eq!(one(smpl::NECK), vec![(3, 1.0)]);
        assert_eq!(one(smpl::HEAD), vec![(4, 1.0)]);
    }

    #[test]
    fn a_rigify_export_with_a_face_bone_and_no_hands_maps() {
        // Blender's BVH export of a Rigify deform skeleton: the head bone is `face`, the forearms end in
        // End Sites.
        let names: [(&str, Option<usize>, [f64; 3]); 19] = [
            ("DEF-spine", None, [0., 1., 0.]),
            ("DEF-spine.001", Some(0), [0., 0.12, 0.]),
            ("DEF-spine.002", Some(1), [0., 0.12, 0.]),
            ("DEF-neck", Some(2), [0., 0.25, 0.]),
            ("DEF-face", Some(3), [0., 0.1, 0.]),
            ("DEF-shoulder.L", Some(2), [0.03, 0.2, 0.]),
            ("DEF-upper_arm.L", Some(5), [0.15, 0., 0.]),
            ("DEF-forearm.L", Some(6), [0.28, 0., 0.]),
            ("DEF-forearm.L.end", Some(7), [0.25, 0., 0.]),
            ("DEF-shoulder.R", Some(2), [-0.03, 0.2, 0.]),
            ("DEF-upper_arm.R", Some(9), [-0.15, 0., 0.]),
            ("DEF-forearm.R", Some(10), [-0.28, 0., 0.]),
            ("DEF-forearm.R.end", Some(11), [-0.25, 0., 0.]),
            ("DEF-thigh.L", Some(0), [0.09, -0.05, 0.]),
            ("DEF-shin.L", Some(13), [0., -0.42, 0.]),
            ("DEF-foot.L", Some(14), [0., -0.42, 0.]),
            ("DEF-thigh.R", Some(0), [-0.09, -0.05, 0.]),
            ("DEF-shin.R", Some(16), [0., -0.42, 0.]),
            ("DEF-foot.R", Some(17), [0., -0.42, 0.]),
        ];
        let mut j: Vec<BvhJoint> = names.iter().map(|(n, p, o)| joint(n, *p, *o)).collect();
        // The feet end in End Sites too.
        j.push(joint("DEF-foot.L.end", Some(15), [0., -0.05, 0.12]));
        j.push(joint("DEF-foot.R.end", Some(18), [0., -0.05, 0.12]));
        let m = build_map(&j, None, "rigify.bvh").unwrap();
        assert_eq!(m.joints[smpl::HEAD], vec![(4, 1.0)]);
        assert_eq!(m.joints[smpl::L_WRIST], vec![(8, 1.0)]);
        assert_eq!(m.joints[smpl::R_WRIST], vec![(12, 1.0)]);
        assert_eq!(m.joints[smpl::L_FOOT], vec![(19, 1.0)]);
        // The hands extend the forearms beyond the wrists.
        assert_eq!(m.joints[smpl::L_HAND].len(), 2);
        // End Sites of no length mark no wrist: the wrists are missing, and the error says so.
        let mut cut = j.clone();
        for k in [8, 12] {
            cut[k].offset = DVec3::ZERO;
        }
        let e = build_map(&cut, None, "rigify.bvh").unwrap_err().to_string();
        assert!(e.contains("l_wrist, r_wrist"), "{e}");
    }

    #[test]
    fn the_shipped_example_map_file_parses() {
        let f: MapFile = toml::from_str(include_str!("../../assets/maps/example.toml")).unwrap();
        assert_eq!(f.units.as_deref(), Some("cm"));
        assert!(
            matches!(f.joints["l_foot"], MapEntry::Between { t, .. } if (t - 0.7).abs() < 1e-12)
        );
        assert_eq!(f.joints.len(), 17);
    }

    #[test]
    fn unknown_rig_names_what_is_missing() {
        let j = vec![
            joint("Root", None, [0., 0., 0.]),
            joint("Bone1", Some(0), [0., 1., 0.]),
        ];
        let e = build_map(&j, None, "weird.bvh").unwrap_err().to_string();
        assert!(
            e.contains("weird.bvh")
                && e.contains("l_knee")
                && e.contains("Bone1")
                && e.contains("--map"),
            "{e}"
        );
    }

    #[test]
    fn map_file_entries_override_and_must_name_real_joints() {
        let j = mixamo();
        let file: MapFile = toml::from_str("[joints]\nl_foot = { between = [\"LeftFoot\", \"LeftFoot.end\"], t = 0.5 }\nhead = \"Neck\"\n").unwrap();
        let m = build_map(&j, Some(&file), "test").unwrap();
        assert_eq!(m.joints[smpl::L_FOOT], vec![(15, 0.5), (16, 0.5)]);
        assert_eq!(m.joints[smpl::HEAD], vec![(3, 1.0)]);
        let bad: MapFile = toml::from_str("[joints]\nhead = \"Skull\"\n").unwrap();
        let e = build_map(&j, Some(&bad), "test.bvh")
            .unwrap_err()
            .to_string();
        assert!(e.contains("Skull"), "{e}");
    }
}
