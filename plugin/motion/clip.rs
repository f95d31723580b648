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
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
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
                    )
                    .into());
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
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        let v = match s.to_ascii_lowercase().as_str() {
            "auto" => return Ok(Self::Auto),
            "y" | "+y" => DVec3::Y,
            "z" | "+z" => DVec3::Z,
            "x" | "+x" => DVec3::X,
            "-y" => -DVec3::Y,
            "-z" => -DVec3::Z,
            "-x" => -DVec3::X,
            _ => {
                return Err(
                    format!("unknown up axis `{s}`: expected auto, x, y, z, -x, -y or -z").into(),
                );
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

    /// The same motion on a body `size` times as large, by dynamic similarity (equal Froude number): every
    /// length `size` times, every duration `√size` times (a camel's stride is slower than a dog's), resampled
    /// at the same frame rate. `size` must be positive and finite.
    pub fn scaled(&self, size: f64) -> Result<Clip, String> {
        if !(size.is_finite() && size > 0.0) {
            return Err(format!("a clip's scale must be positive, got {size}"));
        }
        let nj = self.skeleton.len();
        let n = self.frame_count();
        let stretch = size.sqrt();
        let frames = if n == 0 {
            0
        } else {
            ((n - 1) as f64 * stretch).round() as usize + 1
        };
        let mut joints = vec![DVec3::ZERO; frames * nj];
        for (f, out) in joints.chunks_mut(nj.max(1)).enumerate() {
            self.sample(f as f64 / self.fps / stretch, out);
            out.iter_mut().for_each(|p| *p *= size);
        }
        let mut notes = self.notes.clone();
        notes.push(format!(
            "scaled ×{size} (lengths), ×{stretch:.3} (durations)"
        ));
        Ok(Clip {
            name: self.name.clone(),
            source: self.source.clone(),
            fps: self.fps,
            skeleton: self.skeleton.clone(),
            joints,
            notes,
        })
    }

    /// Shifts the whole clip horizontally so its first root (pelvis) position sits at `(x, z)`.
    pub fn start_at(&mut self, x: f64, z: f64) {
        if self.frame_count() == 0 {
            return;
        }
        let first = self.frame(0)[0];
        let shift = DVec3::new(x - first.x, 0.0, z - first.z);
        for p in &mut self.joints {
            *p += shift;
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
            message: e.to_string(),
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
            message: e.to_string(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::Channel;
    use crate::motion::demo::demo_bvh;

    fn convert(bvh: &Bvh, fps: Option<f64>) -> Clip {
        let opts = ClipOptions {
            fps,
            ..ClipOptions::default()
        };
        clip_from_bvh(bvh, "demo", "<test>", &opts).unwrap()
    }

    /// The largest distance between the same joint of two clips (the same frame count required).
    fn max_gap(a: &Clip, b: &Clip) -> f64 {
        assert_eq!(a.joints.len(), b.joints.len(), "frame counts");
        a.joints
            .iter()
            .zip(&b.joints)
            .map(|(p, q)| (*p - *q).length())
            .fold(0.0, f64::max)
    }

    /// Applies `f` to every translation the file holds: OFFSETs and position channels.
    fn map_lengths(bvh: &mut Bvh, f: impl Fn(f64) -> f64) {
        for j in &mut bvh.joints {
            j.offset = DVec3::new(f(j.offset.x), f(j.offset.y), f(j.offset.z));
        }
        let positions: Vec<usize> = bvh
            .joints
            .iter()
            .flat_map(|j| {
                j.channels.iter().enumerate().filter_map(move |(k, c)| {
                    matches!(
                        c,
                        Channel::Xposition | Channel::Yposition | Channel::Zposition
                    )
                    .then_some(j.first_channel + k)
                })
            })
            .collect();
        for frame in bvh.values.chunks_mut(bvh.channel_count) {
            for &c in &positions {
                frame[c] = f(frame[c]);
            }
        }
    }

    // The conversion is exact arithmetic on float64 file values; 1e-9 m is a few hundred ulps of metre-scale
    // positions, room for the reordered products a unit or axis change causes.
    const EXACT_M: f64 = 1e-9;

    #[test]
    fn units_are_detected_from_the_skeletons_size_and_converted_exactly() {
        let metres = demo_bvh(2.0);
        let reference = convert(&metres, None);
        assert!(
            reference
                .notes
                .iter()
                .any(|n| n.starts_with("units: m (auto"))
        );
        for (per_metre, label) in [
            (100.0, "cm"),
            (1.0 / 0.0254, "in"),
            (1.0 / CMU_UNIT_M, "CMU units"),
        ] {
            let mut file = metres.clone();
            map_lengths(&mut file, |v| v * per_metre);
            let clip = convert(&file, None);
            let note = format!("units: {label} (auto");
            assert!(
                clip.notes.iter().any(|n| n.starts_with(&note)),
                "{label}: {:?}",
                clip.notes
            );
            assert!(
                max_gap(&clip, &reference) < EXACT_M,
                "{label}: {}",
                max_gap(&clip, &reference)
            );
        }
        // Given units win over the guess: centimetres read as metres make a 100× giant.
        let opts = ClipOptions {
            fps: None,
            units: Units::Centimetres,
            ..ClipOptions::default()
        };
        let shrunk = clip_from_bvh(&metres, "demo", "<test>", &opts).unwrap();
        let height = |c: &Clip| c.frame(0)[smpl::HEAD].y;
        assert!((height(&shrunk) * 100.0 - height(&reference)).abs() < EXACT_M);
    }

    #[test]
    fn a_z_up_file_is_detected_and_turned_to_y_up() {
        let y_up = demo_bvh(2.0);
        let reference = convert(&y_up, None);
        // Rotate the whole file so +Y becomes +Z: the root's offset, translation and rotation.
        let turn = DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2);
        assert!((turn * DVec3::Y - DVec3::Z).length() < 1e-12);
        let mut z_up = y_up.clone();
        let root = &mut z_up.joints[0];
        // The demo's root channels: X, Y, Z position, then Y, X, Z rotation (intrinsic: Ry·Rx·Rz).
        assert_eq!(
            root.channels,
            [
                Channel::Xposition,
                Channel::Yposition,
                Channel::Zposition,
                Channel::Yrotation,
                Channel::Xrotation,
                Channel::Zrotation
            ]
        );
        root.offset = turn * root.offset;
        let c0 = root.first_channel;
        for frame in z_up.values.chunks_mut(y_up.channel_count) {
            let v = &mut frame[c0..c0 + 6];
            let p = turn * DVec3::new(v[0], v[1], v[2]);
            let r = |d: f64| d.to_radians();
            let q = turn
                * DQuat::from_rotation_y(r(v[3]))
                * DQuat::from_rotation_x(r(v[4]))
                * DQuat::from_rotation_z(r(v[5]));
            let (y, x, z) = q.to_euler(glam::EulerRot::YXZ);
            let again =
                DQuat::from_rotation_y(y) * DQuat::from_rotation_x(x) * DQuat::from_rotation_z(z);
            assert!(again.abs_diff_eq(q, 1e-12) || again.abs_diff_eq(-q, 1e-12));
            v.copy_from_slice(&[
                p.x,
                p.y,
                p.z,
                y.to_degrees(),
                x.to_degrees(),
                z.to_degrees(),
            ]);
        }
        let clip = convert(&z_up, None);
        assert!(
            clip.notes.iter().any(|n| n == "up axis: +Z (auto)"),
            "{:?}",
            clip.notes
        );
        assert!(
            max_gap(&clip, &reference) < EXACT_M,
            "{}",
            max_gap(&clip, &reference)
        );
    }

    #[test]
    fn the_floor_is_under_the_lowest_foot_whatever_the_files_height() {
        let file = demo_bvh(2.0);
        let reference = convert(&file, None);
        let mut raised = file.clone();
        let c = raised.joints[0].first_channel + 1; // the root's Yposition
        for frame in raised.values.chunks_mut(file.channel_count) {
            frame[c] += 0.75;
        }
        let clip = convert(&raised, None);
        assert!(max_gap(&clip, &reference) < EXACT_M);
        // The 5th percentile of each frame's lowest foot joint is the floor.
        let mut lows: Vec<f64> = (0..clip.frame_count())
            .map(|f| {
                [smpl::L_ANKLE, smpl::R_ANKLE, smpl::L_FOOT, smpl::R_FOOT]
                    .iter()
                    .map(|&j| clip.frame(f)[j].y)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        lows.sort_by(f64::total_cmp);
        let p5 = lows[((lows.len() - 1) as f64 * 0.05).round() as usize];
        assert!(p5.abs() < EXACT_M, "{p5}");
    }

    #[test]
    fn resampling_keeps_the_source_frames_and_the_bone_lengths() {
        let file = demo_bvh(2.0);
        assert!(
            (1.0 / file.frame_time - 60.0).abs() < 1e-6,
            "the demo is 60 fps"
        );
        let source = convert(&file, None);
        let at30 = convert(&file, Some(30.0));
        assert_eq!(at30.fps, 30.0);
        // (n − 1) intervals of 1/60 s hold (n − 1) / 2 of 1/30 s.
        assert_eq!(at30.frame_count(), (source.frame_count() - 1) / 2 + 1);
        assert!(
            at30.notes
                .iter()
                .any(|n| n.starts_with("resampled 60.000 fps → 30.000 fps"))
        );
        let mut worst_kept: f64 = 0.0;
        for f in 0..at30.frame_count() {
            for (p, q) in at30.frame(f).iter().zip(source.frame(2 * f)) {
                worst_kept = worst_kept.max((*p - *q).length());
            }
        }
        assert!(
            worst_kept < EXACT_M,
            "source frames moved by {worst_kept} m"
        );
        // At 45 fps most frames fall between the file's: rotations are slerped, not positions lerped, so
        // every bone keeps its length.
        let at45 = convert(&file, Some(45.0));
        let bone =
            |c: &Clip, f: usize, a: usize, b: usize| (c.frame(f)[a] - c.frame(f)[b]).length();
        for (a, b) in [
            (smpl::L_KNEE, smpl::L_ANKLE),
            (smpl::R_ELBOW, smpl::R_WRIST),
            (smpl::L_HIP, smpl::L_KNEE),
        ] {
            let rest = bone(&source, 0, a, b);
            for f in 0..at45.frame_count() {
                assert!(
                    (bone(&at45, f, a, b) - rest).abs() < EXACT_M,
                    "frame {f}, bone {a}-{b}"
                );
            }
        }
        // Within 0.1 % of the target rate, a file is taken as it is (rounded frame times).
        let mut rounded = file.clone();
        rounded.frame_time = 0.0166667;
        let kept = convert(&rounded, Some(60.0));
        assert_eq!(kept.frame_count(), source.frame_count());
        assert!(!kept.notes.iter().any(|n| n.starts_with("resampled")));
    }
}
