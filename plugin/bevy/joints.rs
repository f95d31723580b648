//! The IK hook: entities that follow a subject's reconstructed joints.
//!
//! A [`MocapJoint`] entity gets its `Transform` written from its subject's [`MocapPose`] in
//! [`MocapSystems::SolveIk`] (`PostUpdate`, before transform propagation), so its `GlobalTransform` is
//! current the same frame. Give it a mesh to see it, or parent a rig's bones to it; full rig retargeting
//! (bone rotations on a skinned glTF) builds on the same set.

use super::MocapSystems;
use super::reconstruction::MocapPose;
use bevy::prelude::*;

/// This entity follows one joint of a subject (world position; rotation left alone).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq)]
pub struct MocapJoint {
    /// The subject entity (with [`super::MocapSubject`] and [`MocapPose`]).
    pub subject: Entity,
    /// Joint index in the subject's joint set.
    pub joint: usize,
}

/// Adds `drive_joints`.
pub struct MocapJointsPlugin;

impl Plugin for MocapJointsPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.register_type::<MocapJoint>()
            .add_systems(PostUpdate, drive_joints.in_set(MocapSystems::SolveIk));
    }
}

/// Spawns one [`MocapJoint`] entity per joint of a subject's joint set (top-level entities, world
/// positions); returns them in joint order.
pub fn spawn_joint_proxies(commands: &mut Commands, subject: Entity, joints: usize) -> Vec<Entity> {
    (0..joints)
        .map(|joint| {
            commands
                .spawn((MocapJoint { subject, joint }, Transform::default()))
                .id()
        })
        .collect()
}

fn drive_joints(poses: Query<&MocapPose>, mut joints: Query<(&MocapJoint, &mut Transform)>) {
    for (j, mut tf) in &mut joints {
        let Ok(pose) = poses.get(j.subject) else {
            continue;
        };
        if let (Some(p), Some(true)) = (pose.joints.get(j.joint), pose.valid.get(j.joint))
            && tf.translation != *p
        {
            tf.translation = *p;
        }
    }
}
