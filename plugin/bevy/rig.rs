//! Humanoid glTF rigs driven by a subject's pose, in [`MocapSystems::SolveIk`].
//!
//! Put [`MocapRig`] on the root entity of a spawned rig (for a glTF, the entity with its `WorldAssetRoot`
//! scene): [`MocapRig::for_subject`] reads the rig from the spawned scene itself, [`MocapRig::from_gltf`]
//! from the file's bytes (which adds a VRM file's own bone map). Once the scene's joint entities exist, `drive_rigs` finds them — through the `SkinnedMesh`
//! below the root when its joint list matches the skin (glTF skin order), else by `Name` — pauses any `AnimationPlayer` below the root so the glTF's own clips do not fight the
//! capture, and from then on writes every joint's `Transform` from the subject's [`MocapPose`] through the
//! core's retargeting with limb IK ([`crate::rig::retarget`]). It runs after Bevy's animation systems and
//! before transform propagation, so `GlobalTransform`s are current in the same frame.

use super::MocapSystems;
use super::follow::{FollowsSubject, follow_named_subjects};
use super::reconstruction::MocapPose;
use crate::rig::RigSkeleton;
use crate::rig::retarget::{HumanoidMap, Retargeter};
use bevy::animation::AnimationPlayer;
use bevy::mesh::skinning::SkinnedMesh;
use bevy::prelude::*;
use std::sync::Arc;

/// Drives the rig below this entity from `subject`'s [`MocapPose`] (all 24 joints needed).
///
/// [`MocapRig::for_subject`] needs nothing but the subject: once the glTF scene below this entity has
/// spawned, its skin's joints (names, hierarchy, rest transforms) are read from the entities themselves and
/// mapped by name ([`HumanoidMap`]). A rig that cannot be mapped, or a pose that cannot drive it, is
/// warned about once, naming what is missing.
#[derive(Component, Clone, Reflect)]
#[reflect(Component, from_reflect = false)]
pub struct MocapRig {
    /// The subject entity.
    pub subject: Entity,
    /// `None` until bound from the spawned scene ([`MocapRig::for_subject`]).
    #[reflect(ignore)]
    retargeter: Option<Arc<Retargeter>>,
    joints: Option<Vec<Entity>>,
    scale: Option<f32>,
    /// Why the rig does not move, once said.
    warned: Option<String>,
    /// A bone map for names the matcher does not know (a rig read from its scene).
    #[reflect(ignore)]
    map: Option<Arc<crate::motion::MapFile>>,
    /// The subject's name, for a rig made by [`MocapRig::following`].
    subject_name: Option<String>,
    /// Why no subject of that name is followed, once said.
    follow_problem: Option<String>,
}

impl MocapRig {
    /// A rig read from the scene spawned below this entity once it is there (no file bytes needed).
    pub fn for_subject(subject: Entity) -> Self {
        Self {
            subject,
            retargeter: None,
            joints: None,
            scale: None,
            warned: None,
            map: None,
            subject_name: None,
            follow_problem: None,
        }
    }

    /// A rig read from the scene spawned below this entity, following the subject named `name`: a capture
    /// setup's subject name (`subject` for the one subject a source URI implies) or the subject entity's
    /// `Name`. The rig may be spawned before its subject exists (at `Startup`, say), and follows a new subject
    /// of the same name when the old one is despawned; while none has the name, [`MocapRig::problem`] says so
    /// and names the subjects there are.
    pub fn following(name: impl Into<String>) -> Self {
        Self {
            subject_name: Some(name.into()),
            ..Self::for_subject(Entity::PLACEHOLDER)
        }
    }

    /// The same rig with an explicit bone map (the skeleton map format, `assets/maps/example.toml`) for
    /// names the automatic matcher does not know; entries it leaves out are still matched by name. For a
    /// rig made from its file or a retargeter, the map is applied at once and its error returned.
    pub fn with_map(mut self, map: crate::motion::MapFile) -> Result<Self, super::MocapError> {
        if let Some(rt) = &self.retargeter {
            let sk = rt.skeleton().clone();
            let hm =
                HumanoidMap::for_rig(&sk, Some(&map), "the rig").map_err(super::MocapError::Map)?;
            self.retargeter = Some(Arc::new(Retargeter::new(sk, hm)));
        }
        self.map = Some(Arc::new(map));
        Ok(self)
    }

    /// A rig from its `.glb`/`.gltf` bytes (automatic bone map, or the file's VRM declaration; see
    /// [`HumanoidMap`]).
    pub fn from_gltf(subject: Entity, bytes: &[u8], name: &str) -> Result<Self, super::MocapError> {
        let sk = RigSkeleton::from_gltf(bytes, name)
            .map_err(|e| super::MocapError::Rig(e.to_string().into()))?;
        let map = HumanoidMap::for_rig(&sk, None, name).map_err(super::MocapError::Rig)?;
        Ok(Self::new(subject, Retargeter::new(sk, map)))
    }

    /// A rig from a retargeter.
    pub fn new(subject: Entity, retargeter: Retargeter) -> Self {
        Self {
            retargeter: Some(Arc::new(retargeter)),
            ..Self::for_subject(subject)
        }
    }

    /// The same rig with the bone map saved at `path` (by [`MocapRig::bone_map`]'s caller, or written by
    /// hand) when that file exists; as it is when it does not. A file that exists must be a valid map.
    pub fn with_map_file(self, path: &std::path::Path) -> Result<Self, super::MocapError> {
        if !path.exists() {
            return Ok(self);
        }
        let map = crate::motion::MapFile::read(path)
            .map_err(|e| super::MocapError::Map(e.to_string().into()))?;
        self.with_map(map)
    }

    /// The bone map the rig is driven through, once bound (what the matcher found, or what a map gave):
    /// save it with `std::fs::write(path, map.to_toml())`, correct it by hand if need be, and give it back
    /// next time with [`MocapRig::with_map_file`].
    pub fn bone_map(&self) -> Option<crate::motion::MapFile> {
        let rt = self.retargeter.as_ref()?;
        Some(rt.map().to_map_file(rt.skeleton()))
    }

    /// True once the joint entities were found.
    pub fn is_bound(&self) -> bool {
        self.joints.is_some()
    }

    /// Why the rig does not move (no subject has the name it follows, it could not be mapped, or the
    /// subject's poses lack joints), if so.
    pub fn problem(&self) -> Option<&str> {
        self.follow_problem.as_deref().or(self.warned.as_deref())
    }

    fn warn_once(&mut self, root: Entity, why: String) {
        if self.warned.as_deref() != Some(why.as_str()) {
            warn!("wip_mocap: the rig of {root} does not move: {why}");
            self.warned = Some(why);
        }
    }
}

impl FollowsSubject for MocapRig {
    fn subject_name(&self) -> Option<&str> {
        self.subject_name.as_deref()
    }
    fn subject(&self) -> Entity {
        self.subject
    }
    fn set_followed(&mut self, subject: Entity, problem: Option<String>) {
        self.subject = subject;
        self.follow_problem = problem;
    }
    fn follow_problem(&self) -> Option<&str> {
        self.follow_problem.as_deref()
    }
}

/// The skeleton of the first skin below `root`, read from its spawned entities: names, the hierarchy
/// between the joints (other nodes folded into the joint below them) and their current transforms as the
/// rest pose. `None` while the scene has not spawned.
pub(crate) fn skeleton_from_scene(
    root: Entity,
    children: &Query<&Children>,
    skins: &Query<&SkinnedMesh>,
    names: &Query<&Name>,
    parents: &Query<&ChildOf>,
    transforms: &Query<&mut Transform>,
) -> Option<(RigSkeleton, Vec<Entity>)> {
    let skin = children
        .iter_descendants(root)
        .find_map(|e| skins.get(e).ok())?;
    let joints = skin.joints.clone();
    if joints.is_empty() {
        return None;
    }
    let matrix = |e: Entity| transforms.get(e).ok().map(|t| t.to_matrix());
    let (mut out_names, mut out_parents, mut rest, mut prefix) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, &j) in joints.iter().enumerate() {
        out_names.push(
            names
                .get(j)
                .map_or_else(|_| format!("joint{k}"), |n| n.as_str().to_string()),
        );
        let own = matrix(j)?;
        // Up to the nearest joint (or the rig's root), folding the nodes in between.
        let (mut m, mut up, mut parent) = (own, parents.get(j).ok().map(ChildOf::parent), None);
        while let Some(p) = up {
            if p == root {
                break;
            }
            if let Some(pj) = joints.iter().position(|&x| x == p) {
                parent = Some(pj);
                break;
            }
            m = matrix(p)? * m;
            up = parents.get(p).ok().map(ChildOf::parent);
        }
        let (scale, rotation, translation) = m.to_scale_rotation_translation();
        prefix.push(m * own.inverse());
        out_parents.push(parent);
        rest.push(crate::rig::LocalTransform {
            translation,
            rotation,
            scale,
        });
    }
    let n = joints.len();
    Some((
        RigSkeleton {
            names: out_names,
            parents: out_parents,
            rest,
            nodes: (0..n).collect(),
            prefix,
            vrm: None,
        },
        joints,
    ))
}

/// Adds `follow_named_subjects::<MocapRig>` and then `drive_rigs`.
pub struct MocapRigPlugin;

impl Plugin for MocapRigPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.configure_sets(
            PostUpdate,
            MocapSystems::SolveIk.after(bevy::app::AnimationSystems),
        )
        .register_type::<MocapRig>()
        .add_systems(
            PostUpdate,
            (follow_named_subjects::<MocapRig>, drive_rigs)
                .chain()
                .in_set(MocapSystems::SolveIk),
        );
    }
}

#[allow(clippy::too_many_arguments)]
fn drive_rigs(
    mut rigs: Query<(Entity, &mut MocapRig)>,
    poses: Query<&MocapPose>,
    children: Query<&Children>,
    names: Query<&Name>,
    skins: Query<&SkinnedMesh>,
    parents: Query<&ChildOf>,
    mut transforms: Query<&mut Transform>,
    mut players: Query<&mut AnimationPlayer>,
) {
    for (root, mut rig) in &mut rigs {
        if rig.retargeter.is_none() {
            // Bound from the spawned scene: wait for it, then map it once.
            if rig.warned.is_some() {
                continue;
            }
            let Some((sk, joints)) =
                skeleton_from_scene(root, &children, &skins, &names, &parents, &transforms)
            else {
                continue;
            };
            let name = names
                .get(root)
                .map_or_else(|_| format!("{root}"), |n| n.as_str().to_string());
            match HumanoidMap::for_rig(&sk, rig.map.as_deref(), &name) {
                Ok(map) => {
                    rig.retargeter = Some(Arc::new(Retargeter::new(sk, map)));
                    for e in children.iter_descendants(root).chain([root]) {
                        if let Ok(mut p) = players.get_mut(e) {
                            p.pause_all();
                        }
                    }
                    rig.joints = Some(joints);
                }
                Err(e) => {
                    rig.warn_once(root, e.to_string());
                    continue;
                }
            }
        }
        let Some(retargeter) = rig.retargeter.clone() else {
            continue;
        };
        if rig.joints.is_none() {
            let Some(found) = bind_joints(
                root,
                retargeter.skeleton(),
                &children,
                &names,
                &skins,
                &mut players,
            ) else {
                continue;
            };
            rig.joints = Some(found);
        }
        if rig.subject == Entity::PLACEHOLDER {
            continue; // following a name no subject has (yet)
        }
        let Ok(pose) = poses.get(rig.subject) else {
            let subject = rig.subject;
            rig.warn_once(root, format!("its subject {subject} has no pose"));
            continue;
        };
        if pose.joints.is_empty() {
            continue; // no pose yet
        }
        if pose.joints.len() != 24 || pose.valid.iter().any(|v| !v) {
            let missing: Vec<&str> = (0..pose.joints.len().max(24))
                .filter(|&j| pose.joints.len() != 24 || !pose.valid[j])
                .filter_map(|j| crate::skeleton::SMPL24_NAMES.get(j).copied())
                .collect();
            rig.warn_once(
                root,
                format!(
                    "a humanoid needs all 24 joints; the subject's solver gives {} (it lacks {})",
                    pose.valid.iter().filter(|v| **v).count(),
                    missing.join(", ")
                ),
            );
            continue; // a sites-only pose cannot drive a humanoid
        }
        // (Guarded: writing through `Mut` marks the component changed.)
        if rig.warned.is_some() {
            rig.warned = None;
        }
        let joints: Vec<glam::DVec3> = pose.joints.iter().map(|j| j.as_dvec3()).collect();
        let scale = *rig
            .scale
            .get_or_insert_with(|| retargeter.scale_for(&joints));
        let out = retargeter.retarget(&joints, scale);
        let sk = retargeter.skeleton();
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
