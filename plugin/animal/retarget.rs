//! Quadruped IK on a rig: legs by two-bone IK with poles, spine, neck and tail by FABRIK between the sensed
//! points, everything else (ears, jaw, toes) static relative to its parent.
//!
//! Per frame: the body is oriented from the spine (pelvis → withers) and placed on the pelvis; if a foot
//! target is out of its leg's reach the whole body moves towards it first (so locked feet stay reachable);
//! then, parents first, the spine and neck chains are solved by FABRIK from their roots to the withers and
//! head targets, and each leg by two-bone IK towards its foot target with the knee bent the way the rig's
//! rest pose bends it. Legs of four or more joints keep their last segment (pastern, paw) at its rest
//! attitude turned with the body's heading.

use super::QuadrupedParts;
use crate::ik::{Budget, Chain, fabrik, two_bone};
use crate::rig::{LocalTransform, RigSkeleton};
use glam::{DVec3, Mat3, Quat, Vec3};

/// Targets of one frame, in the rig's world frame (already scaled to the rig).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuadrupedTargets {
    /// Withers.
    pub withers: Vec3,
    /// Head.
    pub head: Vec3,
    /// Feet, front left, front right, rear left, rear right.
    pub feet: [Vec3; 4],
    /// Pelvis, when sensed (else placed behind the withers at the rig's body length).
    pub pelvis: Option<Vec3>,
    /// Tail tip, when sensed (else the tail stays at rest).
    pub tail: Option<Vec3>,
}

/// One solved frame.
#[derive(Clone, Debug)]
pub struct QuadrupedPose {
    /// Local transforms of every rig joint.
    pub local: Vec<LocalTransform>,
    /// World positions of every rig joint.
    pub world: Vec<Vec3>,
    /// How far the body was moved so the feet stay reachable, metres.
    pub root_shift: f32,
}

/// Drives a quadruped rig from sparse targets.
#[derive(Clone, Debug)]
pub struct QuadrupedRetargeter {
    skeleton: RigSkeleton,
    parts: QuadrupedParts,
    rest_world: Vec<Vec3>,
    rest_rot_world: Vec<Quat>,
    order: Vec<usize>,
    /// Withers height above the feet at rest, metres.
    pub withers_height: f32,
    /// Horizontal distance between the mid front feet and mid rear feet at rest, metres.
    pub body_length: f32,
}

fn horiz(v: Vec3) -> Vec3 {
    Vec3::new(v.x, 0.0, v.z)
}

/// An orthonormal frame with `axis` as its third column and `side` (made orthogonal) as its first.
fn frame(axis: Vec3, side: Vec3) -> Mat3 {
    let u = axis.normalize_or(Vec3::Z);
    let x = (side - u * side.dot(u)).normalize_or(Vec3::X);
    Mat3::from_cols(x, u.cross(x), u)
}

impl QuadrupedRetargeter {
    /// Finds the quadruped's parts on `skeleton` (see [`QuadrupedParts::detect`]).
    pub fn new(skeleton: RigSkeleton) -> Result<Self, crate::rig::RigMapError> {
        let rest_world = skeleton.rest_positions();
        let rest_d: Vec<DVec3> = rest_world.iter().map(|p| p.as_dvec3()).collect();
        let parts = QuadrupedParts::detect(&skeleton.names, &skeleton.parents, &rest_d)?;
        let rest_rot_world = skeleton
            .world(&skeleton.rest)
            .iter()
            .map(|m| m.to_scale_rotation_translation().1)
            .collect();
        let feet = parts.feet().map(|f| rest_world[f]);
        let withers_height =
            rest_world[parts.withers()].y - feet.iter().map(|f| f.y).sum::<f32>() / 4.0;
        let body_length = horiz(0.5 * (feet[0] + feet[1]) - 0.5 * (feet[2] + feet[3])).length();
        let order = skeleton.parents_first();
        Ok(Self {
            skeleton,
            parts,
            rest_world,
            rest_rot_world,
            order,
            withers_height,
            body_length,
        })
    }

    /// The rig's skeleton.
    pub fn skeleton(&self) -> &RigSkeleton {
        &self.skeleton
    }

    /// The parts found on the rig.
    pub fn parts(&self) -> &QuadrupedParts {
        &self.parts
    }

    /// The two-bone joints `(a, b, c)` of a leg and the foot below `c` when the leg is longer than three.
    fn leg_joints(leg: &[usize]) -> (usize, usize, usize, Option<usize>) {
        let n = leg.len();
        if n >= 4 {
            (leg[n - 4], leg[n - 3], leg[n - 2], Some(leg[n - 1]))
        } else {
            (leg[0], leg[1.min(n - 1)], leg[n - 1], None)
        }
    }

    /// Solves one frame.
    pub fn solve(&self, t: &QuadrupedTargets) -> QuadrupedPose {
        let sk = &self.skeleton;
        let rw = &self.rest_world;
        let (pel, wit) = (self.parts.pelvis(), self.parts.withers());
        let forward = {
            let f = match t.pelvis {
                Some(p) => horiz(t.withers - p),
                None => {
                    horiz(0.5 * (t.feet[0] + t.feet[1]) - 0.5 * (t.feet[2] + t.feet[3]))
                        + 0.5 * horiz(t.head - t.withers)
                }
            };
            f.normalize_or(horiz(rw[wit] - rw[pel]).normalize_or(Vec3::Z))
        };
        let rest_fwd = horiz(rw[wit] - rw[pel]).normalize_or(Vec3::Z);
        let yaw = Quat::from_rotation_arc(rest_fwd, forward);
        let mut withers = t.withers;
        let mut pelvis = t.pelvis.unwrap_or_else(|| {
            let d = rw[pel] - rw[wit];
            withers + yaw * Vec3::new(d.x, 0.0, d.z) + Vec3::Y * d.y
        });
        // Ankle goals: legs of four or more joints keep their last segment at its rest attitude.
        let ankle_goal = |k: usize| -> Vec3 {
            let (_, _, c, foot) = Self::leg_joints(&self.parts.legs[k]);
            match foot {
                Some(f) => t.feet[k] + yaw * (rw[c] - rw[f]),
                None => t.feet[k],
            }
        };
        let mut root_shift = Vec3::ZERO;
        let mut rot = Quat::IDENTITY;
        for _ in 0..8 {
            let s0 = rw[wit] - rw[pel];
            let s1 = withers - pelvis;
            let m0 = frame(s0, Vec3::Y.cross(s0));
            let m1 = frame(s1, Vec3::Y.cross(s1));
            rot = Quat::from_mat3(&(m1 * m0.transpose())).normalize();
            // Reach: estimate each two-bone root rigidly with its half of the body.
            let (mut shift, mut over) = (Vec3::ZERO, 0);
            for k in 0..4 {
                let (a, b, c, _) = Self::leg_joints(&self.parts.legs[k]);
                let (anchor, anchor_rest) = if k < 2 {
                    (withers, rw[wit])
                } else {
                    (pelvis, rw[pel])
                };
                let root = anchor + rot * (rw[a] - anchor_rest);
                let reach = (rw[b] - rw[a]).length() + (rw[c] - rw[b]).length();
                let to = ankle_goal(k) - root;
                let excess = to.length() - 0.999 * reach;
                if excess > 1e-4 {
                    shift += to.normalize_or_zero() * excess;
                    over += 1;
                }
            }
            if over == 0 {
                break;
            }
            let s = shift / over as f32;
            pelvis += s;
            withers += s;
            root_shift += s;
        }
        // Forward kinematics, parents first, with aims set as each chain's root becomes known.
        let n = sk.len();
        let mut local = sk.rest.clone();
        let mut world_m = vec![glam::Mat4::IDENTITY; n];
        let mut aim: Vec<Option<(usize, Vec3)>> = vec![None; n];
        let chain_aims = |aim: &mut Vec<Option<(usize, Vec3)>>, joints: &[usize], pos: &[Vec3]| {
            for i in 0..joints.len() - 1 {
                aim[joints[i]] = Some((joints[i + 1], pos[i + 1]));
            }
        };
        let fabrik_chain = |joints: &[usize], origin: Vec3, origin_rest: Vec3, goal: Vec3| {
            let init: Vec<Vec3> = joints
                .iter()
                .map(|&j| origin + rot * (rw[j] - origin_rest))
                .collect();
            let mut chain = Chain::new(init);
            fabrik::solve(
                &mut chain,
                goal,
                Budget {
                    max_iterations: 20,
                    tolerance: 1e-4,
                },
            );
            chain.joints
        };
        // Spine: pelvis → withers.
        let spine_pos = fabrik_chain(&self.parts.spine, pelvis, rw[pel], withers);
        chain_aims(&mut aim, &self.parts.spine, &spine_pos);
        let legs = &self.parts.legs;
        let tail = &self.parts.tail;
        let neck = &self.parts.neck;
        for &k in &self.order {
            let parent_m = sk.parents[k].map_or(glam::Mat4::IDENTITY, |p| world_m[p]);
            let parent_rot = parent_m.to_scale_rotation_translation().1;
            let mut l = local[k];
            let here = (parent_m * l.matrix()).w_axis.truncate();
            if k == self.parts.root {
                let world_rot = rot * self.rest_rot_world[k];
                let target = pelvis - rot * (rw[pel] - rw[k]);
                l.translation = parent_m.inverse().transform_point3(target);
                l.rotation = (parent_rot.inverse() * world_rot).normalize();
            } else if k == wit {
                // The withers turns with the body, so the shoulders stay where the reach check put them.
                l.rotation = (parent_rot.inverse() * rot * self.rest_rot_world[k]).normalize();
            } else {
                // Neck and tail: FABRIK from where their first joint ended up.
                for (chain, goal) in [(neck, Some(t.head)), (tail, t.tail)] {
                    if let (Some(goal), Some(&first)) = (goal, chain.first())
                        && k == first
                        && chain.len() >= 2
                    {
                        let pos = fabrik_chain(chain, here, rw[first], goal);
                        chain_aims(&mut aim, chain, &pos);
                    }
                }
                for (leg_k, leg) in legs.iter().enumerate() {
                    let (a, b, c, foot) = Self::leg_joints(leg);
                    if k != a {
                        continue;
                    }
                    let (l1, l2) = ((rw[b] - rw[a]).length(), (rw[c] - rw[b]).length());
                    // The knee bends away from the rest pose's straight line, turned with the body.
                    let line = (rw[c] - rw[a]).normalize_or(Vec3::NEG_Y);
                    let off = (rw[b] - rw[a]) - line * (rw[b] - rw[a]).dot(line);
                    let pole_dir = if off.length_squared() > 1e-10 {
                        off.normalize()
                    } else if leg_k < 2 {
                        rest_fwd
                    } else {
                        -rest_fwd
                    };
                    let goal = ankle_goal(leg_k);
                    let limb = two_bone::solve(here, l1, l2, goal, here + rot * pole_dir, 0.0);
                    aim[a] = Some((b, limb.mid));
                    aim[b] = Some((c, limb.tip));
                    if let Some(f) = foot {
                        aim[c] = Some((f, t.feet[leg_k]));
                    }
                }
                if let Some((child, goal)) = aim[k] {
                    let m0 = parent_m * l.matrix();
                    let rot0 = m0.to_scale_rotation_translation().1;
                    let rest_dir = rw[child] - rw[k];
                    let cur = rot0 * (self.rest_rot_world[k].inverse() * rest_dir);
                    let want = goal - here;
                    if cur.length_squared() > 1e-12 && want.length_squared() > 1e-12 {
                        let desired =
                            Quat::from_rotation_arc(cur.normalize(), want.normalize()) * rot0;
                        l.rotation = (parent_rot.inverse() * desired).normalize();
                    }
                }
            }
            local[k] = l;
            world_m[k] = parent_m * l.matrix();
        }
        QuadrupedPose {
            world: world_m.iter().map(|m| m.w_axis.truncate()).collect(),
            local,
            root_shift: root_shift.length(),
        }
    }

    /// The joints whose translation the solve changes (the root only).
    pub fn moves_translation(&self, k: usize) -> bool {
        k == self.parts.root
    }

    /// Largest relative change of a bone's length against the rest pose, % (the root excluded).
    pub fn bone_length_change_pct(&self, world: &[Vec3]) -> f32 {
        let mut worst = 0.0f32;
        for (c, p) in self.skeleton.parents.iter().enumerate() {
            let Some(p) = *p else { continue };
            if self.moves_translation(c) {
                continue;
            }
            let rest = (self.rest_world[c] - self.rest_world[p]).length();
            if rest > 1e-4 {
                worst = worst.max(((world[c] - world[p]).length() - rest).abs() / rest * 100.0);
            }
        }
        worst
    }
}

/// Maps a subject's quadruped sites (layout order: withers, head, four feet, then optional pelvis and tail)
/// onto a rig of other proportions: heights and offsets scale by the withers-height ratio, the root motion
/// too (so strides match the longer or shorter legs); the rear feet are placed relative to the rear of the
/// body, whose distance behind the withers is each body's own length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SiteMapping {
    /// Rig withers height / subject withers height.
    pub scale: f64,
    /// The subject's body length (mid front feet to mid rear feet, median), metres.
    pub subject_length: f64,
    /// The rig's body length, metres.
    pub rig_length: f64,
    /// Index of the pelvis site, when the layout has one.
    pub pelvis_site: Option<usize>,
    /// Index of the tail site, when the layout has one.
    pub tail_site: Option<usize>,
}

impl SiteMapping {
    /// Measures the subject from its site frames (median withers height above the feet and body length).
    pub fn new(
        rig: &QuadrupedRetargeter,
        frames: &[Vec<DVec3>],
        pelvis_site: Option<usize>,
        tail_site: Option<usize>,
    ) -> Self {
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(1.0)
        };
        let h = median(
            frames
                .iter()
                .map(|s| s[0].y - (s[2].y + s[3].y + s[4].y + s[5].y) / 4.0)
                .collect(),
        )
        .max(0.01);
        let len = median(
            frames
                .iter()
                .map(|s| {
                    let d = 0.5 * (s[2] + s[3]) - 0.5 * (s[4] + s[5]);
                    DVec3::new(d.x, 0.0, d.z).length()
                })
                .collect(),
        );
        Self {
            scale: f64::from(rig.withers_height) / h,
            subject_length: len,
            rig_length: f64::from(rig.body_length),
            pelvis_site,
            tail_site,
        }
    }

    /// The rig targets of one frame of sites.
    pub fn targets(&self, s: &[DVec3]) -> QuadrupedTargets {
        let bf = crate::animal::BodyFrame::from_sites(s);
        let k = self.scale;
        let w = s[0] * k;
        let fwd = bf.forward;
        let front_anchor = DVec3::new(s[0].x, 0.0, s[0].z);
        let rear_subject = front_anchor - fwd * self.subject_length;
        let rear_rig = DVec3::new(w.x, 0.0, w.z) - fwd * self.rig_length;
        let front_rig = DVec3::new(w.x, 0.0, w.z);
        let place = |p: DVec3, from: DVec3, to: DVec3| (to + (p - from) * k).as_vec3();
        let feet = [
            place(s[2], front_anchor, front_rig),
            place(s[3], front_anchor, front_rig),
            place(s[4], rear_subject, rear_rig),
            place(s[5], rear_subject, rear_rig),
        ];
        QuadrupedTargets {
            withers: w.as_vec3(),
            head: place(s[1], front_anchor, front_rig),
            feet,
            pelvis: self
                .pelvis_site
                .map(|i| place(s[i], rear_subject, rear_rig)),
            tail: self.tail_site.map(|i| place(s[i], rear_subject, rear_rig)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::generate;

    fn rig(spec: generate::RigSpec) -> QuadrupedRetargeter {
        let sk = RigSkeleton::from_gltf(&spec.to_glb().unwrap(), spec.name).unwrap();
        QuadrupedRetargeter::new(sk).unwrap()
    }

    fn rest_targets(r: &QuadrupedRetargeter) -> QuadrupedTargets {
        let p = r.parts();
        let w = &r.rest_world;
        QuadrupedTargets {
            withers: w[p.withers()],
            head: w[p.head()],
            feet: p.feet().map(|f| w[f]),
            pelvis: None,
            tail: None,
        }
    }

    #[test]
    fn the_rest_pose_is_its_own_solution() {
        for spec in [generate::camel(), generate::donkey()] {
            let r = rig(spec);
            let pose = r.solve(&rest_targets(&r));
            for (k, (a, b)) in pose.world.iter().zip(&r.rest_world).enumerate() {
                assert!(
                    (*a - *b).length() < 2e-3,
                    "joint {} moved {}",
                    r.skeleton.names[k],
                    (*a - *b).length()
                );
            }
        }
    }

    #[test]
    fn feet_and_head_land_on_moved_targets_and_bones_keep_their_length() {
        let r = rig(generate::camel());
        let mut t = rest_targets(&r);
        // Step the front left foot forward and up, the rear right back; turn and lower the head.
        t.feet[0] += Vec3::new(0.0, 0.25, 0.35);
        t.feet[3] += Vec3::new(0.0, 0.0, -0.3);
        t.head += Vec3::new(0.2, -0.3, 0.0);
        t.withers += Vec3::new(0.0, -0.05, 0.1);
        let pose = r.solve(&t);
        for (k, f) in r.parts().feet().iter().enumerate() {
            let e = (pose.world[*f] - t.feet[k]).length();
            assert!(e < 0.01, "foot {k} misses by {e}");
        }
        assert!((pose.world[r.parts().head()] - t.head).length() < 0.01);
        assert!(r.bone_length_change_pct(&pose.world) < 0.1);
        // The rig's legs are nearly straight at rest: a step back needs the body a little lower.
        assert!(pose.root_shift < 0.1, "{}", pose.root_shift);
    }

    #[test]
    fn a_foot_out_of_reach_moves_the_body_instead_of_missing() {
        let r = rig(generate::donkey());
        let mut t = rest_targets(&r);
        for f in &mut t.feet {
            f.y -= 0.15; // the ground dropped 15 cm under all four feet
        }
        let pose = r.solve(&t);
        assert!(pose.root_shift > 0.1, "{}", pose.root_shift);
        for (k, f) in r.parts().feet().iter().enumerate() {
            let e = (pose.world[*f] - t.feet[k]).length();
            assert!(e < 0.01, "foot {k} misses by {e}");
        }
    }
}
