//! The analytic two-bone solver (upper limb + lower limb) with a pole and a soft limit near full extension.
//!
//! The law of cosines places the middle joint; the bend plane contains the root, the target and the pole.
//! Close to full extension a straight limb snaps, which looks like a pop in animation; instead, from
//! `1 − softness` of the full reach on, the reached distance approaches full extension exponentially, so the
//! tip slides smoothly and never quite locks the joint.

use glam::Vec3;

/// The three joints of a limb.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limb {
    /// Root joint (hip, shoulder).
    pub root: Vec3,
    /// Middle joint (knee, elbow).
    pub mid: Vec3,
    /// Tip joint (ankle, wrist).
    pub tip: Vec3,
}

/// Solves a limb with bone lengths `l1`, `l2` towards `target`, bending towards `pole`. `softness` in
/// [0, 0.2] is the share of the reach given to the soft limit (0 = hard).
pub fn solve(root: Vec3, l1: f32, l2: f32, target: Vec3, pole: Vec3, softness: f32) -> Limb {
    let reach = l1 + l2;
    let to_target = target - root;
    let dir = to_target.normalize_or(Vec3::NEG_Y);
    let mut d = to_target.length().max((l1 - l2).abs() + 1e-5);
    let s = softness.clamp(0.0, 0.2) * reach;
    let soft_start = reach - s;
    if s > 0.0 && d > soft_start {
        d = soft_start + s * (1.0 - (-(d - soft_start) / s).exp());
    }
    d = d.min(reach);
    let cos_a = ((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d)).clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
    let p = pole - root;
    let mut bend = p - dir * p.dot(dir);
    if bend.length_squared() < 1e-10 {
        bend = dir.any_orthonormal_vector();
    }
    let bend = bend.normalize();
    let mid = root + dir * (l1 * cos_a) + bend * (l1 * sin_a);
    let tip = root + dir * d;
    Limb { root, mid, tip }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::test_util::random_target;
    use crate::sim::rng::Rng;

    #[test]
    fn reachable_targets_are_met_exactly_with_lengths_kept_and_the_knee_towards_the_pole() {
        let mut rng = Rng::new(6);
        for _ in 0..500 {
            let (l1, l2) = (rng.range(0.2, 0.5) as f32, rng.range(0.2, 0.5) as f32);
            let target = loop {
                let t = random_target(&mut rng, 0.95 * (l1 + l2));
                if t.length() > (l1 - l2).abs() + 0.01 {
                    break t;
                }
            };
            let pole = random_target(&mut rng, 2.0);
            let limb = solve(Vec3::ZERO, l1, l2, target, pole, 0.0);
            assert!((limb.tip - target).length() < 1e-5);
            assert!(((limb.mid - limb.root).length() - l1).abs() < 1e-5);
            assert!(((limb.tip - limb.mid).length() - l2).abs() < 1e-4);
            // The middle joint lies in the plane of root, target and pole, on the pole's side.
            let n = target.cross(pole);
            if n.length() > 1e-3 {
                assert!(limb.mid.dot(n.normalize()).abs() < 1e-4);
                let dir = target.normalize();
                let side = pole - dir * pole.dot(dir);
                assert!((limb.mid - dir * limb.mid.dot(dir)).dot(side) >= -1e-6);
            }
        }
    }

    #[test]
    fn the_soft_limit_is_smooth_and_never_overextends() {
        let (l1, l2) = (0.45f32, 0.42f32);
        let mut prev: Option<f32> = None;
        for k in 0..200 {
            let d = 0.5 + k as f32 * 0.005;
            let limb = solve(Vec3::ZERO, l1, l2, Vec3::new(0.0, -d, 0.0), Vec3::Z, 0.05);
            let reached = limb.tip.length();
            assert!(reached <= l1 + l2 + 1e-6);
            if let Some(p) = prev {
                assert!(
                    reached >= p - 1e-6 && reached - p <= 0.005 + 1e-6,
                    "monotone and continuous"
                );
            }
            prev = Some(reached);
        }
        let hard = solve(Vec3::ZERO, l1, l2, Vec3::new(0.0, -0.86, 0.0), Vec3::Z, 0.0);
        assert!((hard.tip.length() - 0.86).abs() < 1e-5);
    }
}
