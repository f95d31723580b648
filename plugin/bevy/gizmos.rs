//! Debug gizmos: each subject's bones and sensor sites, the anchors, and the measured links coloured by
//! quality (green good, red poor) and fading with age.

use super::MocapSystems;
use super::devices::UwbDevices;
use super::reconstruction::{MocapPose, MocapSubject};
use bevy::prelude::*;

/// The plugin's gizmo group: toggle or restyle it through `GizmoConfigStore`.
#[derive(Default, Reflect, GizmoConfigGroup)]
pub struct MocapGizmos;

/// Adds the gizmo group and `draw_mocap_gizmos` (needs Bevy's `GizmoPlugin`, part of `DefaultPlugins`).
pub struct MocapGizmosPlugin;

impl Plugin for MocapGizmosPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.init_gizmo_group::<MocapGizmos>()
            .add_systems(PostUpdate, draw_mocap_gizmos.in_set(MocapSystems::Gizmos));
    }
}

/// Link colour: hue from quality, alpha fading to 0.15 over half a second of age.
pub(crate) fn link_color(quality: f32, age_s: f64) -> Color {
    let q = quality.clamp(0.0, 1.0);
    let alpha = (1.0 - (age_s / 0.5) as f32).clamp(0.15, 1.0);
    Color::srgba(1.0 - q, q, 0.1, alpha)
}

/// The bones drawn for a pose: parent to child, where both joints are valid (an invalid joint's position
/// is a placeholder and must not be drawn).
fn bone_segments(pose: &MocapPose) -> impl Iterator<Item = (Vec3, Vec3)> + '_ {
    let valid = |j: usize| pose.valid.get(j) == Some(&true);
    pose.parents.iter().enumerate().filter_map(move |(c, p)| {
        let p = (*p)?;
        if !(valid(c) && valid(p)) {
            return None;
        }
        Some((*pose.joints.get(p)?, *pose.joints.get(c)?))
    })
}

fn draw_mocap_gizmos(
    mut gizmos: Gizmos<MocapGizmos>,
    devices: Option<Res<UwbDevices>>,
    subjects: Query<(&MocapSubject, &MocapPose)>,
) {
    let bone = Color::srgb(0.9, 0.9, 0.95);
    let site = Color::srgb(1.0, 0.6, 0.1);
    let anchor = Color::srgb(0.2, 0.6, 1.0);
    for (subject, pose) in &subjects {
        for (a, b) in bone_segments(pose) {
            gizmos.line(a, b, bone);
        }
        for &j in &pose.site_joints {
            if let Some(x) = pose.joints.get(j) {
                gizmos.sphere(Isometry3d::from_translation(*x), 0.04, site);
            }
        }
        let Some(devices) = devices.as_ref() else {
            continue;
        };
        for sid in &subject.sources {
            let Some(src) = devices.get(*sid) else {
                continue;
            };
            let Some(k) = src.setup_subject(&subject.setup_subject) else {
                continue;
            };
            let setup_subject = &src.setup.subjects[k];
            let anchors: Vec<Vec3> = src
                .setup
                .anchors
                .positions
                .iter()
                .map(|a| a.as_vec3())
                .collect();
            for a in &anchors {
                gizmos.sphere(Isometry3d::from_translation(*a), 0.08, anchor);
            }
            // A node's position: a site's reconstructed joint, or an anchor.
            let node_pos = |id: &str| -> Option<Vec3> {
                if let Some(i) = setup_subject.site_ids.iter().position(|s| s == id) {
                    let j = *pose.site_joints.get(i)?;
                    return pose.joints.get(j).copied();
                }
                let a = src.setup.anchor_ids.iter().position(|s| s == id)?;
                Some(anchors[a])
            };
            for ((a, b), link) in &src.links {
                if let (Some(pa), Some(pb)) = (node_pos(a), node_pos(b)) {
                    gizmos.line(pa, pb, link_color(link.quality, src.link_age_s(link)));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bones_join_valid_parents_and_children_at_the_poses_positions() {
        // A chain 0 → 1 → 2 → 3 with joint 2 invalid: only the bone 0–1 is drawn.
        let joints = vec![Vec3::ZERO, Vec3::Y, Vec3::new(9.0, 9.0, 9.0), Vec3::X];
        let pose = MocapPose {
            joints,
            valid: vec![true, true, false, true],
            parents: vec![None, Some(0), Some(1), Some(2)],
            ..Default::default()
        };
        assert_eq!(
            bone_segments(&pose).collect::<Vec<_>>(),
            [(Vec3::ZERO, Vec3::Y)]
        );
        // A pose shorter than its parent list (a layout change mid-run) draws what it has, never panics.
        let short = MocapPose {
            joints: vec![Vec3::ZERO],
            valid: vec![true, true],
            parents: vec![None, Some(0)],
            ..Default::default()
        };
        assert_eq!(bone_segments(&short).count(), 0);
    }
}
