//! Inverse kinematics on joint positions (glam, f32): FABRIK, CCD and the analytic two-bone solver.
//!
//! A [`Chain`] is a serial chain of joint positions with fixed bone lengths. Solvers move the joints so the
//! tip reaches a target while the root stays put and every bone keeps its length. Per-joint
//! [`JointLimit`]s (a hinge with an angle range, or a swing cone) are applied inside every pass, so a solve
//! never returns a pose that violates them. Every solver is deterministic and starts from the chain's
//! current pose (warm start); [`Budget`] bounds iterations and sets the tolerance.
//!
//! [`tree`] runs FABRIK on a joint tree with several end-effectors (sub-bases meet at the centroid of what
//! their branches propose); [`fabrik::solve_with_pole`] turns bend planes towards a pole. Limits: hinges,
//! circular and elliptical swing cones (on directions, inside every pass), and twist ranges
//! ([`clamp_twist`], on rotations: positions carry no twist, so it applies where bone rotations are made,
//! as in [`crate::rig::retarget`]).

pub mod ccd;
pub mod fabrik;
pub mod tree;
pub mod two_bone;

use glam::{Quat, Vec3};

/// Iteration and tolerance budget of one solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Most iterations (one backward + forward pass for FABRIK, one sweep for CCD).
    pub max_iterations: usize,
    /// Stop when the tip is this close to the target, metres.
    pub tolerance: f32,
}

impl Default for Budget {
    fn default() -> Self {
        Self {
            max_iterations: 32,
            tolerance: 1e-4,
        }
    }
}

/// What a solve did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveReport {
    /// Iterations used.
    pub iterations: usize,
    /// Final tip-to-target distance, metres.
    pub error: f32,
    /// True when the target was within the chain's reach (and limits allowed it).
    pub reached: bool,
}

/// A limit on the bend at a joint: the angle between the incoming bone (parent → joint) and the outgoing bone
/// (joint → child).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum JointLimit {
    /// No limit.
    Free,
    /// A hinge: the outgoing bone stays in the plane normal to `axis` (in world space), bent by an angle in
    /// `[min, max]` radians about `axis` from the incoming bone's direction.
    Hinge {
        /// Hinge axis, world space (normalised internally).
        axis: Vec3,
        /// Smallest bend angle, radians.
        min: f32,
        /// Largest bend angle, radians.
        max: f32,
    },
    /// A swing cone: the outgoing bone deviates from the incoming bone's direction by at most `max` radians.
    Cone {
        /// Half-angle of the cone, radians.
        max: f32,
    },
    /// An elliptical swing cone (a shoulder or a hip swings further forward than sideways): the deviation
    /// from the incoming direction, split into its angle towards `reference` (projected perpendicular to the
    /// incoming bone) and the angle across it, must lie inside the ellipse with half-axes `max_along`,
    /// `max_across`.
    EllipticalCone {
        /// World direction the `max_along` half-axis points to (normalised internally).
        reference: Vec3,
        /// Half-angle towards `reference`, radians.
        max_along: f32,
        /// Half-angle across it, radians.
        max_across: f32,
    },
}

/// The deviation of `dir` from `incoming` as angles along and across `reference` (an azimuthal
/// equidistant projection: the total is the angle between the two directions).
fn ellipse_coords(incoming: Vec3, reference: Vec3, dir: Vec3) -> Option<(Vec3, Vec3, f32, f32)> {
    let a = (reference - incoming * reference.dot(incoming)).try_normalize()?;
    let b = incoming.cross(a);
    let total = incoming.angle_between(dir);
    let (x, y) = (dir.dot(a), dir.dot(b));
    let r = (x * x + y * y).sqrt();
    if r < 1e-9 {
        return Some((a, b, 0.0, 0.0));
    }
    Some((a, b, total * x / r, total * y / r))
}

impl JointLimit {
    /// The allowed outgoing direction closest to `dir`, given the incoming direction `incoming` (both unit).
    pub fn constrain(&self, incoming: Vec3, dir: Vec3) -> Vec3 {
        match *self {
            JointLimit::Free => dir,
            JointLimit::Cone { max } => {
                let angle = incoming.angle_between(dir);
                if angle <= max {
                    return dir;
                }
                let axis = incoming.cross(dir);
                let axis = if axis.length_squared() < 1e-12 {
                    incoming.any_orthonormal_vector()
                } else {
                    axis.normalize()
                };
                Quat::from_axis_angle(axis, max) * incoming
            }
            JointLimit::EllipticalCone {
                reference,
                max_along,
                max_across,
            } => {
                let Some((a, b, u, v)) = ellipse_coords(incoming, reference, dir) else {
                    return JointLimit::Cone {
                        max: max_along.min(max_across),
                    }
                    .constrain(incoming, dir);
                };
                let k = (u / max_along).powi(2) + (v / max_across).powi(2);
                if k <= 1.0 {
                    return dir;
                }
                // Radially onto the ellipse (in angle space), then back to a direction.
                let (u, v) = (u / k.sqrt(), v / k.sqrt());
                let angle = (u * u + v * v).sqrt();
                // Rotating `incoming` by `angle` about `incoming × (a u + b v)` points it at (u, v).
                let towards = (a * u + b * v).normalize_or(a);
                let axis = incoming
                    .cross(towards)
                    .normalize_or(incoming.any_orthonormal_vector());
                Quat::from_axis_angle(axis, angle) * incoming
            }
            JointLimit::Hinge { axis, min, max } => {
                let axis = axis.normalize();
                let inc = (incoming - axis * incoming.dot(axis)).normalize_or_zero();
                if inc == Vec3::ZERO {
                    return dir;
                }
                let d = dir - axis * dir.dot(axis);
                let d = if d.length_squared() < 1e-12 {
                    inc
                } else {
                    d.normalize()
                };
                let angle = inc.cross(d).dot(axis).atan2(inc.dot(d)).clamp(min, max);
                Quat::from_axis_angle(axis, angle) * inc
            }
        }
    }

    /// The allowed incoming direction closest to `incoming`, given the outgoing direction `out` (both unit):
    /// the same limit seen from the child's side, for passes that walk from the tip to the root.
    pub fn constrain_incoming(&self, out: Vec3, incoming: Vec3) -> Vec3 {
        match *self {
            JointLimit::Free => incoming,
            JointLimit::Cone { max } => {
                // Symmetric: the angle between the two bones is what is limited.
                JointLimit::Cone { max }.constrain(out, incoming)
            }
            // Seen from the child, the ellipse is the same about the reversed bone: solve for the
            // incoming direction by constraining the outgoing one against it and mirroring.
            JointLimit::EllipticalCone { .. } => {
                let allowed = self.constrain(incoming, out);
                // The incoming bone turned by the rotation that took `out` to `allowed`, inverted.
                let q = Quat::from_rotation_arc(out, allowed);
                (q.inverse() * incoming).normalize_or(incoming)
            }
            JointLimit::Hinge { axis, min, max } => {
                let axis = axis.normalize();
                let o = (out - axis * out.dot(axis)).normalize_or_zero();
                if o == Vec3::ZERO {
                    return incoming;
                }
                let c = incoming - axis * incoming.dot(axis);
                let c = if c.length_squared() < 1e-12 {
                    o
                } else {
                    c.normalize()
                };
                // The bend is the angle from the incoming bone to the outgoing one about `axis`.
                let bend = c.cross(o).dot(axis).atan2(c.dot(o)).clamp(min, max);
                Quat::from_axis_angle(axis, -bend) * o
            }
        }
    }

    /// True when the bend from `incoming` to `dir` satisfies the limit (within `eps` radians).
    pub fn allows(&self, incoming: Vec3, dir: Vec3, eps: f32) -> bool {
        match *self {
            JointLimit::Free => true,
            JointLimit::Cone { max } => incoming.angle_between(dir) <= max + eps,
            JointLimit::EllipticalCone {
                reference,
                max_along,
                max_across,
            } => match ellipse_coords(incoming, reference, dir) {
                None => incoming.angle_between(dir) <= max_along.min(max_across) + eps,
                Some((_, _, u, v)) => {
                    (u / (max_along + eps)).powi(2) + (v / (max_across + eps)).powi(2) <= 1.0 + 1e-4
                }
            },
            JointLimit::Hinge { axis, min, max } => {
                let axis = axis.normalize();
                let inc = (incoming - axis * incoming.dot(axis)).normalize_or_zero();
                if dir.dot(axis).abs() > eps.sin().max(1e-3) {
                    return false;
                }
                let a = inc.cross(dir).dot(axis).atan2(inc.dot(dir));
                a >= min - eps && a <= max + eps
            }
        }
    }
}

/// Limits the twist of `rotation` about `axis` (both in the same frame; `axis` the bone's direction) to
/// `[min, max]` radians, keeping its swing: the swing–twist decomposition `rotation = swing × twist`.
pub fn clamp_twist(rotation: Quat, axis: Vec3, min: f32, max: f32) -> Quat {
    let axis = axis.normalize_or(Vec3::Y);
    let r = Vec3::new(rotation.x, rotation.y, rotation.z);
    let p = axis * r.dot(axis);
    let twist = Quat::from_xyzw(p.x, p.y, p.z, rotation.w);
    if twist.length_squared() < 1e-12 {
        return rotation; // a 180° swing: the twist is undefined
    }
    let twist = twist.normalize();
    let swing = rotation * twist.inverse();
    let (t_axis, angle) = twist.to_axis_angle();
    let signed = if t_axis.dot(axis) < 0.0 {
        -angle
    } else {
        angle
    };
    let signed = if signed > std::f32::consts::PI {
        signed - std::f32::consts::TAU
    } else {
        signed
    };
    let clamped = signed.clamp(min, max);
    swing * Quat::from_axis_angle(axis, clamped)
}

/// A serial chain: joint positions root first, fixed bone lengths, a limit per joint.
#[derive(Clone, Debug, PartialEq)]
pub struct Chain {
    /// Joint positions, world space, root first.
    pub joints: Vec<Vec3>,
    /// Bone lengths (`joints.len() - 1`), taken from the initial pose.
    pub lengths: Vec<f32>,
    /// `limits[i]` constrains the bend at joint `i` (`limits[0]`, the root, bends relative to `root_dir`).
    pub limits: Vec<JointLimit>,
    /// The direction the root's incoming bone points in (the parent bone outside the chain), for the root's limit.
    pub root_dir: Vec3,
}

impl Chain {
    /// A chain through `joints` (at least two), all joints free.
    pub fn new(joints: Vec<Vec3>) -> Self {
        assert!(joints.len() >= 2, "a chain needs at least two joints");
        let lengths = joints.windows(2).map(|w| (w[1] - w[0]).length()).collect();
        let n = joints.len();
        let root_dir = (joints[1] - joints[0]).normalize_or(Vec3::Y);
        Self {
            joints,
            lengths,
            limits: vec![JointLimit::Free; n],
            root_dir,
        }
    }

    /// Total length.
    pub fn reach(&self) -> f32 {
        self.lengths.iter().sum()
    }

    /// The tip position.
    pub fn tip(&self) -> Vec3 {
        *self.joints.last().expect("chains have joints")
    }

    /// Incoming direction at joint `i`.
    fn incoming(&self, i: usize) -> Vec3 {
        if i == 0 {
            self.root_dir
        } else {
            (self.joints[i] - self.joints[i - 1]).normalize_or(self.root_dir)
        }
    }

    /// Re-places joints from the root outwards with exact lengths and every limit applied.
    pub fn enforce(&mut self) {
        for i in 0..self.lengths.len() {
            let inc = self.incoming(i);
            let dir = (self.joints[i + 1] - self.joints[i]).normalize_or(inc);
            let dir = self.limits[i].constrain(inc, dir);
            self.joints[i + 1] = self.joints[i] + dir * self.lengths[i];
        }
    }

    /// True when every bone has its length (within `eps`) and every limit holds.
    pub fn is_valid(&self, eps: f32) -> bool {
        (0..self.lengths.len()).all(|i| {
            let d = self.joints[i + 1] - self.joints[i];
            (d.length() - self.lengths[i]).abs() <= eps
                && self.limits[i].allows(self.incoming(i), d.normalize_or_zero(), 1e-3)
        })
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    use super::*;
    use crate::sim::rng::Rng;

    pub fn random_chain(rng: &mut Rng, bones: usize) -> Chain {
        let mut p = vec![Vec3::ZERO];
        let mut dir = Vec3::Y;
        for _ in 0..bones {
            let jitter = Vec3::new(
                rng.range(-0.5, 0.5) as f32,
                rng.range(-0.5, 0.5) as f32,
                rng.range(-0.5, 0.5) as f32,
            );
            dir = (dir + jitter).normalize();
            let len = rng.range(0.1, 0.5) as f32;
            p.push(*p.last().unwrap() + dir * len);
        }
        Chain::new(p)
    }

    /// A target the chain can reach: within `frac` of its reach and outside the hole around the root that a
    /// bone longer than all the others together leaves.
    pub fn reachable_target(rng: &mut Rng, c: &Chain, frac: f32) -> Vec3 {
        let max_len = c.lengths.iter().copied().fold(0.0, f32::max);
        let min_reach = (2.0 * max_len - c.reach()).max(0.0);
        loop {
            let t = random_target(rng, frac * c.reach());
            if t.length() > min_reach + 0.05 {
                return t;
            }
        }
    }

    pub fn random_target(rng: &mut Rng, radius: f32) -> Vec3 {
        loop {
            let v = Vec3::new(
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
                rng.range(-1.0, 1.0) as f32,
            );
            if v.length() <= 1.0 && v.length() > 0.05 {
                return v * radius;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elliptical_cones_hold_every_direction_inside_and_leave_inside_ones_alone() {
        let e = JointLimit::EllipticalCone {
            reference: Vec3::Z,
            max_along: 1.0,
            max_across: 0.3,
        };
        let mut rng = crate::sim::rng::Rng::new(3);
        for _ in 0..500 {
            let d = Vec3::new(
                rng.uniform() as f32 - 0.5,
                rng.uniform() as f32 - 0.5,
                rng.uniform() as f32 - 0.5,
            )
            .normalize_or(Vec3::X);
            let c = e.constrain(Vec3::Y, d);
            assert!(e.allows(Vec3::Y, c, 1e-3), "{d} -> {c}");
            if e.allows(Vec3::Y, d, 0.0) {
                assert!((c - d).length() < 1e-5);
            }
        }
        // Forward (along the reference) it reaches 1 rad, sideways only 0.3.
        let fwd = e.constrain(Vec3::Y, Vec3::Z);
        let side = e.constrain(Vec3::Y, Vec3::X);
        assert!((fwd.angle_between(Vec3::Y) - 1.0).abs() < 1e-3);
        assert!((side.angle_between(Vec3::Y) - 0.3).abs() < 1e-3);
    }

    #[test]
    fn twist_is_clamped_and_swing_kept() {
        let axis = Vec3::Y;
        let swing = Quat::from_rotation_x(0.4);
        let q = swing * Quat::from_axis_angle(axis, 1.2);
        let c = clamp_twist(q, axis, -0.5, 0.5);
        // The same swing (where the bone points), the twist cut to 0.5.
        assert!((c * axis - q * axis).length() < 1e-5);
        let t = swing.inverse() * c;
        let (ax, ang) = t.to_axis_angle();
        assert!(
            (ang - 0.5).abs() < 1e-4 && ax.dot(axis) > 0.99,
            "{ax} {ang}"
        );
        let inside = swing * Quat::from_axis_angle(axis, 0.2);
        assert!(clamp_twist(inside, axis, -0.5, 0.5).abs_diff_eq(inside, 1e-5));
    }

    #[test]
    fn limits_project_onto_the_allowed_set() {
        let cone = JointLimit::Cone { max: 0.5 };
        let c = cone.constrain(Vec3::Y, Vec3::X);
        assert!((c.angle_between(Vec3::Y) - 0.5).abs() < 1e-5 && cone.allows(Vec3::Y, c, 1e-4));
        assert_eq!(cone.constrain(Vec3::Y, Vec3::Y), Vec3::Y);
        let hinge = JointLimit::Hinge {
            axis: Vec3::X,
            min: 0.0,
            max: 1.0,
        };
        // Bending "backwards" (negative angle) clamps to the straight direction; off-plane components vanish.
        let h = hinge.constrain(Vec3::Y, Vec3::new(0.3, 0.5, -0.5).normalize());
        assert!(hinge.allows(Vec3::Y, h, 1e-4), "{h:?}");
        assert!(h.x.abs() < 1e-6);
        let bent = hinge.constrain(Vec3::Y, Vec3::Z);
        assert!((bent.angle_between(Vec3::Y) - 1.0).abs() < 1e-5);
    }
}
