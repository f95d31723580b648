//! The body as capsules on its bones, for line-of-sight tests between tags.
//!
//! A radio path between two tags is non-line-of-sight (NLoS) where it passes through the body. On the SMPL
//! skeleton each bone is a capsule with a radius typical of an adult (torso 13 cm, thigh 7.5 cm, forearm
//! 3.5 cm, …). On any other skeleton (animals) a bone's radius is a quarter of its length, between 2 and
//! 15 cm — a rough body, good enough to make paths under a belly or through a neck NLoS. A tag sits on the
//! surface of its own body part, so the first and last [`TAG_CLEARANCE_M`] of a path never count as blocked.

use crate::linalg::point_segment_distance_sq;
use crate::skeleton::{JointSet, smpl};
use glam::DVec3;

/// Length at each end of a path that is treated as clear (the tag is on the skin, facing out).
pub const TAG_CLEARANCE_M: f64 = 0.10;

/// Capsule radius of the bone ending at each SMPL joint (index = child joint; the pelvis has none).
pub const BONE_RADIUS_M: [f64; smpl::COUNT] = [
    0.0, 0.10, 0.10, 0.13, 0.075, 0.075, 0.13, 0.05, 0.05, 0.13, 0.04, 0.04, 0.12, 0.06, 0.06,
    0.07, 0.05, 0.05, 0.045, 0.045, 0.035, 0.035, 0.03, 0.03,
];

/// A body's capsules: `(parent joint, child joint, radius in metres)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    capsules: Vec<(usize, usize, f64)>,
}

impl Body {
    /// The capsules of `skeleton`; `rest` (one position per joint) sizes them on non-SMPL skeletons.
    pub fn new(skeleton: &JointSet, rest: &[DVec3]) -> Self {
        let smpl24 = *skeleton == JointSet::smpl24();
        let capsules = skeleton
            .bones()
            .into_iter()
            .map(|(p, c)| {
                let r = if smpl24 {
                    BONE_RADIUS_M[c]
                } else {
                    (0.25 * (rest[c] - rest[p]).length()).clamp(0.02, 0.15)
                };
                (p, c, r)
            })
            .collect();
        Self { capsules }
    }

    /// Length (metres) of the straight path `a → b` that lies inside the body posed as `joints`.
    pub fn blocked_length(&self, a: DVec3, b: DVec3, joints: &[DVec3]) -> f64 {
        blocked_length_in(&self.capsules, a, b, joints)
    }
}

fn blocked_length_in(
    capsules: &[(usize, usize, f64)],
    a: DVec3,
    b: DVec3,
    joints: &[DVec3],
) -> f64 {
    const SAMPLES: usize = 16;
    let len = (b - a).length();
    let interior = len - 2.0 * TAG_CLEARANCE_M;
    if interior <= 0.0 {
        return 0.0;
    }
    let dir = (b - a) / len;
    let start = a + dir * TAG_CLEARANCE_M;
    let step = interior / SAMPLES as f64;
    let mut inside = 0;
    for k in 0..SAMPLES {
        let p = start + dir * (step * (k as f64 + 0.5));
        let hit = capsules
            .iter()
            .any(|&(parent, c, r)| point_segment_distance_sq(p, joints[parent], joints[c]) < r * r);
        if hit {
            inside += 1;
        }
    }
    interior * inside as f64 / SAMPLES as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing() -> Vec<DVec3> {
        // A crude upright body along +Y at the origin.
        let mut j = vec![DVec3::ZERO; 24];
        let y = |v| DVec3::new(0.0, v, 0.0);
        j[smpl::PELVIS] = y(1.0);
        j[smpl::SPINE1] = y(1.1);
        j[smpl::SPINE2] = y(1.25);
        j[smpl::SPINE3] = y(1.3);
        j[smpl::NECK] = y(1.5);
        j[smpl::HEAD] = y(1.6);
        for (s, x) in [(0usize, 0.1), (1, -0.1)] {
            j[smpl::L_HIP + s] = DVec3::new(x, 0.92, 0.0);
            j[smpl::L_KNEE + s] = DVec3::new(x, 0.5, 0.0);
            j[smpl::L_ANKLE + s] = DVec3::new(x, 0.08, 0.0);
            j[smpl::L_FOOT + s] = DVec3::new(x, 0.03, 0.12);
            j[smpl::L_COLLAR + s] = DVec3::new(x * 0.7, 1.45, 0.0);
            j[smpl::L_SHOULDER + s] = DVec3::new(x * 1.7, 1.42, 0.0);
            j[smpl::L_ELBOW + s] = DVec3::new(x * 1.9, 1.15, 0.0);
            j[smpl::L_WRIST + s] = DVec3::new(x * 2.0, 0.9, 0.0);
            j[smpl::L_HAND + s] = DVec3::new(x * 2.0, 0.82, 0.0);
        }
        j
    }

    #[test]
    fn a_path_through_the_torso_is_blocked_and_one_beside_it_is_not() {
        let j = standing();
        let body = Body::new(&JointSet::smpl24(), &j);
        let blocked_length = |a, b, j: &[DVec3]| body.blocked_length(a, b, j);
        let through = blocked_length(DVec3::new(0.0, 1.2, -1.0), DVec3::new(0.0, 1.2, 1.0), &j);
        assert!(
            (0.2..0.3).contains(&through),
            "torso is about 26 cm deep: {through}"
        );
        let beside = blocked_length(DVec3::new(1.0, 1.2, -1.0), DVec3::new(1.0, 1.2, 1.0), &j);
        assert_eq!(beside, 0.0);
    }
}
