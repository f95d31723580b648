//! Humanoid retargeting: SMPL-24 joint positions → bone rotations of a humanoid glTF rig.
//!
//! 1. **Bone map** ([`HumanoidMap`]): a VRM file's own humanoid declaration ([`super::vrm`]) where there is
//!    one; otherwise the rig's joint names go through the same automatic matcher as BVH sources
//!    ([`crate::motion::build_map`]: Mixamo with any `mixamorigN:` namespace, Rigify `DEF-`, Unreal
//!    Mannequin, `…L/R`, `Left…/Right…`, and the RobotExpressive names). An explicit map file overrides
//!    both. Only joints that map to exactly
//!    one bone are driven; the rest (fingers, extra spine bones) keep their rest rotation relative to
//!    their parent.
//! 2. **Scale**: the targets are scaled by rig leg length / subject leg length, so the motion keeps its
//!    shape at the rig's size; the root follows the scaled pelvis — lowered where the rig's hips sit
//!    higher above its pelvis than the subject's do, so the legs can reach the feet.
//! 3. **Rotations**: root orientation from the hips and spine; every other driven bone is swung (the
//!    shortest rotation) from its rest direction onto the target direction towards its driven child, which
//!    keeps each bone's rest twist. The spine between the pelvis and the neck turns as one piece.
//! 4. Each driven bone's twist about its own axis is kept within [`Retargeter::twist_limit`] of its rest
//!    twist (100° by default).
//! 5. **Limb IK**: each limb's targets move with its root (shoulders in full; hips horizontally, so feet stay
//!    on the floor), then arms and legs are solved with the analytic two-bone solver (pole: the target
//!    elbow or knee), so hands and feet land on them although the rig's proportions differ.

use super::{LocalTransform, RigSkeleton};
use crate::ik::two_bone;
use crate::motion::bvh::BvhJoint;
use crate::motion::map::{REQUIRED_JOINTS, single_joint};
use crate::motion::{MapFile, build_map};
use crate::skeleton::smpl;
use glam::{DVec3, Quat, Vec3};

/// Which rig joint carries each SMPL joint (where exactly one does).
#[derive(Clone, Debug, PartialEq)]
pub struct HumanoidMap {
    /// Rig joint index per SMPL joint.
    pub bone: [Option<usize>; 24],
    /// The naming family the matcher recognised.
    pub family: String,
    /// Per SMPL joint, how far its bone is rolled about its own axis after retargeting, radians (a map
    /// file's `[twist]`, in degrees there).
    pub twist: [f32; 24],
}

/// Limbs: (root, middle, end) SMPL joints.
const LIMBS: [[usize; 3]; 4] = [
    [smpl::L_SHOULDER, smpl::L_ELBOW, smpl::L_WRIST],
    [smpl::R_SHOULDER, smpl::R_ELBOW, smpl::R_WRIST],
    [smpl::L_HIP, smpl::L_KNEE, smpl::L_ANKLE],
    [smpl::R_HIP, smpl::R_KNEE, smpl::R_ANKLE],
];

impl HumanoidMap {
    /// This map as an explicit bone map file over `sk`'s joint names (SMPL joint → rig bone): the map the
    /// matcher found, written out so that it can be checked, edited and given again
    /// ([`HumanoidMap::for_rig`]'s `file`) next time.
    pub fn to_map_file(&self, sk: &RigSkeleton) -> MapFile {
        let joints = self
            .bone
            .iter()
            .enumerate()
            .filter_map(|(j, b)| {
                let name = sk.names.get((*b)?)?;
                Some((
                    crate::skeleton::SMPL24_NAMES[j].to_string(),
                    crate::motion::map::MapEntry::Joint(name.clone()),
                ))
            })
            .collect();
        let twist = self
            .twist
            .iter()
            .enumerate()
            .filter(|(_, t)| **t != 0.0)
            .map(|(j, t)| {
                // To a hundredth of a degree: what a person would type.
                let deg = (f64::from(*t).to_degrees() * 100.0).round() / 100.0;
                (crate::skeleton::SMPL24_NAMES[j].to_string(), deg)
            })
            .collect();
        MapFile {
            joints,
            twist,
            ..MapFile::default()
        }
    }

    /// Maps a rig: through the humanoid a VRM file declares ([`RigSkeleton::vrm`]) unless `file` is
    /// given, else automatically by name, with `file` for names that are not recognised.
    pub fn for_rig(
        sk: &RigSkeleton,
        file: Option<&MapFile>,
        source: &str,
    ) -> Result<Self, crate::rig::RigMapError> {
        let mut map = match (&sk.vrm, file) {
            (Some(vrm), None) => Self::from_vrm(sk, vrm, source),
            _ => Self::by_names(sk, file, source),
        }?;
        for (name, deg) in file.map(|f| &f.twist).into_iter().flatten() {
            let j = crate::skeleton::SMPL24_NAMES
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| {
                    format!("{source}: [twist] names `{name}`, which is no SMPL joint")
                })?;
            if !(deg.is_finite() && deg.abs() <= 360.0) {
                return Err(format!(
                    "{source}: [twist] {name} = {deg} must be within ±360 degrees"
                )
                .into());
            }
            map.twist[j] = deg.to_radians() as f32;
        }
        Ok(map)
    }

    /// The map a VRM file declares: each VRM bone's node is a joint of the skin.
    fn from_vrm(
        sk: &RigSkeleton,
        vrm: &super::vrm::VrmHumanoid,
        source: &str,
    ) -> Result<Self, String> {
        let mut bone = [None; 24];
        for (name, node) in &vrm.bones {
            if let Some(j) = super::vrm::smpl_joint(name)
                && let Some(k) = sk.nodes.iter().position(|n| n == node)
            {
                bone[j] = Some(k);
            }
        }
        Self::checked(
            bone,
            match vrm.version {
                super::vrm::VrmVersion::V0 => "vrm-0.x",
                super::vrm::VrmVersion::V1 => "vrm-1.0",
            }
            .to_string(),
            source,
            "its VRM humanoid declares none that is a joint of the skin",
        )
    }

    /// Every required SMPL joint has a bone, or an error names those that have none.
    fn checked(
        bone: [Option<usize>; 24],
        family: String,
        source: &str,
        remedy: &str,
    ) -> Result<Self, String> {
        let missing: Vec<&str> = REQUIRED_JOINTS
            .iter()
            .filter(|&&j| bone[j].is_none())
            .map(|&j| crate::skeleton::SMPL24_NAMES[j])
            .collect();
        if !missing.is_empty() {
            return Err(format!(
                "{source}: no rig bone for {} ({remedy})",
                missing.join(", ")
            ));
        }
        Ok(Self {
            bone,
            family,
            twist: [0.0; 24],
        })
    }

    /// Maps a rig by its joint names, with `file` where names are not recognised.
    fn by_names(sk: &RigSkeleton, file: Option<&MapFile>, source: &str) -> Result<Self, String> {
        // The matcher wants parents before children (BVH order); glTF skins need not be.
        let order = sk.parents_first();
        let mut pos_in_order = vec![0; sk.len()];
        for (i, &k) in order.iter().enumerate() {
            pos_in_order[k] = i;
        }
        let rest = sk.rest_positions();
        let joints: Vec<BvhJoint> = order
            .iter()
            .map(|&k| BvhJoint {
                name: sk.names[k].clone(),
                parent: sk.parents[k].map(|p| pos_in_order[p]),
                offset: (rest[k] - sk.parents[k].map_or(Vec3::ZERO, |p| rest[p])).as_dvec3(),
                channels: Vec::new(),
                first_channel: 0,
                end_site: false,
            })
            .collect();
        // Leaf joints get an End Site (as in BVH) a few centimetres forward, which gives the matcher its
        // toe for feet without a toe bone; End Sites are never driven.
        let mut joints = joints;
        let real = joints.len();
        for i in 0..real {
            if !joints.iter().any(|j| j.parent == Some(i)) {
                joints.push(BvhJoint {
                    name: format!("{}.end", joints[i].name),
                    parent: Some(i),
                    offset: DVec3::new(0.0, -0.02, 0.08),
                    channels: Vec::new(),
                    first_channel: 0,
                    end_site: true,
                });
            }
        }
        let map = build_map(&joints, file, source).map_err(|e| e.to_string())?;
        let mut bone = [None; 24];
        for (j, c) in map.joints.iter().enumerate() {
            bone[j] = single_joint(c).and_then(|i| order.get(i).copied());
        }
        Self::checked(bone, map.family, source, "give them in a map file")
    }
}

/// A retargeter for one rig.
#[derive(Clone, Debug)]
pub struct Retargeter {
    skeleton: RigSkeleton,
    map: HumanoidMap,
    order: Vec<usize>,
    rest_world: Vec<Vec3>,
    /// Rig leg length (hip → knee → ankle, mean of both legs) at rest.
    rig_leg: f32,
    /// Largest twist of a driven bone about its own axis relative to its rest rotation, radians.
    pub twist_limit: f32,
    /// The joint that carries root motion and orientation: the lowest common ancestor of the pelvis and
    /// both hips (the pelvis itself in most rigs; RobotExpressive hangs pelvis and legs off `Body`).
    root_bone: usize,
}

/// One retargeted frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RetargetedPose {
    /// Local transforms of every rig joint (rest translation and scale kept; the root also translates).
    pub local: Vec<LocalTransform>,
    /// World positions of the rig joints.
    pub world: Vec<Vec3>,
    /// The targets the rig's joints were driven to (world): the scaled joints, with each limb's
    /// targets moved with the rig's limb root.
    pub targets: [Vec3; 24],
    /// The scaled joints before that move (world), to see how much the rig's proportions changed the motion.
    pub scaled: [Vec3; 24],
}

impl Retargeter {
    /// A retargeter for a skeleton and its map.
    pub fn new(skeleton: RigSkeleton, map: HumanoidMap) -> Self {
        let order = skeleton.parents_first();
        let rest_world = skeleton.rest_positions();
        let b = |j: usize| map.bone[j].expect("required bones are mapped");
        let leg = |h, k, a| {
            (rest_world[b(k)] - rest_world[b(h)]).length()
                + (rest_world[b(a)] - rest_world[b(k)]).length()
        };
        let rig_leg = 0.5
            * (leg(smpl::L_HIP, smpl::L_KNEE, smpl::L_ANKLE)
                + leg(smpl::R_HIP, smpl::R_KNEE, smpl::R_ANKLE));
        let chain = |k: usize| {
            let mut v = vec![k];
            let mut j = k;
            while let Some(p) = skeleton.parents[j] {
                v.push(p);
                j = p;
            }
            v
        };
        let (pelvis, lh, rh) = (
            b(smpl::PELVIS),
            chain(b(smpl::L_HIP)),
            chain(b(smpl::R_HIP)),
        );
        let root_bone = chain(pelvis)
            .into_iter()
            .find(|a| lh.contains(a) && rh.contains(a))
            .unwrap_or(pelvis);
        Self {
            skeleton,
            map,
            order,
            rest_world,
            rig_leg,
            twist_limit: 100f32.to_radians(),
            root_bone,
        }
    }

    /// Clamps the twist of joint `k`'s local rotation about its bone axis (towards `child`, a direct
    /// child), relative to its rest rotation.
    fn limit_twist(&self, k: usize, child: usize, rotation: Quat) -> Quat {
        let sk = &self.skeleton;
        if sk.parents[child] != Some(k) {
            return rotation;
        }
        let rest = sk.rest[k].rotation;
        let rel = rest.inverse() * rotation;
        let axis = sk.rest[child].translation;
        if axis.length_squared() < 1e-12 {
            return rotation;
        }
        (rest * crate::ik::clamp_twist(rel, axis, -self.twist_limit, self.twist_limit)).normalize()
    }

    /// The rig's skeleton.
    pub fn skeleton(&self) -> &RigSkeleton {
        &self.skeleton
    }

    /// The bone map.
    pub fn map(&self) -> &HumanoidMap {
        &self.map
    }

    /// The scale from a subject's SMPL joints to this rig (leg length ratio).
    pub fn scale_for(&self, joints: &[DVec3]) -> f32 {
        let j = |k: usize| joints[k].as_vec3();
        let leg = |h, k, a| (j(k) - j(h)).length() + (j(a) - j(k)).length();
        let subject = 0.5
            * (leg(smpl::L_HIP, smpl::L_KNEE, smpl::L_ANKLE)
                + leg(smpl::R_HIP, smpl::R_KNEE, smpl::R_ANKLE));
        if subject > 1e-3 {
            self.rig_leg / subject
        } else {
            1.0
        }
    }

    /// Retargets one frame of SMPL joints (world, metres) with a fixed `scale` (see [`Self::scale_for`]).
    pub fn retarget(&self, joints: &[DVec3], scale: f32) -> RetargetedPose {
        let sk = &self.skeleton;
        let n = sk.len();
        let bone = |j: usize| self.map.bone[j];
        // Scaled targets: about the pelvis, then placed so the pelvis is the scaled pelvis (root motion).
        let pelvis = joints[smpl::PELVIS].as_vec3();
        let mut targets = [Vec3::ZERO; 24];
        for (k, t) in targets.iter_mut().enumerate() {
            *t = pelvis * scale + (joints[k].as_vec3() - pelvis) * scale;
        }
        let scaled = targets;
        let mut world_m = vec![glam::Mat4::IDENTITY; n];
        let mut local = sk.rest.clone();
        let rest_rot_world = {
            let w = sk.world(&sk.rest);
            w.iter()
                .map(|m| m.to_scale_rotation_translation().1)
                .collect::<Vec<_>>()
        };
        // Driven child of each driven bone, by SMPL topology (the spine goes pelvis → neck → head).
        let neck_or_head = bone(smpl::NECK).unwrap_or(bone(smpl::HEAD).expect("head is required"));
        let mut aim: Vec<Option<(usize, Vec3)>> = vec![None; n];
        let mut set_aim = |from: Option<usize>, to_bone: Option<usize>, to_target: Vec3| {
            if let (Some(f), Some(t)) = (from, to_bone)
                && f != t
            {
                aim[f] = Some((t, to_target));
            }
        };
        // The spine's first bone above the pelvis aims at the neck; the neck at the head.
        let spine_first = self.first_child_towards(self.root_bone, neck_or_head);
        set_aim(
            spine_first,
            Some(neck_or_head),
            targets[if bone(smpl::NECK).is_some() {
                smpl::NECK
            } else {
                smpl::HEAD
            }],
        );
        set_aim(bone(smpl::NECK), bone(smpl::HEAD), targets[smpl::HEAD]);
        for [a, b, c] in LIMBS {
            set_aim(bone(a), bone(b), targets[b]);
            set_aim(bone(b), bone(c), targets[c]);
        }
        for (side_collar, side_shoulder) in [
            (smpl::L_COLLAR, smpl::L_SHOULDER),
            (smpl::R_COLLAR, smpl::R_SHOULDER),
        ] {
            set_aim(
                bone(side_collar),
                bone(side_shoulder),
                targets[side_shoulder],
            );
        }
        for (ankle, foot) in [(smpl::L_ANKLE, smpl::L_FOOT), (smpl::R_ANKLE, smpl::R_FOOT)] {
            set_aim(bone(ankle), bone(foot), targets[foot]);
        }
        let root_bone = self.root_bone;
        let pelvis_bone = bone(smpl::PELVIS).unwrap();
        let root_rot = self.root_rotation(&targets);
        // Forward kinematics with matrices (rigs often scale their armature), rotations set from the
        // desired world rotation through the parent's (uniform scales assumed, as in every glTF rig here).
        // Two passes: if the rig's hips sit higher above the pelvis than the subject's (scaled) do, the
        // legs could not reach the feet; the second pass lowers the whole rig by that difference.
        let mut pelvis_goal = targets[smpl::PELVIS];
        for pass in 0..2 {
            local = sk.rest.clone();
            for &k in &self.order {
                let parent_m = sk.parents[k].map_or(glam::Mat4::IDENTITY, |p| world_m[p]);
                let parent_rot = parent_m.to_scale_rotation_translation().1;
                let mut l = local[k];
                if k == root_bone {
                    // Orient the root, then place it so the pelvis lands on its target.
                    let world_rot = root_rot * rest_rot_world[k];
                    let pelvis_offset =
                        root_rot * (self.rest_world[pelvis_bone] - self.rest_world[k]);
                    l.translation = parent_m
                        .inverse()
                        .transform_point3(pelvis_goal - pelvis_offset);
                    l.rotation = (parent_rot.inverse() * world_rot).normalize();
                } else if let Some((child, goal)) = aim[k] {
                    let m0 = parent_m * l.matrix();
                    let (pos, rot0) = (m0.w_axis.truncate(), m0.to_scale_rotation_translation().1);
                    // The rest direction to the driven child, carried by the current rotation.
                    let rest_dir = self.rest_world[child] - self.rest_world[k];
                    let cur = rot0 * (rest_rot_world[k].inverse() * rest_dir);
                    let want = goal - pos;
                    if cur.length_squared() > 1e-12 && want.length_squared() > 1e-12 {
                        let desired =
                            Quat::from_rotation_arc(cur.normalize(), want.normalize()) * rot0;
                        l.rotation = self.limit_twist(
                            k,
                            child,
                            (parent_rot.inverse() * desired).normalize(),
                        );
                    }
                }
                local[k] = l;
                world_m[k] = parent_m * l.matrix();
            }
            if pass == 1 {
                break;
            }
            let hip_y = |j: usize| world_m[bone(j).unwrap()].w_axis.y;
            let dy = 0.5
                * ((targets[smpl::L_HIP].y - hip_y(smpl::L_HIP))
                    + (targets[smpl::R_HIP].y - hip_y(smpl::R_HIP)));
            if dy > -1e-4 {
                break;
            }
            pelvis_goal.y += dy;
        }
        // Limb-relative targets: a rig whose shoulders or hips sit elsewhere than the subject's (scaled)
        // ones moves each limb's targets with its root — in full for arms, horizontally for legs so the
        // feet stay on the floor. For human proportions the shift is a few millimetres.
        for (limb, [a, b, c]) in LIMBS.iter().enumerate() {
            let leg = limb >= 2;
            let root_world = world_m[bone(*a).unwrap()].w_axis.truncate();
            let mut shift = root_world - targets[*a];
            if leg {
                shift.y = 0.0;
            }
            let extra = if leg {
                [smpl::L_FOOT, smpl::R_FOOT][limb - 2]
            } else {
                [smpl::L_HAND, smpl::R_HAND][limb]
            };
            for j in [*a, *b, *c, extra] {
                targets[j] += shift;
            }
        }
        // Limb IK: land the hands and feet on their targets, the bend towards the target elbow/knee.
        for [a, b, c] in LIMBS {
            let (ra, rb, rc) = (bone(a).unwrap(), bone(b).unwrap(), bone(c).unwrap());
            let world = self.world_positions(&local);
            let (l1, l2) = (
                (self.rest_world[rb] - self.rest_world[ra]).length(),
                (self.rest_world[rc] - self.rest_world[rb]).length(),
            );
            let limb = two_bone::solve(world[ra], l1, l2, targets[c], targets[b], 0.0);
            for (bone_k, child_k, goal) in [(ra, rb, limb.mid), (rb, rc, limb.tip)] {
                let rots = self.world_rotations(&local);
                let origin = self.world_positions(&local)[bone_k];
                // The bone's rest direction to its limb child, carried by its current rotation (the child
                // need not hang below it: some rigs parent the feet to the root).
                let rest_dir = self.rest_world[child_k] - self.rest_world[bone_k];
                let cur = rots[bone_k] * (rest_rot_world[bone_k].inverse() * rest_dir);
                let want = goal - origin;
                if cur.length_squared() < 1e-12 || want.length_squared() < 1e-12 {
                    continue;
                }
                let new_world = (Quat::from_rotation_arc(cur.normalize(), want.normalize())
                    * rots[bone_k])
                    .normalize();
                let parent_rot = sk.parents[bone_k].map_or(Quat::IDENTITY, |p| rots[p]);
                local[bone_k].rotation = self.limit_twist(
                    bone_k,
                    child_k,
                    (parent_rot.inverse() * new_world).normalize(),
                );
            }
            if !self.is_descendant(rc, rb) {
                // An end bone outside the limb's hierarchy (an IK-style foot): place it on the limb's tip.
                let m = sk.parents[rc].map(|p| sk.world(&local)[p]);
                local[rc].translation = match m {
                    Some(m) => m.inverse().transform_point3(limb.tip),
                    None => limb.tip,
                };
            }
        }
        // The map's twist corrections: each bone rolled about its own axis (towards the joint it aims at,
        // or its first child), which moves no joint.
        for (j, &angle) in self.map.twist.iter().enumerate() {
            let Some(k) = bone(j).filter(|_| angle != 0.0) else {
                continue;
            };
            let child = aim[k]
                .map(|(c, _)| c)
                .or_else(|| (0..n).find(|&c| sk.parents[c] == Some(k)));
            let Some(child) = child else { continue };
            let axis = rest_rot_world[k].inverse() * (self.rest_world[child] - self.rest_world[k]);
            if axis.length_squared() > 1e-12 {
                local[k].rotation = (local[k].rotation
                    * Quat::from_axis_angle(axis.normalize(), angle))
                .normalize();
            }
        }
        let world = self.world_positions(&local);
        RetargetedPose {
            local,
            world,
            targets,
            scaled,
        }
    }

    /// The rig's root orientation: the rest frame (lateral from hip to hip, up along the spine) turned
    /// onto the target's.
    fn root_rotation(&self, targets: &[Vec3; 24]) -> Quat {
        let b = |j: usize| self.map.bone[j].expect("required bones are mapped");
        let top = self.map.bone[smpl::NECK].unwrap_or(b(smpl::HEAD));
        let frame = |lateral: Vec3, up: Vec3| {
            let x = lateral.normalize_or(Vec3::X);
            let z = x.cross(up).normalize_or(Vec3::Z);
            let y = z.cross(x);
            glam::Mat3::from_cols(x, y, z)
        };
        let rest = frame(
            self.rest_world[b(smpl::L_HIP)] - self.rest_world[b(smpl::R_HIP)],
            self.rest_world[top] - self.rest_world[b(smpl::PELVIS)],
        );
        let neck_target = if self.map.bone[smpl::NECK].is_some() {
            targets[smpl::NECK]
        } else {
            targets[smpl::HEAD]
        };
        let want = frame(
            targets[smpl::L_HIP] - targets[smpl::R_HIP],
            neck_target - targets[smpl::PELVIS],
        );
        Quat::from_mat3(&(want * rest.transpose())).normalize()
    }

    /// The largest relative change of a bone's length (%) in a pose's world positions against the rest
    /// pose, over the bones whose translation the retargeter leaves alone.
    pub fn bone_length_change_pct(&self, world: &[Vec3]) -> f32 {
        let sk = &self.skeleton;
        let mut worst = 0.0f32;
        for k in 0..sk.len() {
            if self.moves_translation(k) {
                continue;
            }
            if let Some(par) = sk.parents[k] {
                let r = (self.rest_world[k] - self.rest_world[par]).length();
                if r > 1e-4 {
                    let d = (world[k] - world[par]).length();
                    worst = worst.max(((d - r) / r).abs() * 100.0);
                }
            }
        }
        worst
    }

    /// True for joints whose translation the retargeter sets (the root, and limb ends that hang outside
    /// their limb, like RobotExpressive's IK-style feet); every other joint keeps its bone length.
    pub fn moves_translation(&self, k: usize) -> bool {
        k == self.root_bone
            || LIMBS.iter().any(|[_, b, c]| {
                let (b, c) = (self.map.bone[*b], self.map.bone[*c]);
                c == Some(k) && b.is_some_and(|b| !self.is_descendant(k, b))
            })
    }

    /// True when `k` lies below `ancestor` in the hierarchy.
    fn is_descendant(&self, k: usize, ancestor: usize) -> bool {
        let mut j = k;
        while let Some(p) = self.skeleton.parents[j] {
            if p == ancestor {
                return true;
            }
            j = p;
        }
        false
    }

    /// The child of `from` on the path down to `to` (or None if `to` is not below `from`).
    fn first_child_towards(&self, from: usize, to: usize) -> Option<usize> {
        let mut k = to;
        while let Some(p) = self.skeleton.parents[k] {
            if p == from {
                return Some(k);
            }
            k = p;
        }
        None
    }

    /// World positions for local transforms.
    pub fn world_positions(&self, local: &[LocalTransform]) -> Vec<Vec3> {
        self.skeleton
            .world(local)
            .iter()
            .map(|m| m.w_axis.truncate())
            .collect()
    }

    fn world_rotations(&self, local: &[LocalTransform]) -> Vec<Quat> {
        self.skeleton
            .world(local)
            .iter()
            .map(|m| m.to_scale_rotation_translation().1)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::demo::demo_bvh;
    use crate::motion::{ClipOptions, clip_from_bvh};
    use crate::rig::generate;

    fn demo() -> crate::motion::Clip {
        clip_from_bvh(&demo_bvh(4.0), "demo", "<demo>", &ClipOptions::default()).unwrap()
    }

    /// Every joint of `b` within 0.1 mm of its place in `a` (a correction that turns bones and moves none).
    fn assert_no_joint_moved(sk: &RigSkeleton, a: &RetargetedPose, b: &RetargetedPose) {
        for k in 0..sk.len() {
            assert!(
                (a.world[k] - b.world[k]).length() < 1e-4,
                "joint {} moved",
                sk.names[k]
            );
        }
    }

    /// What driving a rig with the demo walk gives.
    struct Driven {
        /// Effector error over frames and hands/feet, cm: mean.
        mean: f32,
        /// The largest error of a target within its limb's reach, cm.
        worst_reachable: f32,
        /// Targets beyond reach, and the largest amount by which one misses more than its distance beyond
        /// reach (0 when the limb points straight at it), cm.
        unreachable: (usize, f32),
        /// Largest bone length change, %.
        bone_change: f32,
    }

    impl Driven {
        /// Reachable targets met within 2 cm (and on average), unreachable ones missed by no more than
        /// their distance beyond reach (+1 cm), bones kept to 0.1 %.
        fn assert_on_target(&self) {
            assert!(
                self.mean < 2.0 && self.worst_reachable < 2.0,
                "effector error mean {} cm, reachable max {} cm",
                self.mean,
                self.worst_reachable
            );
            assert!(
                self.unreachable.1 < 1.0,
                "an unreachable target missed by {} cm more than its distance",
                self.unreachable.1
            );
            assert!(
                self.bone_change < 0.1,
                "bone length change {} %",
                self.bone_change
            );
        }
    }

    fn drive(sk: RigSkeleton, name: &str) -> Driven {
        let map = HumanoidMap::for_rig(&sk, None, name).unwrap();
        let rt = Retargeter::new(sk.clone(), map.clone());
        let clip = demo();
        let scale = rt.scale_for(clip.frame(0));
        let mut d = Driven {
            mean: 0.0,
            worst_reachable: 0.0,
            unreachable: (0, 0.0),
            bone_change: 0.0,
        };
        let mut n = 0;
        for f in 0..clip.frame_count() {
            let p = rt.retarget(clip.frame(f), scale);
            for [a, m, c] in LIMBS {
                let (ra, rm, rc) = (
                    map.bone[a].unwrap(),
                    map.bone[m].unwrap(),
                    map.bone[c].unwrap(),
                );
                let e = (p.world[rc] - p.targets[c]).length() * 100.0;
                let reach = (rt.rest_world[rm] - rt.rest_world[ra]).length()
                    + (rt.rest_world[rc] - rt.rest_world[rm]).length();
                let beyond = ((p.targets[c] - p.world[ra]).length() - reach) * 100.0;
                if beyond <= 0.0 {
                    d.worst_reachable = d.worst_reachable.max(e);
                } else {
                    d.unreachable.0 += 1;
                    d.unreachable.1 = d.unreachable.1.max(e - beyond);
                }
                d.mean += e;
                n += 1;
            }
            d.bone_change = d.bone_change.max(rt.bone_length_change_pct(&p.world));
        }
        d.mean /= n as f32;
        d
    }

    #[test]
    fn our_humanoid_maps_and_its_hands_and_feet_land_on_the_targets() {
        let bytes = generate::humanoid().to_glb().unwrap();
        let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
        let d = drive(sk, "humanoid.glb");
        eprintln!(
            "humanoid: effector error mean {:.3} cm, reachable max {:.3} cm, {} unreachable; bone length change {:.4} %",
            d.mean, d.worst_reachable, d.unreachable.0, d.bone_change
        );
        d.assert_on_target();
    }

    #[test]
    fn a_tight_twist_limit_holds_and_leaves_where_the_bones_point() {
        let bytes = generate::humanoid().to_glb().unwrap();
        let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
        let map = HumanoidMap::for_rig(&sk, None, "h").unwrap();
        let free = Retargeter::new(sk.clone(), map.clone());
        let mut tight = Retargeter::new(sk.clone(), map);
        tight.twist_limit = 0.05;
        let clip = demo();
        let s = free.scale_for(clip.frame(0));
        for f in (0..clip.frame_count()).step_by(7) {
            let (a, b) = (
                free.retarget(clip.frame(f), s),
                tight.retarget(clip.frame(f), s),
            );
            assert_no_joint_moved(&sk, &a, &b);
            // The driven limb and neck bones, each about its axis towards its driven child (the root's
            // turn is the subject's heading, never limited).
            for (bone, child) in [
                ("LeftArm", "LeftForeArm"),
                ("LeftForeArm", "LeftHand"),
                ("RightUpLeg", "RightLeg"),
                ("RightLeg", "RightFoot"),
                ("Neck", "Head"),
            ] {
                let (k, c) = (sk.index(bone).unwrap(), sk.index(child).unwrap());
                {
                    let rel = sk.rest[k].rotation.inverse() * b.local[k].rotation;
                    let axis = sk.rest[c].translation.normalize();
                    let again = crate::ik::clamp_twist(rel, axis, -0.05, 0.05);
                    assert!(
                        again.abs_diff_eq(rel, 1e-4) || again.abs_diff_eq(-rel, 1e-4),
                        "{}",
                        sk.names[k]
                    );
                }
            }
        }
    }

    #[test]
    fn a_twist_correction_rolls_its_bone_about_its_axis_and_moves_no_joint() {
        let bytes = generate::humanoid().to_glb().unwrap();
        let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
        let plain = Retargeter::new(sk.clone(), HumanoidMap::for_rig(&sk, None, "h").unwrap());
        let mut file = MapFile::default();
        file.twist.insert("l_elbow".into(), 90.0);
        let map = HumanoidMap::for_rig(&sk, Some(&file), "h").unwrap();
        // Saved with the rest of the map, in degrees.
        assert_eq!(map.to_map_file(&sk).twist.get("l_elbow"), Some(&90.0));
        let rolled = Retargeter::new(sk.clone(), map);
        let clip = demo();
        let s = plain.scale_for(clip.frame(0));
        let (k, c) = (
            sk.index("LeftForeArm").unwrap(),
            sk.index("LeftHand").unwrap(),
        );
        for f in (0..clip.frame_count()).step_by(11) {
            let (a, b) = (
                plain.retarget(clip.frame(f), s),
                rolled.retarget(clip.frame(f), s),
            );
            assert_no_joint_moved(&sk, &a, &b);
            // The forearm turned by 90° about the line to the hand.
            let rel = a.local[k].rotation.inverse() * b.local[k].rotation;
            let (axis, angle) = rel.to_axis_angle();
            let along = sk.rest[c].translation.normalize();
            assert!(
                (angle - std::f32::consts::FRAC_PI_2).abs() < 1e-3,
                "{angle}"
            );
            assert!(axis.dot(along).abs() > 0.999, "{axis} vs {along}");
        }
        let mut bad = MapFile::default();
        bad.twist.insert("l_tentacle".into(), 10.0);
        let e = HumanoidMap::for_rig(&sk, Some(&bad), "h.glb").unwrap_err();
        assert!(
            e.to_string().contains("l_tentacle") && e.to_string().contains("h.glb"),
            "{e}"
        );
        bad.twist.clear();
        bad.twist.insert("l_knee".into(), f64::NAN);
        assert!(HumanoidMap::for_rig(&sk, Some(&bad), "h.glb").is_err());
    }

    #[test]
    fn robot_expressive_maps_and_follows() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/rigs/RobotExpressive.glb"
        );
        let Ok(bytes) = std::fs::read(path) else {
            use crate::test_support::{Need, skip};
            skip(
                Need::SharedData,
                "robot_expressive_maps_and_follows",
                &format!("{path} is absent"),
            );
            return;
        };
        let sk = RigSkeleton::from_gltf(&bytes, "RobotExpressive.glb").unwrap();
        let map = HumanoidMap::for_rig(&sk, None, "RobotExpressive.glb").unwrap();
        let name = |j: usize| sk.names[map.bone[j].unwrap()].as_str();
        assert_eq!(
            [
                name(smpl::PELVIS),
                name(smpl::L_SHOULDER),
                name(smpl::L_ELBOW),
                name(smpl::R_KNEE),
                name(smpl::L_ANKLE),
                name(smpl::HEAD)
            ],
            [
                "Hips",
                "UpperArmL",
                "LowerArmL",
                "LowerLegR",
                "FootL",
                "Head"
            ]
        );
        let d = drive(sk, "RobotExpressive.glb");
        eprintln!(
            "RobotExpressive: effector error mean {:.3} cm, reachable max {:.3} cm, {} unreachable (worst straightening miss {:.3} cm); bone length change {:.4} %",
            d.mean, d.worst_reachable, d.unreachable.0, d.unreachable.1, d.bone_change
        );
        // This rig's legs are short for its high, wide hips: at the end of some strides a foot target lies
        // beyond the straightened leg. Reachable targets are met within 2 cm; unreachable ones miss by no more
        // than their distance beyond reach (the leg points straight at them).
        d.assert_on_target();
    }
}
