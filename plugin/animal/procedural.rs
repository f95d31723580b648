//! Procedural quadruped gaits on a rig: the project's own animal motion (demos, tests, `field_replay`).
//!
//! Feet follow a gait's timing (duty factor and phase offsets per foot): planted feet stay put, swinging
//! feet move one stride forward on an arc. The withers go round a circle at constant speed with a small bob, the head
//! nods, and the rig's own quadruped IK ([`QuadrupedRetargeter`]) poses the rest, so bone lengths are the
//! rig's. Speeds and periods scale with the rig's size by dynamic similarity (√(g·h)).

use crate::animal::retarget::{QuadrupedRetargeter, QuadrupedTargets};
use crate::motion::Clip;
use glam::{DVec3, Quat, Vec3};
use std::f32::consts::PI;

/// A procedural gait.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProceduralGait {
    /// Four-beat walk (lateral sequence), duty 0.65.
    Walk,
    /// Trot: diagonal pairs together, duty 0.45.
    Trot,
}

impl ProceduralGait {
    /// Parses `walk` or `trot`.
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        match s {
            "walk" => Ok(Self::Walk),
            "trot" => Ok(Self::Trot),
            other => Err(format!("unknown gait `{other}` (walk, trot)").into()),
        }
    }

    /// (phase offsets of the feet in FL, FR, RL, RR order, duty factor, Froude speed factor, period factor).
    fn timing(self) -> ([f32; 4], f32, f32, f32) {
        match self {
            Self::Walk => ([0.0, 0.5, 0.75, 0.25], 0.65, 0.3, 1.3),
            Self::Trot => ([0.0, 0.5, 0.5, 0.0], 0.45, 0.55, 0.75),
        }
    }
}

/// `seconds` of `gait` on `rig` at `fps`, going round a circle about the origin (radius 2.5 × the withers
/// height, at least 1.5 m, so the motion stays inside a capture area): a clip on the rig's own skeleton
/// (every joint, rig names).
pub fn procedural_clip(
    rig: &QuadrupedRetargeter,
    gait: ProceduralGait,
    seconds: f64,
    fps: f64,
) -> Clip {
    let sk = rig.skeleton();
    let rest = sk.rest_positions();
    let parts = rig.parts();
    let h = rig.withers_height.max(0.05);
    let (offsets, duty, froude, period_k) = gait.timing();
    let v = froude * (9.81 * h).sqrt();
    let period = period_k * h.sqrt();
    let radius = (2.5 * h).max(1.5);
    // The body's placement at time t: on the circle, heading along it (the rig's rest forward is +Z).
    let place = |p: Vec3, t: f32| -> Vec3 {
        let a = v * t / radius;
        let centre = Vec3::new(radius * (1.0 - a.cos()), 0.0, radius * a.sin());
        centre + Quat::from_rotation_y(a) * p
    };
    let frames = (seconds * fps).round().max(1.0) as usize;
    let mut joints = Vec::with_capacity(frames * sk.len());
    for f in 0..frames {
        let t = f as f32 / fps as f32;
        let bob = Vec3::Y * 0.012 * h * (4.0 * PI * t / period).sin();
        let feet = [0, 1, 2, 3].map(|k| {
            let rest_foot = rest[parts.feet()[k]];
            let x = t / period - offsets[k];
            let (c, p) = (x.floor(), x - x.floor());
            // Where the foot is planted in cycle c: under its rest place as the body is at mid-stance.
            let planted = |c: f32| place(rest_foot, (c + offsets[k] + 0.5 * duty) * period);
            if p < duty {
                planted(c)
            } else {
                let s = (p - duty) / (1.0 - duty);
                let s = s * s * (3.0 - 2.0 * s);
                planted(c).lerp(planted(c + 1.0), s) + Vec3::Y * 0.12 * h * (PI * s).sin()
            }
        });
        let nod = Vec3::Y * 0.02 * h * (2.0 * PI * t / period).sin();
        let targets = QuadrupedTargets {
            withers: place(rest[parts.withers()], t) + bob,
            head: place(rest[parts.head()], t) + bob + nod,
            feet,
            pelvis: None,
            tail: None,
        };
        let pose = rig.solve(&targets);
        joints.extend(pose.world.iter().map(|p| p.as_dvec3()));
    }
    let skeleton = sk.joint_set("rig");
    Clip {
        name: format!("{gait:?}").to_lowercase(),
        source: "<procedural>".into(),
        fps,
        skeleton,
        joints,
        notes: vec![format!(
            "procedural {gait:?}: {v:.2} m/s round a {radius:.1} m circle, period {period:.2} s"
        )],
    }
}

/// The foot positions of a clip on a rig skeleton (for tests and reports).
pub fn feet_track(clip: &Clip, feet: [usize; 4]) -> Vec<[DVec3; 4]> {
    (0..clip.frame_count())
        .map(|f| feet.map(|j| clip.frame(f)[j]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::animal::contact::true_contacts;
    use crate::animal::gait::{GaitAnalysis, GaitParams, GaitPattern};
    use crate::rig::{RigSkeleton, generate};

    #[test]
    fn procedural_gaits_show_their_own_pattern() {
        let spec = generate::donkey();
        let rig =
            QuadrupedRetargeter::new(RigSkeleton::from_gltf(&spec.to_glb().unwrap(), "d").unwrap())
                .unwrap();
        for (gait, want) in [
            (ProceduralGait::Trot, GaitPattern::Trot),
            (ProceduralGait::Walk, GaitPattern::FourBeat),
        ] {
            let clip = procedural_clip(&rig, gait, 12.0, 30.0);
            let feet = feet_track(&clip, rig.parts().feet());
            let per_foot: Vec<Vec<bool>> = (0..4)
                .map(|k| {
                    let p: Vec<DVec3> = feet.iter().map(|f| f[k]).collect();
                    true_contacts(&p, 30.0, f64::from(rig.withers_height))
                })
                .collect();
            let contacts: Vec<[bool; 4]> = (0..feet.len())
                .map(|f| [0, 1, 2, 3].map(|k| per_foot[k][f]))
                .collect();
            let g = GaitAnalysis::new(&contacts, 30.0, GaitParams::default());
            assert_eq!(g.pattern, want, "{gait:?}: {:?}", g.offsets);
        }
    }
}
