//! Bone rotations from joint positions: the one place every streamed output reads them from.
//!
//! A pose's SMPL-24 joints are retargeted onto the project's own T-pose humanoid
//! ([`crate::rig::generate::humanoid`]) with the same [`Retargeter`] — swing onto each bone's target, twist
//! limits, two-bone limb IK — that drives a Bevy [`MocapRig`](crate::rig::retarget) or a `drive` export. That
//! rig's rest rotations are identity and it stands in a T-pose facing +Z, so each bone's world rotation is
//! its rotation away from the T-pose: what VMC receivers apply to a normalised humanoid (VRM) and what
//! VRChat's trackers carry.

use super::StreamError;
use crate::rig::RigSkeleton;
use crate::rig::generate;
use crate::rig::retarget::{HumanoidMap, Retargeter};
use crate::skeleton::{SMPL24_NAMES, smpl};
use crate::solve::Pose;
use glam::{Quat, Vec3};

/// The humanoid bones a streamed pose drives, named as Unity's `HumanBodyBones` (the names VMC sends).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HumanBone {
    /// The pelvis; carries the body's position.
    Hips,
    /// First spine bone above the hips.
    Spine,
    /// Middle of the spine.
    Chest,
    /// Top of the spine, below the neck and the shoulders.
    UpperChest,
    /// Neck.
    Neck,
    /// Head.
    Head,
    /// Left collar bone.
    LeftShoulder,
    /// Left upper arm (shoulder to elbow).
    LeftUpperArm,
    /// Left forearm (elbow to wrist).
    LeftLowerArm,
    /// Left hand.
    LeftHand,
    /// Right collar bone.
    RightShoulder,
    /// Right upper arm.
    RightUpperArm,
    /// Right forearm.
    RightLowerArm,
    /// Right hand.
    RightHand,
    /// Left thigh (hip to knee).
    LeftUpperLeg,
    /// Left shin (knee to ankle).
    LeftLowerLeg,
    /// Left foot.
    LeftFoot,
    /// Left toes.
    LeftToes,
    /// Right thigh.
    RightUpperLeg,
    /// Right shin.
    RightLowerLeg,
    /// Right foot.
    RightFoot,
    /// Right toes.
    RightToes,
}

impl HumanBone {
    /// Every bone, parents before children; a [`HumanoidFrame`]'s arrays are in this order.
    pub const ALL: [HumanBone; 22] = [
        HumanBone::Hips,
        HumanBone::Spine,
        HumanBone::Chest,
        HumanBone::UpperChest,
        HumanBone::Neck,
        HumanBone::Head,
        HumanBone::LeftShoulder,
        HumanBone::LeftUpperArm,
        HumanBone::LeftLowerArm,
        HumanBone::LeftHand,
        HumanBone::RightShoulder,
        HumanBone::RightUpperArm,
        HumanBone::RightLowerArm,
        HumanBone::RightHand,
        HumanBone::LeftUpperLeg,
        HumanBone::LeftLowerLeg,
        HumanBone::LeftFoot,
        HumanBone::LeftToes,
        HumanBone::RightUpperLeg,
        HumanBone::RightLowerLeg,
        HumanBone::RightFoot,
        HumanBone::RightToes,
    ];

    /// Its position in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The `HumanBodyBones` name (`"LeftUpperArm"`).
    pub fn unity_name(self) -> &'static str {
        match self {
            HumanBone::Hips => "Hips",
            HumanBone::Spine => "Spine",
            HumanBone::Chest => "Chest",
            HumanBone::UpperChest => "UpperChest",
            HumanBone::Neck => "Neck",
            HumanBone::Head => "Head",
            HumanBone::LeftShoulder => "LeftShoulder",
            HumanBone::LeftUpperArm => "LeftUpperArm",
            HumanBone::LeftLowerArm => "LeftLowerArm",
            HumanBone::LeftHand => "LeftHand",
            HumanBone::RightShoulder => "RightShoulder",
            HumanBone::RightUpperArm => "RightUpperArm",
            HumanBone::RightLowerArm => "RightLowerArm",
            HumanBone::RightHand => "RightHand",
            HumanBone::LeftUpperLeg => "LeftUpperLeg",
            HumanBone::LeftLowerLeg => "LeftLowerLeg",
            HumanBone::LeftFoot => "LeftFoot",
            HumanBone::LeftToes => "LeftToes",
            HumanBone::RightUpperLeg => "RightUpperLeg",
            HumanBone::RightLowerLeg => "RightLowerLeg",
            HumanBone::RightFoot => "RightFoot",
            HumanBone::RightToes => "RightToes",
        }
    }

    /// The bone it hangs from in Unity's humanoid hierarchy (`None` for the hips).
    pub fn parent(self) -> Option<HumanBone> {
        use HumanBone::*;
        Some(match self {
            Hips => return None,
            Spine | LeftUpperLeg | RightUpperLeg => Hips,
            Chest => Spine,
            UpperChest => Chest,
            Neck | LeftShoulder | RightShoulder => UpperChest,
            Head => Neck,
            LeftUpperArm => LeftShoulder,
            LeftLowerArm => LeftUpperArm,
            LeftHand => LeftLowerArm,
            RightUpperArm => RightShoulder,
            RightLowerArm => RightUpperArm,
            RightHand => RightLowerArm,
            LeftLowerLeg => LeftUpperLeg,
            LeftFoot => LeftLowerLeg,
            LeftToes => LeftFoot,
            RightLowerLeg => RightUpperLeg,
            RightFoot => RightLowerLeg,
            RightToes => RightFoot,
        })
    }

    /// The bone of the reference humanoid ([`generate::humanoid`], Mixamo names) that carries it.
    fn reference_bone(self) -> &'static str {
        use HumanBone::*;
        match self {
            Hips => "Hips",
            Spine => "Spine",
            Chest => "Spine1",
            UpperChest => "Spine2",
            Neck => "Neck",
            Head => "Head",
            LeftShoulder => "LeftShoulder",
            LeftUpperArm => "LeftArm",
            LeftLowerArm => "LeftForeArm",
            LeftHand => "LeftHand",
            RightShoulder => "RightShoulder",
            RightUpperArm => "RightArm",
            RightLowerArm => "RightForeArm",
            RightHand => "RightHand",
            LeftUpperLeg => "LeftUpLeg",
            LeftLowerLeg => "LeftLeg",
            LeftFoot => "LeftFoot",
            LeftToes => "LeftToeBase",
            RightUpperLeg => "RightUpLeg",
            RightLowerLeg => "RightLeg",
            RightFoot => "RightFoot",
            RightToes => "RightToeBase",
        }
    }
}

/// A bone's position and rotation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoneTransform {
    /// Position, metres.
    pub position: Vec3,
    /// Unit rotation.
    pub rotation: Quat,
}

/// One pose as humanoid bones, in the project's world frame (right-handed, Y up, metres); convert with
/// [`super::to_unity_position`] and [`super::to_unity_rotation`] for receivers in Unity's frame.
#[derive(Clone, Debug, PartialEq)]
pub struct HumanoidFrame {
    /// Time of the pose, seconds (the data's clock).
    pub t: f64,
    /// Each bone's world transform ([`HumanBone::ALL`] order): the reference humanoid's joint position (its
    /// size: 1.75 m tall, hips 0.95 m above the floor when standing) and its rotation away from the T-pose.
    pub world: [BoneTransform; 22],
    /// Each bone relative to its [`HumanBone::parent`]: the rotation relative to the parent's, and the
    /// translation from the parent's joint in the parent's rest frame (the hips: their world transform).
    pub local: [BoneTransform; 22],
    /// The pose's own joints, at the subject's size (SMPL-24, world).
    pub joints: [Vec3; 24],
}

impl HumanoidFrame {
    /// The transform of one bone in the world.
    pub fn world(&self, bone: HumanBone) -> BoneTransform {
        self.world[bone.index()]
    }

    /// The transform of one bone relative to its parent.
    pub fn local(&self, bone: HumanBone) -> BoneTransform {
        self.local[bone.index()]
    }
}

/// The project's T-pose humanoid with a retargeter: turns full-body poses into [`HumanoidFrame`]s.
///
/// The scale from the subject to the humanoid is taken from the first pose (leg length ratio) and kept, as
/// a Bevy rig does, so a stream does not breathe with the noise of each pose's legs.
#[derive(Clone, Debug)]
pub struct ReferenceHumanoid {
    retargeter: Retargeter,
    /// Reference rig joint of each [`HumanBone`].
    joint: [usize; 22],
    /// Each bone's rest world rotation (identity for the generated rig; kept general).
    rest_rotation: [Quat; 22],
    /// Each bone's rest offset from its parent bone, in the parent's rest frame.
    rest_offset: [Vec3; 22],
    scale: Option<f32>,
}

impl Default for ReferenceHumanoid {
    fn default() -> Self {
        Self::new()
    }
}

impl ReferenceHumanoid {
    /// The reference humanoid, scale not yet fixed.
    pub fn new() -> Self {
        let skeleton: RigSkeleton = generate::humanoid().skeleton();
        let map = HumanoidMap::for_rig(&skeleton, None, "reference humanoid")
            .expect("the project's humanoid maps by its Mixamo names");
        let rest = skeleton.world(&skeleton.rest);
        let joint = HumanBone::ALL.map(|b| {
            skeleton
                .index(b.reference_bone())
                .expect("the reference humanoid has every streamed bone")
        });
        let rest_rotation = joint.map(|k| rest[k].to_scale_rotation_translation().1);
        let rest_offset = HumanBone::ALL.map(|b| {
            let p = rest[joint[b.index()]].w_axis.truncate();
            match b.parent() {
                Some(parent) => {
                    let m = rest[joint[parent.index()]];
                    m.to_scale_rotation_translation().1.inverse() * (p - m.w_axis.truncate())
                }
                None => p,
            }
        });
        Self {
            retargeter: Retargeter::new(skeleton, map),
            joint,
            rest_rotation,
            rest_offset,
            scale: None,
        }
    }

    /// The retargeter behind the rotations (its skeleton is the reference humanoid's).
    pub fn retargeter(&self) -> &Retargeter {
        &self.retargeter
    }

    /// Forgets the scale, so the next pose sets it again (a new performer).
    pub fn reset(&mut self) {
        self.scale = None;
    }

    /// The bones of a full-body pose (SMPL-24 joints, all valid and finite).
    pub fn frame(&mut self, pose: &Pose) -> Result<HumanoidFrame, StreamError> {
        if pose.joints.len() != 24 {
            return Err(StreamError::NotFullBody {
                joints: pose.joints.len(),
            });
        }
        let missing: Vec<&'static str> = (0..24)
            .filter(|&j| {
                !pose.valid.get(j).copied().unwrap_or(false) || !pose.joints[j].is_finite()
            })
            .map(|j| SMPL24_NAMES[j])
            .collect();
        if !missing.is_empty() {
            return Err(StreamError::MissingJoints { joints: missing });
        }
        let joints = &pose.joints;
        let scale = *self
            .scale
            .get_or_insert_with(|| self.retargeter.scale_for(joints));
        let out = self.retargeter.retarget(joints, scale);
        let world_m = self.retargeter.skeleton().world(&out.local);
        let world = std::array::from_fn(|i| {
            let (_, r, p) = world_m[self.joint[i]].to_scale_rotation_translation();
            BoneTransform {
                position: p,
                rotation: (r * self.rest_rotation[i].inverse()).normalize(),
            }
        });
        let local = std::array::from_fn(|i| {
            let b = HumanBone::ALL[i];
            match b.parent() {
                Some(parent) => BoneTransform {
                    position: self.rest_offset[i],
                    rotation: (world[parent.index()].rotation.inverse() * world[i].rotation)
                        .normalize(),
                },
                None => world[i],
            }
        });
        Ok(HumanoidFrame {
            t: pose.t,
            world,
            local,
            joints: std::array::from_fn(|j| pose.joints[j].as_vec3()),
        })
    }
}

/// SMPL joints a bone's tracker sits on (VRChat): where on the subject's own body it is.
pub(crate) fn tracker_joint(bone: HumanBone) -> usize {
    match bone {
        HumanBone::Hips => smpl::PELVIS,
        HumanBone::Chest | HumanBone::UpperChest => smpl::SPINE3,
        HumanBone::Head => smpl::HEAD,
        HumanBone::LeftFoot => smpl::L_ANKLE,
        HumanBone::RightFoot => smpl::R_ANKLE,
        HumanBone::LeftLowerLeg => smpl::L_KNEE,
        HumanBone::RightLowerLeg => smpl::R_KNEE,
        HumanBone::LeftLowerArm => smpl::L_ELBOW,
        HumanBone::RightLowerArm => smpl::R_ELBOW,
        other => unreachable!("{other:?} carries no tracker"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::demo::demo_bvh;
    use crate::motion::{ClipOptions, clip_from_bvh};
    use glam::DVec3;

    fn pose_of(joints: &[DVec3], t: f64) -> Pose {
        Pose {
            t,
            joints: joints.to_vec(),
            valid: vec![true; joints.len()],
            confidence: 1.0,
            world_anchored: true,
            stance: Vec::new(),
        }
    }

    #[test]
    fn parents_come_first_and_every_bone_is_named_once() {
        let mut names = std::collections::HashSet::new();
        for (i, b) in HumanBone::ALL.iter().enumerate() {
            assert_eq!(b.index(), i);
            assert!(names.insert(b.unity_name()));
            if let Some(p) = b.parent() {
                assert!(p.index() < i, "{b:?} before its parent");
            }
        }
    }

    #[test]
    fn bones_point_where_the_rig_and_the_subject_do() {
        let clip =
            clip_from_bvh(&demo_bvh(3.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        let mut h = ReferenceHumanoid::new();
        // A bone's rest direction (T-pose, towards its child) turned by its world rotation must point from
        // the rig's joint to the child's, and close to the subject's own limb.
        let limbs = [
            (
                HumanBone::LeftUpperArm,
                HumanBone::LeftLowerArm,
                smpl::L_SHOULDER,
                smpl::L_ELBOW,
            ),
            (
                HumanBone::RightLowerArm,
                HumanBone::RightHand,
                smpl::R_ELBOW,
                smpl::R_WRIST,
            ),
            (
                HumanBone::LeftUpperLeg,
                HumanBone::LeftLowerLeg,
                smpl::L_HIP,
                smpl::L_KNEE,
            ),
            (
                HumanBone::RightLowerLeg,
                HumanBone::RightFoot,
                smpl::R_KNEE,
                smpl::R_ANKLE,
            ),
        ];
        let mut worst_rig = 0.0f32;
        let mut worst_subject = 0.0f32;
        for f in (0..clip.frame_count()).step_by(7) {
            let joints = clip.frame(f);
            let frame = h.frame(&pose_of(joints, f as f64 / 30.0)).unwrap();
            for (bone, child, a, b) in limbs {
                let rest_dir = h.rest_offset[child.index()].normalize();
                let dir = frame.world(bone).rotation * rest_dir;
                let rig = (frame.world(child).position - frame.world(bone).position).normalize();
                let subject = (joints[b] - joints[a]).as_vec3().normalize();
                worst_rig = worst_rig.max(dir.angle_between(rig).to_degrees());
                worst_subject = worst_subject.max(dir.angle_between(subject).to_degrees());
            }
            // Local rotations chain back to the world ones.
            for b in HumanBone::ALL {
                let mut q = frame.local(b).rotation;
                let mut p = b.parent();
                while let Some(parent) = p {
                    q = frame.local(parent).rotation * q;
                    p = parent.parent();
                }
                assert!(q.dot(frame.world(b).rotation).abs() > 1.0 - 1e-5, "{b:?}");
                assert!((frame.world(b).rotation.length() - 1.0).abs() < 1e-5);
            }
        }
        assert!(
            worst_rig < 0.5,
            "bone off the rig's own joints by {worst_rig}°"
        );
        // The rig's shoulders and hips sit elsewhere than the subject's, which IK absorbs by a few degrees.
        assert!(
            worst_subject < 15.0,
            "bone off the subject's limb by {worst_subject}°"
        );
    }

    #[test]
    fn a_t_pose_is_identity() {
        // The reference rig's own rest joints, as SMPL joints: every rotation comes back as identity.
        let mut h = ReferenceHumanoid::new();
        let sk = h.retargeter().skeleton().clone();
        let rest = sk.rest_positions();
        let map = h.retargeter().map().clone();
        let mut joints: Vec<DVec3> = map
            .bone
            .iter()
            .map(|b| b.map_or(DVec3::ZERO, |k| rest[k].as_dvec3()))
            .collect();
        // Joints the map leaves to others: collars, spine, toes and hands from the rig's own bones.
        let at = |name: &str| rest[sk.index(name).unwrap()].as_dvec3();
        joints[smpl::L_FOOT] = at("LeftToeBase");
        joints[smpl::R_FOOT] = at("RightToeBase");
        for (j, name) in [
            (smpl::SPINE1, "Spine"),
            (smpl::SPINE2, "Spine1"),
            (smpl::SPINE3, "Spine2"),
            (smpl::L_COLLAR, "LeftShoulder"),
            (smpl::R_COLLAR, "RightShoulder"),
            (smpl::L_HAND, "LeftHand"),
            (smpl::R_HAND, "RightHand"),
        ] {
            if map.bone[j].is_none() {
                joints[j] = at(name);
            }
        }
        let frame = h.frame(&pose_of(&joints, 0.0)).unwrap();
        for b in HumanBone::ALL {
            let angle = frame
                .world(b)
                .rotation
                .angle_between(Quat::IDENTITY)
                .to_degrees();
            assert!(angle < 1.0, "{b:?} turned {angle}° in the rig's own T-pose");
        }
    }

    #[test]
    fn sparse_poses_are_refused_by_name() {
        let clip =
            clip_from_bvh(&demo_bvh(1.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        let mut pose = pose_of(clip.frame(0), 0.0);
        pose.valid[smpl::L_ELBOW] = false;
        let e = ReferenceHumanoid::new().frame(&pose).unwrap_err();
        assert!(e.to_string().contains("l_elbow"), "{e}");
        pose.joints.truncate(6);
        pose.valid.truncate(6);
        assert!(matches!(
            ReferenceHumanoid::new().frame(&pose),
            Err(StreamError::NotFullBody { joints: 6 })
        ));
    }
}
