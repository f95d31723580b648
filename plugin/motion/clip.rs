//! Clips: a BVH's motion as joint positions per frame in the project's conventions — SMPL-24 for humans
//! ([`load_clip`]), the file's own skeleton for animals ([`load_skeleton_clip`]).
//!
//! Conversion order: local channel values → resampling to the target rate (slerp of local rotations, lerp
//! of translations, so bone lengths stay exact) → forward kinematics → SMPL-24 map → units to metres →
//! up axis to +Y → floor at y = 0.
//!
//! Units, when not given, are guessed from the skeleton's size: the stature proxy
//! `|head − pelvis| + |hip − knee| + |knee − ankle|` (about 1.4 m for an adult in SMPL semantics) is compared,
//! on a log scale, with what metres, centimetres, inches and CMU units (0.0564 m) would give. The up axis,
//! when not given, is the signed axis closest to the mean neck-above-ankles direction — right for upright
//! human motion; lying or animal motion needs `--up`. The floor is placed so that the lowest foot joint
//! (ankle or toe-base centre) sits at y = 0 in the 5th percentile of frames, which ignores a few glitches
//! below ground and stays right through jumps.

use super::MotionError;
use super::bvh::{Bvh, LocalPose, forward_kinematics};
use super::map::{MapFile, SmplMap, build_map};
use crate::linalg::slerp_short;
use crate::skeleton::{JointSet, smpl};
use glam::{DQuat, DVec3};
use std::path::Path;

/// Source length units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Units {
    /// Guess from the skeleton's size (see the module docs).
    Auto,
    /// Metres.
    Metres,
    /// Centimetres.
    Centimetres,
    /// Inches.
    Inches,
    /// CMU ASF units (0.45 in / … ≈ 0.05644 m).
    Cmu,
    /// Any other scale: metres per file unit.
    Scale(f64),
}

/// One CMU ASF length unit in metres (the ASF default `length 0.45` in inches).
pub const CMU_UNIT_M: f64 = 0.0254 / 0.45;

impl Units {
    /// Parses `auto`, `m`, `cm`, `in`, `cmu` or a number (metres per unit).
    pub fn parse(s: &str) -> Result<Self, String> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "auto" => Self::Auto,
            "m" | "metres" | "meters" => Self::Metres,
            "cm" => Self::Centimetres,
            "in" | "inch" | "inches" => Self::Inches,
            "cmu" => Self::Cmu,
            other => match other.parse::<f64>() {
                Ok(v) if v > 0.0 && v.is_finite() => Self::Scale(v),
                _ => {
                    return Err(format!(
                        "unknown units `{s}`: expected auto, m, cm, in, cmu or metres per unit"
                    ));
                }
            },
        })
    }

    /// Metres per file unit (`None` for `Auto`).
    pub fn metres_per_unit(self) -> Option<f64> {
        match self {
            Self::Auto => None,
            Self::Metres => Some(1.0),
            Self::Centimetres => Some(0.01),
            Self::Inches => Some(0.0254),
            Self::Cmu => Some(CMU_UNIT_M),
            Self::Scale(s) => Some(s),
        }
    }

    fn label(self) -> String {
        match self {
            Self::Auto => "auto".into(),
            Self::Metres => "m".into(),
            Self::Centimetres => "cm".into(),
            Self::Inches => "in".into(),
            Self::Cmu => "CMU units".into(),
            Self::Scale(s) => format!("{s} m/unit"),
        }
    }
}

/// Source up axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpAxis {
    /// Guess from the motion (see the module docs).
    Auto,
    /// The given signed axis is up in the file.
    Axis(DVec3),
}

impl UpAxis {
    /// Parses `auto`, `y`, `z`, `x`, `-y`, `-z`, `-x`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let v = match s.to_ascii_lowercase().as_str() {
            "auto" => return Ok(Self::Auto),
            "y" | "+y" => DVec3::Y,
            "z" | "+z" => DVec3::Z,
            "x" | "+x" => DVec3::X,
            "-y" => -DVec3::Y,
            "-z" => -DVec3::Z,
            "-x" => -DVec3::X,
            _ => {
                return Err(format!(
                    "unknown up axis `{s}`: expected auto, x, y, z, -x, -y or -z"
                ));
            }
        };
        Ok(Self::Axis(v))
    }
}

/// How to convert a BVH into a [`Clip`].
#[derive(Clone, Debug)]
pub struct ClipOptions {
    /// Target frame rate; `None` keeps the file's.
    pub fps: Option<f64>,
    /// Source units.
    pub units: Units,
    /// Source up axis.
    pub up: UpAxis,
    /// Explicit skeleton map.
    pub map: Option<MapFile>,
}

impl Default for ClipOptions {
    fn default() -> Self {
        Self {
            fps: Some(30.0),
            units: Units::Auto,
            up: UpAxis::Auto,
            map: None,
        }
    }
}

/// A motion clip as joint positions: metres, world frame Y up, floor at y = 0. Human clips use the SMPL-24
/// skeleton ([`load_clip`]); animal clips keep their file's own skeleton ([`load_skeleton_clip`]).
#[derive(Clone, Debug)]
pub struct Clip {
    /// Clip name (file stem).
    pub name: String,
    /// Where it came from (a path, or `<demo>`).
    pub source: String,
    /// Frame rate.
    pub fps: f64,
    /// The skeleton the positions belong to (joint 0 is the root).
    pub skeleton: JointSet,
    /// Joint positions, frame-major: `joints[f * skeleton.len() + j]`.
    pub joints: Vec<DVec3>,
    /// What the conversion assumed (units, up axis, fill-in rules, rates), for reports.
    pub notes: Vec<String>,
}

impl Clip {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.joints.len() / self.skeleton.len().max(1)
    }

    /// The joints of frame `f`.
    pub fn frame(&self, f: usize) -> &[DVec3] {
        let n = self.skeleton.len();
        &self.joints[f * n..(f + 1) * n]
    }

    /// Duration in seconds.
    pub fn seconds(&self) -> f64 {
        self.frame_count() as f64 / self.fps
    }

    /// Joint positions at time `t` (seconds from the first frame), linearly interpolated, clamped at the ends.
    pub fn sample(&self, t: f64, out: &mut [DVec3]) {
        let n = self.frame_count();
        let x = (t * self.fps).clamp(0.0, (n - 1) as f64);
        let i = (x.floor() as usize).min(n.saturating_sub(2));
        let a = x - i as f64;
        let (f0, f1) = if n == 1 {
            (self.frame(0), self.frame(0))
        } else {
            (self.frame(i), self.frame(i + 1))
        };
        for ((o, p), q) in out.iter_mut().zip(f0).zip(f1) {
            *o = p.lerp(*q, a);
        }
    }

    /// Shifts the whole clip horizontally so its mean root (pelvis) position sits at `(x, z)`.
    pub fn center_at(&mut self, x: f64, z: f64) {
        let n = self.frame_count();
        let mean = (0..n)
            .map(|f| self.frame(f)[0])
            .fold(DVec3::ZERO, |a, b| a + b)
            / n as f64;
        let shift = DVec3::new(x - mean.x, 0.0, z - mean.z);
        for p in &mut self.joints {
            *p += shift;
        }
    }
}

/// Reads a BVH file and converts it into a clip.
pub fn load_clip(path: &Path, opts: &ClipOptions) -> Result<Clip, MotionError> {
    let bvh = Bvh::read(path)?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    clip_from_bvh(&bvh, &name, &path.display().to_string(), opts)
}

fn resample(bvh: &Bvh, poses: Vec<LocalPose>, fps: Option<f64>) -> (Vec<LocalPose>, f64) {
    let src_fps = 1.0 / bvh.frame_time;
    let Some(fps) = fps else {
        return (poses, src_fps);
    };
    // Files round their frame time (0.0333333 s); within 0.1 % the file is taken to be at the target rate.
    if (fps - src_fps).abs() < 1e-3 * fps {
        return (poses, fps);
    }
    let n = poses.len();
    let duration = (n - 1) as f64 * bvh.frame_time;
    let m = (duration * fps + 1e-9).floor() as usize + 1;
    let out = (0..m)
        .map(|k| {
            let x = (k as f64 / fps) * src_fps;
            let i = (x.floor() as usize).min(n.saturating_sub(2));
            let a = (x - i as f64).clamp(0.0, 1.0);
            if n == 1 {
                return poses[0].clone();
            }
            let (p, q) = (&poses[i], &poses[i + 1]);
            LocalPose {
                rotations: p
                    .rotations
                    .iter()
                    .zip(&q.rotations)
                    .map(|(r0, r1)| slerp_short(*r0, *r1, a))
                    .collect(),
                translations: p
                    .translations
                    .iter()
                    .zip(&q.translations)
                    .map(|(t0, t1)| t0.lerp(*t1, a))
                    .collect(),
            }
        })
        .collect();
    (out, fps)
}

/// The rotation that takes the file's `up` axis to +Y.
fn up_to_y(up: DVec3) -> DQuat {
    DQuat::from_rotation_arc(up.normalize(), DVec3::Y)
}

/// Converts a parsed BVH into a clip (see the module docs for the order of steps).
pub fn clip_from_bvh(
    bvh: &Bvh,
    name: &str,
    source: &str,
    opts: &ClipOptions,
) -> Result<Clip, MotionError> {
    if bvh.frame_count() == 0 {
        return Err(MotionError::Invalid(format!(
            "{source}: the file has no frames"
        )));
    }
    let map: SmplMap = build_map(&bvh.joints, opts.map.as_ref(), source)?;
    let mut notes = vec![format!("skeleton family: {}", map.family)];
    notes.extend(map.notes.iter().cloned());
    let src_fps = 1.0 / bvh.frame_time;
    let (poses, fps) = resample(bvh, bvh.local_poses(), opts.fps);
    if (fps - src_fps).abs() >= 1e-3 * fps {
        notes.push(format!("resampled {src_fps:.3} fps → {fps:.3} fps"));
    }
    let mut world = Vec::with_capacity(bvh.joints.len());
    let mut joints = vec![DVec3::ZERO; poses.len() * smpl::COUNT];
    for (f, pose) in poses.iter().enumerate() {
        forward_kinematics(&bvh.joints, pose, &mut world);
        map.apply(&world, &mut joints[f * smpl::COUNT..(f + 1) * smpl::COUNT]);
    }
    let n = poses.len();

    let file_units = opts
        .map
        .as_ref()
        .and_then(|m| m.units.as_deref())
        .map(Units::parse)
        .transpose()
        .map_err(|e| MotionError::Map {
            path: source.into(),
            message: e,
        })?;
    let units = file_units
        .filter(|_| opts.units == Units::Auto)
        .unwrap_or(opts.units);
    let scale = match units.metres_per_unit() {
        Some(s) => {
            notes.push(format!("units: {} (given)", units.label()));
            s
        }
        None => {
            let f = &joints[0..smpl::COUNT];
            let stature = (f[smpl::HEAD] - f[smpl::PELVIS]).length()
                + 0.5
                    * ((f[smpl::L_HIP] - f[smpl::L_KNEE]).length()
                        + (f[smpl::R_HIP] - f[smpl::R_KNEE]).length())
                + 0.5
                    * ((f[smpl::L_KNEE] - f[smpl::L_ANKLE]).length()
                        + (f[smpl::R_KNEE] - f[smpl::R_ANKLE]).length());
            if stature <= 0.0 || !stature.is_finite() {
                return Err(MotionError::Invalid(format!(
                    "{source}: degenerate skeleton (zero size); pass --units"
                )));
            }
            let candidates = [Units::Metres, Units::Centimetres, Units::Inches, Units::Cmu];
            let best = candidates
                .iter()
                .min_by(|a, b| {
                    let da = (stature * a.metres_per_unit().unwrap() / 1.4).ln().abs();
                    let db = (stature * b.metres_per_unit().unwrap() / 1.4).ln().abs();
                    da.total_cmp(&db)
                })
                .copied()
                .unwrap();
            let s = best.metres_per_unit().unwrap();
            notes.push(format!(
                "units: {} (auto: stature proxy {:.2} m)",
                best.label(),
                stature * s
            ));
            s
        }
    };
    for p in &mut joints {
        *p *= scale;
    }

    let file_up = opts
        .map
        .as_ref()
        .and_then(|m| m.up.as_deref())
        .map(UpAxis::parse)
        .transpose()
        .map_err(|e| MotionError::Map {
            path: source.into(),
            message: e,
        })?;
    let up = file_up
        .filter(|_| opts.up == UpAxis::Auto)
        .unwrap_or(opts.up);
    let up_vec = match up {
        UpAxis::Axis(v) => {
            notes.push(format!("up axis: {v:?} (given)"));
            v
        }
        UpAxis::Auto => {
            let mut mean = DVec3::ZERO;
            for f in 0..n {
                let fr = &joints[f * smpl::COUNT..(f + 1) * smpl::COUNT];
                mean += fr[smpl::NECK] - 0.5 * (fr[smpl::L_ANKLE] + fr[smpl::R_ANKLE]);
            }
            let axes = [
                DVec3::X,
                DVec3::Y,
                DVec3::Z,
                -DVec3::X,
                -DVec3::Y,
                -DVec3::Z,
            ];
            let best = axes
                .iter()
                .copied()
                .max_by(|a, b| a.dot(mean).total_cmp(&b.dot(mean)))
                .unwrap();
            notes.push(format!("up axis: {} (auto)", axis_name(best)));
            best
        }
    };
    let rot = up_to_y(up_vec);
    if rot.angle_between(DQuat::IDENTITY) > 1e-12 {
        for p in &mut joints {
            *p = rot * *p;
        }
    }

    // Floor: lowest foot joint at y = 0 in the 5th percentile of frames.
    let lows: Vec<f64> = (0..n)
        .map(|f| {
            let fr = &joints[f * smpl::COUNT..(f + 1) * smpl::COUNT];
            [smpl::L_ANKLE, smpl::R_ANKLE, smpl::L_FOOT, smpl::R_FOOT]
                .iter()
                .map(|&j| fr[j].y)
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    on_floor(
        Clip {
            name: name.into(),
            source: source.into(),
            fps,
            skeleton: JointSet::smpl24(),
            joints,
            notes,
        },
        lows,
    )
}

/// Shifts a clip so the 5th percentile of `lows` (each frame's lowest foot or leaf height) sits at y = 0,
/// and refuses non-finite positions.
fn on_floor(mut clip: Clip, mut lows: Vec<f64>) -> Result<Clip, MotionError> {
    lows.sort_by(f64::total_cmp);
    let floor = lows[((lows.len() - 1) as f64 * 0.05).round() as usize];
    for p in &mut clip.joints {
        p.y -= floor;
    }
    clip.notes
        .push(format!("floor: shifted by {:.3} m", -floor));
    if clip.joints.iter().any(|p| !p.is_finite()) {
        return Err(MotionError::Invalid(format!(
            "{}: the motion produces non-finite joint positions",
            clip.source
        )));
    }
    Ok(clip)
}

/// Reads a BVH file as a clip on its own skeleton (every joint and End Site, End Sites named
/// `<parent>.end`): for animals and other non-human subjects. Units: given, or guessed from the root's mean
/// height above the lowest joint (more than 5 file units means centimetres, else metres). `up`: given, or +Y.
/// The floor is placed like [`load_clip`]'s, on the lowest leaf joint in the 5th percentile of frames.
pub fn load_skeleton_clip(
    path: &Path,
    units: Units,
    up: UpAxis,
    fps: Option<f64>,
) -> Result<Clip, MotionError> {
    let bvh = Bvh::read(path)?;
    let source = path.display().to_string();
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    if bvh.frame_count() == 0 {
        return Err(MotionError::Invalid(format!(
            "{source}: the file has no frames"
        )));
    }
    let names: Vec<(&str, Option<usize>)> = bvh
        .joints
        .iter()
        .map(|j| (j.name.as_str(), j.parent))
        .collect();
    let skeleton =
        JointSet::new(&name, &names).map_err(|e| MotionError::Invalid(format!("{source}: {e}")))?;
    let nj = skeleton.len();
    let src_fps = 1.0 / bvh.frame_time;
    let (poses, fps) = resample(&bvh, bvh.local_poses(), fps);
    let mut notes = Vec::new();
    if (fps - src_fps).abs() >= 1e-3 * fps {
        notes.push(format!("resampled {src_fps:.3} fps → {fps:.3} fps"));
    }
    let mut world = Vec::with_capacity(nj);
    let mut joints = Vec::with_capacity(poses.len() * nj);
    for pose in &poses {
        forward_kinematics(&bvh.joints, pose, &mut world);
        joints.extend_from_slice(&world);
    }
    let rot = match up {
        UpAxis::Axis(v) => up_to_y(v),
        UpAxis::Auto => DQuat::IDENTITY,
    };
    for p in &mut joints {
        *p = rot * *p;
    }
    let n = poses.len();
    let leaves: Vec<usize> = (0..nj)
        .filter(|&j| !skeleton.parents.contains(&Some(j)))
        .collect();
    let lowest = |joints: &[DVec3], f: usize| {
        leaves
            .iter()
            .map(|&j| joints[f * nj + j].y)
            .fold(f64::INFINITY, f64::min)
    };
    let scale = match units.metres_per_unit() {
        Some(s) => {
            notes.push(format!("units: {} (given)", units.label()));
            s
        }
        None => {
            let h = (0..n)
                .map(|f| joints[f * nj].y - lowest(&joints, f))
                .sum::<f64>()
                / n as f64;
            let (u, s) = if h > 5.0 {
                (Units::Centimetres, 0.01)
            } else {
                (Units::Metres, 1.0)
            };
            notes.push(format!(
                "units: {} (auto: root {h:.1} units above the lowest joint)",
                u.label()
            ));
            s
        }
    };
    for p in &mut joints {
        *p *= scale;
    }
    let lows: Vec<f64> = (0..n).map(|f| lowest(&joints, f)).collect();
    on_floor(
        Clip {
            name,
            source,
            fps,
            skeleton,
            joints,
            notes,
        },
        lows,
    )
}

fn axis_name(v: DVec3) -> &'static str {
    match (v.x, v.y, v.z) {
        (x, _, _) if x > 0.5 => "+X",
        (x, _, _) if x < -0.5 => "-X",
        (_, y, _) if y > 0.5 => "+Y",
        (_, y, _) if y < -0.5 => "-Y",
        (_, _, z) if z > 0.5 => "+Z",
        _ => "-Z",
    }
}
