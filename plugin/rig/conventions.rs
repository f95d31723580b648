//! The project's humanoid in the naming conventions of other tools, to test that each maps: Mixamo with a
//! `mixamorigN:` namespace, Blender Rigify's deform bones, the Unreal Mannequin, VRM 0.x and VRM 1.0.
//! `wip-mocap rigs --conventions` writes them next to the project's rigs.
//!
//! The VRM rigs carry names no matcher could read (`bone_00`, …): only their VRM humanoid declaration says
//! which bone is which. The VRM 0.x rig faces −Z, as VRM 0.x models do (its left side on −X).

use super::generate::{RigSpec, humanoid};
use serde_json::{Value, json};

/// A naming convention of humanoid rigs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Convention {
    /// Mixamo names in the `mixamorig1:` namespace Mixamo gives a second character in a scene.
    MixamoNamespaced,
    /// Rigify deform bones: `DEF-` prefixes, `.L`/`.R` suffixes, the head bone called `face`.
    Rigify,
    /// Unreal Engine's Mannequin: `pelvis`, `spine_01`, `clavicle_l`, `calf_r`, `ball_l`, …
    UnrealMannequin,
    /// VRM 0.x: the `VRM` extension's humanoid, facing −Z.
    Vrm0,
    /// VRM 1.0: the `VRMC_vrm` extension's humanoid, facing +Z.
    Vrm1,
}

/// The bones of [`humanoid`] in order (Hips, Spine, Spine1, Spine2, Neck, Head, then each side's
/// Shoulder, Arm, ForeArm, Hand, UpLeg, Leg, Foot, ToeBase, left first), as VRM names them.
const VRM_BONES: [&str; 22] = [
    "hips",
    "spine",
    "chest",
    "upperChest",
    "neck",
    "head",
    "leftShoulder",
    "leftUpperArm",
    "leftLowerArm",
    "leftHand",
    "leftUpperLeg",
    "leftLowerLeg",
    "leftFoot",
    "leftToes",
    "rightShoulder",
    "rightUpperArm",
    "rightLowerArm",
    "rightHand",
    "rightUpperLeg",
    "rightLowerLeg",
    "rightFoot",
    "rightToes",
];

impl Convention {
    /// Every convention.
    pub const ALL: [Convention; 5] = [
        Convention::MixamoNamespaced,
        Convention::Rigify,
        Convention::UnrealMannequin,
        Convention::Vrm0,
        Convention::Vrm1,
    ];

    /// The rig's name and file stem.
    pub fn rig_name(self) -> &'static str {
        match self {
            Convention::MixamoNamespaced => "humanoid-mixamo",
            Convention::Rigify => "humanoid-rigify",
            Convention::UnrealMannequin => "humanoid-unreal",
            Convention::Vrm0 => "humanoid-vrm0",
            Convention::Vrm1 => "humanoid-vrm1",
        }
    }

    /// The family the bone map reports for it.
    pub fn family(self) -> &'static str {
        match self {
            Convention::MixamoNamespaced => "mixamo-like",
            Convention::Rigify => "rigify-like",
            Convention::UnrealMannequin => "unreal-mannequin",
            Convention::Vrm0 => "vrm-0.x",
            Convention::Vrm1 => "vrm-1.0",
        }
    }

    /// Bone names in [`humanoid`]'s order.
    fn names(self) -> [&'static str; 22] {
        match self {
            Convention::MixamoNamespaced => [
                "mixamorig1:Hips",
                "mixamorig1:Spine",
                "mixamorig1:Spine1",
                "mixamorig1:Spine2",
                "mixamorig1:Neck",
                "mixamorig1:Head",
                "mixamorig1:LeftShoulder",
                "mixamorig1:LeftArm",
                "mixamorig1:LeftForeArm",
                "mixamorig1:LeftHand",
                "mixamorig1:LeftUpLeg",
                "mixamorig1:LeftLeg",
                "mixamorig1:LeftFoot",
                "mixamorig1:LeftToeBase",
                "mixamorig1:RightShoulder",
                "mixamorig1:RightArm",
                "mixamorig1:RightForeArm",
                "mixamorig1:RightHand",
                "mixamorig1:RightUpLeg",
                "mixamorig1:RightLeg",
                "mixamorig1:RightFoot",
                "mixamorig1:RightToeBase",
            ],
            Convention::Rigify => [
                "DEF-spine",
                "DEF-spine.001",
                "DEF-spine.002",
                "DEF-spine.003",
                "DEF-neck",
                "DEF-face",
                "DEF-shoulder.L",
                "DEF-upper_arm.L",
                "DEF-forearm.L",
                "DEF-hand.L",
                "DEF-thigh.L",
                "DEF-shin.L",
                "DEF-foot.L",
                "DEF-toe.L",
                "DEF-shoulder.R",
                "DEF-upper_arm.R",
                "DEF-forearm.R",
                "DEF-hand.R",
                "DEF-thigh.R",
                "DEF-shin.R",
                "DEF-foot.R",
                "DEF-toe.R",
            ],
            Convention::UnrealMannequin => [
                "pelvis",
                "spine_01",
                "spine_02",
                "spine_03",
                "neck_01",
                "head",
                "clavicle_l",
                "upperarm_l",
                "lowerarm_l",
                "hand_l",
                "thigh_l",
                "calf_l",
                "foot_l",
                "ball_l",
                "clavicle_r",
                "upperarm_r",
                "lowerarm_r",
                "hand_r",
                "thigh_r",
                "calf_r",
                "foot_r",
                "ball_r",
            ],
            Convention::Vrm0 | Convention::Vrm1 => [
                "bone_00", "bone_01", "bone_02", "bone_03", "bone_04", "bone_05", "bone_06",
                "bone_07", "bone_08", "bone_09", "bone_10", "bone_11", "bone_12", "bone_13",
                "bone_14", "bone_15", "bone_16", "bone_17", "bone_18", "bone_19", "bone_20",
                "bone_21",
            ],
        }
    }

    /// The rig, renamed (and for VRM 0.x turned to face −Z).
    pub fn spec(self) -> RigSpec {
        let mut spec = humanoid();
        assert_eq!(spec.bones.len(), 22, "the humanoid's bone list changed");
        for (b, name) in spec.bones.iter_mut().zip(self.names()) {
            b.name = name;
            if self == Convention::Vrm0 {
                b.head = glam::Vec3::new(-b.head.x, b.head.y, -b.head.z);
                b.tip = b.tip.map(|t| glam::Vec3::new(-t.x, t.y, -t.z));
            }
        }
        spec.name = self.rig_name();
        spec
    }

    /// The rig as a `.glb`, with its VRM declaration where it has one.
    pub fn to_glb(self) -> Result<Vec<u8>, String> {
        let mut ext = serde_json::Map::new();
        // Node k is bone k in the generated file.
        match self {
            Convention::Vrm1 => {
                let bones: serde_json::Map<String, Value> = VRM_BONES
                    .iter()
                    .enumerate()
                    .map(|(k, name)| (name.to_string(), json!({ "node": k })))
                    .collect();
                ext.insert(
                    "VRMC_vrm".into(),
                    json!({ "specVersion": "1.0", "humanoid": { "humanBones": bones } }),
                );
            }
            Convention::Vrm0 => {
                let bones: Vec<Value> = VRM_BONES
                    .iter()
                    .enumerate()
                    .map(|(k, name)| json!({ "bone": name, "node": k, "useDefaultValues": true }))
                    .collect();
                ext.insert(
                    "VRM".into(),
                    json!({ "specVersion": "0.0", "humanoid": { "humanBones": bones } }),
                );
            }
            _ => {}
        }
        self.spec().to_glb_with(ext)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::demo::demo_bvh;
    use crate::motion::{ClipOptions, clip_from_bvh};
    use crate::rig::RigSkeleton;
    use crate::rig::retarget::{HumanoidMap, Retargeter};
    use crate::skeleton::smpl;

    #[test]
    fn every_convention_maps_and_drives_the_walk() {
        let clip =
            clip_from_bvh(&demo_bvh(2.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        for c in Convention::ALL {
            let bytes = c.to_glb().unwrap();
            let sk = RigSkeleton::from_gltf(&bytes, c.rig_name()).unwrap();
            let map = HumanoidMap::for_rig(&sk, None, c.rig_name())
                .unwrap_or_else(|e| panic!("{c:?}: {e}"));
            assert_eq!(map.family, c.family(), "{c:?}");
            let expect = |j: usize, bone: &str| {
                assert_eq!(
                    map.bone[j].map(|k| sk.names[k].as_str()),
                    Some(bone),
                    "{c:?}: SMPL joint {j}"
                )
            };
            let names = c.names();
            expect(smpl::PELVIS, names[0]);
            expect(smpl::HEAD, names[5]);
            expect(smpl::L_WRIST, names[9]);
            expect(smpl::R_KNEE, names[19]);
            expect(smpl::L_FOOT, names[13]);
            // Driving the walk puts hands and feet on their targets, whichever way the rig faces.
            let rt = Retargeter::new(sk.clone(), map.clone());
            let scale = rt.scale_for(clip.frame(0));
            let mut worst = 0.0f32;
            for f in (0..clip.frame_count()).step_by(5) {
                let p = rt.retarget(clip.frame(f), scale);
                for e in [smpl::L_WRIST, smpl::R_WRIST, smpl::L_ANKLE, smpl::R_ANKLE] {
                    let b = map.bone[e].unwrap();
                    worst = worst.max((p.world[b] - p.targets[e]).length());
                }
            }
            assert!(worst < 0.01, "{c:?}: an effector {worst} m off its target");
        }
    }

    #[test]
    fn vrm_rigs_map_only_through_their_declaration() {
        for c in [Convention::Vrm0, Convention::Vrm1] {
            let mut sk = RigSkeleton::from_gltf(&c.to_glb().unwrap(), c.rig_name()).unwrap();
            assert!(sk.vrm.is_some());
            sk.vrm = None;
            let e = HumanoidMap::for_rig(&sk, None, c.rig_name()).unwrap_err();
            assert!(e.to_string().contains(c.rig_name()), "{e}");
        }
    }
}
