//! Humanoid glTF rigs driven by a subject's pose, in [`MocapSystems::SolveIk`].
//!
//! Put [`MocapRig`] on the root entity of a spawned rig (for a glTF, the entity with its `WorldAssetRoot`
//! scene). Once the scene's joint entities exist, `drive_rigs` finds them — through the `SkinnedMesh`
//! below the root when its joint list matches the skin (glTF skin order), else by `Name` — pauses any `AnimationPlayer` below the root so the glTF's own clips do not fight the
//! capture, and from then on writes every joint's `Transform` from the subject's [`MocapPose`] through the
//! core's retargeting with limb IK ([`crate::rig::retarget`]). It runs after Bevy's animation systems and
//! before transform propagation, so `GlobalTransform`s are current in the same frame.

use super::MocapSystems;
use super::reconstruction::MocapPose;
use crate::rig::RigSkeleton;
use crate::rig::retarget::{HumanoidMap, Retargeter};
use bevy::animation::AnimationPlayer;
use bevy::mesh::skinning::SkinnedMesh;
use bevy::prelude::*;
use std::sync::Arc;

/// Drives the rig below this entity from `subject`'s [`MocapPose`] (all 24 joints needed).
#[derive(Component, Clone)]
pub struct MocapRig {
    /// The subject entity.
    pub subject: Entity,
    retargeter: Arc<Retargeter>,
    joints: Option<Vec<Entity>>,
    scale: Option<f32>,
}

impl MocapRig {
    /// A rig from its `.glb`/`.gltf` bytes (automatic bone map; see [`HumanoidMap`]).
    pub fn from_gltf(subject: Entity, bytes: &[u8], name: &str) -> Result<Self, String> {
        let sk = RigSkeleton::from_gltf(bytes, name).map_err(|e| e.to_string())?;
        let map = HumanoidMap::for_rig(&sk, None, name)?;
        Ok(Self::new(subject, Retargeter::new(sk, map)))
    }

    /// A rig from a retargeter.
    pub fn new(subject: Entity, retargeter: Retargeter) -> Self {
        Self {
            subject,
            retargeter: Arc::new(retargeter),
            joints: None,
            scale: None,
        }
    }

    /// True once the joint entities were found.
    pub fn is_bound(&self) -> bool {
        self.joints.is_some()
    }
}

/// Adds `drive_rigs`.
pub struct MocapRigPlugin;

impl Plugin for MocapRigPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.configure_sets(
            PostUpdate,
            MocapSystems::SolveIk.after(bevy::app::AnimationSystems),
        )
        .add_systems(PostUpdate, drive_rigs.in_set(MocapSystems::SolveIk));
    }
}

fn drive_rigs(
    mut rigs: Query<(Entity, &mut MocapRig)>,
    poses: Query<&MocapPose>,
    children: Query<&Children>,
    names: Query<&Name>,
    skins: Query<&SkinnedMesh>,
    mut transforms: Query<&mut Transform>,
    mut players: Query<&mut AnimationPlayer>,
) {
    for (root, mut rig) in &mut rigs {
        if rig.joints.is_none() {
            let sk = rig.retargeter.skeleton();
            let Some(found) = bind_joints(root, sk, &children, &names, &skins, &mut players) else {
                continue;
            };
            rig.joints = Some(found);
        }
        let Ok(pose) = poses.get(rig.subject) else {
            continue;
        };
        if pose.joints.len() != 24 || pose.valid.iter().any(|v| !v) {
            continue; // a sites-only pose cannot drive a humanoid
        }
        let joints: Vec<glam::DVec3> = pose.joints.iter().map(|j| j.as_dvec3()).collect();
        let retargeter = rig.retargeter.clone();
        let scale = *rig
            .scale
            .get_or_insert_with(|| retargeter.scale_for(&joints));
        let out = rig.retargeter.retarget(&joints, scale);
        let sk = rig.retargeter.skeleton();
        let Some(bound) = rig.joints.as_ref() else {
            continue;
        };
        write_joints(bound, sk, &out.local, &mut transforms);
    }
}

/// Finds the joint entities of `sk` below `root` — the skin's own joint list when it matches (glTF skin
/// order is the skeleton's order), else by `Name` — and pauses the `AnimationPlayer`s below `root`. `None`
/// until the scene has spawned them.
pub(crate) fn bind_joints(
    root: Entity,
    sk: &RigSkeleton,
    children: &Query<&Children>,
    names: &Query<&Name>,
    skins: &Query<&SkinnedMesh>,
    players: &mut Query<&mut AnimationPlayer>,
) -> Option<Vec<Entity>> {
    let below: Vec<Entity> = children.iter_descendants(root).chain([root]).collect();
    let from_skin = below.iter().find_map(|e| {
        let skin = skins.get(*e).ok()?;
        let matches = skin.joints.len() == sk.len()
            && skin
                .joints
                .iter()
                .zip(&sk.names)
                .all(|(j, n)| names.get(*j).is_ok_and(|x| x.as_str() == n));
        matches.then(|| skin.joints.clone())
    });
    let found: Vec<Entity> = from_skin.or_else(|| {
        sk.names
            .iter()
            .map(|n| {
                below
                    .iter()
                    .copied()
                    .find(|e| names.get(*e).is_ok_and(|x| x.as_str() == n))
            })
            .collect()
    })?;
    for e in &below {
        if let Ok(mut p) = players.get_mut(*e) {
            p.pause_all();
        }
    }
    Some(found)
}

/// Writes each bound joint's `Transform` from the skeleton's local transforms (without the non-joint nodes
/// above the first joint, which the scene already has).
pub(crate) fn write_joints(
    bound: &[Entity],
    sk: &RigSkeleton,
    local: &[crate::rig::LocalTransform],
    transforms: &mut Query<&mut Transform>,
) {
    for (k, e) in bound.iter().enumerate() {
        let Ok(mut tf) = transforms.get_mut(*e) else {
            continue;
        };
        let m = sk.prefix[k].inverse() * local[k].matrix();
        let (scale, rotation, translation) = m.to_scale_rotation_translation();
        *tf = Transform {
            translation,
            rotation,
            scale,
        };
    }
}
