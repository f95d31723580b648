//! Skinned rigs (glTF): their skeletons, and the project's own rigs.
//!
//! - [`RigSkeleton`]: a skin's joints with their hierarchy and rest transforms, read from any glTF/GLB
//!   ([`RigSkeleton::from_gltf`]).
//! - [`generate`]: the generator of `assets/rigs/` — a humanoid and two quadrupeds (camel-like,
//!   donkey-like), low-poly, coloured, skinned — written with the `gltf` crate's JSON types.
//! - [`glb`]: a small GLB writer (buffers, accessors) shared by the generator and animation export.
//! - [`conventions`]: the humanoid renamed as Mixamo (namespaced), Rigify, Unreal Mannequin, VRM 0.x and
//!   1.0 rigs name their bones, to test that each maps.
//! - [`animate`]: a rig plus a retargeted motion → a `.glb` with one glTF animation.
//! - [`bvh_export`]: the same motion as BVH.
//! - [`drive`]: the whole offline pipeline behind `wip-mocap drive`, with its report.
//! - [`retarget`]: SMPL-24 joint positions → bone rotations of a humanoid rig, with limb IK.
//! - [`vrm`]: the humanoid bone map a VRM file (0.x or 1.0) declares for itself.

pub mod animate;
pub mod bvh_export;
pub mod conventions;
pub mod generate;
pub mod glb;
pub mod retarget;
pub mod vrm;

use glam::{Mat4, Quat, Vec3};

/// A rest transform relative to the parent joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalTransform {
    /// Translation.
    pub translation: Vec3,
    /// Rotation.
    pub rotation: Quat,
    /// Scale.
    pub scale: Vec3,
}

impl LocalTransform {
    /// As a matrix.
    pub fn matrix(&self) -> Mat4 {
        Mat4::from_scale_rotation_translation(self.scale, self.rotation, self.translation)
    }
}

/// The joints of a skin: names, parents (within the skin), rest transforms relative to the parent joint
/// (or, for a root joint, to the scene).
#[derive(Clone, Debug, PartialEq)]
pub struct RigSkeleton {
    /// Joint names (the glTF node names; `joint<N>` where a node has none).
    pub names: Vec<String>,
    /// Parent joint of each joint (`None` for roots); parents may come after children in glTF order.
    pub parents: Vec<Option<usize>>,
    /// Rest transform of each joint relative to its parent joint (non-joint nodes in between folded in).
    pub rest: Vec<LocalTransform>,
    /// glTF node index of each joint.
    pub nodes: Vec<usize>,
    /// The transforms of the non-joint nodes between each joint and its parent joint (identity when the
    /// joint hangs directly below its parent joint): `rest = prefix × the node's own transform`.
    pub prefix: Vec<Mat4>,
    /// The humanoid bone map the file declares (VRM 0.x or 1.0), which retargeting uses instead of names.
    pub vrm: Option<vrm::VrmHumanoid>,
}

/// Why a rig could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}: {message}")]
pub struct RigError {
    /// The file.
    pub source_name: String,
    /// What is wrong.
    pub message: String,
}

/// Refuses what would make every later pose wrong: joints whose parents form a cycle (the world transforms
/// would recurse forever) and rest transforms that are not finite or scale a joint to nothing (its world
/// matrix has no inverse: every pose below it would be NaN).
fn check_joints(
    names: &[String],
    parents: &[Option<usize>],
    rest: &[LocalTransform],
) -> Result<(), String> {
    for start in 0..parents.len() {
        let mut k = start;
        for _ in 0..parents.len() {
            match parents[k] {
                Some(p) => k = p,
                None => break,
            }
        }
        if parents[k].is_some() {
            return Err(format!(
                "the joints form a cycle: `{}` is its own ancestor through `{}`",
                names[start], names[k]
            ));
        }
    }
    for (name, r) in names.iter().zip(rest) {
        let finite = r.translation.is_finite() && r.rotation.is_finite() && r.scale.is_finite();
        if !finite || r.scale.abs().min_element() < 1e-6 {
            return Err(format!(
                "joint `{name}` has a rest transform that is not finite or scales it to nothing \
                 (scale {}, translation {})",
                r.scale, r.translation
            ));
        }
    }
    Ok(())
}

impl RigSkeleton {
    /// Reads the first skin of a glTF (`.gltf` JSON or `.glb`); `source_name` names it in errors.
    pub fn from_gltf(bytes: &[u8], source_name: &str) -> Result<Self, RigError> {
        let err = |message: String| RigError {
            source_name: source_name.into(),
            message,
        };
        let doc =
            gltf::Gltf::from_slice(bytes).map_err(|e| err(format!("not a readable glTF: {e}")))?;
        let skin = doc
            .skins()
            .next()
            .ok_or_else(|| err("the file has no skin (a rig needs a skinned mesh)".into()))?;
        let joints: Vec<usize> = skin.joints().map(|n| n.index()).collect();
        if joints.is_empty() {
            return Err(err("the skin has no joints".into()));
        }
        let node_count = doc.nodes().len();
        let mut node_parent = vec![None; node_count];
        for n in doc.nodes() {
            for c in n.children() {
                node_parent[c.index()] = Some(n.index());
            }
        }
        let local: Vec<Mat4> = doc
            .nodes()
            .map(|n| Mat4::from_cols_array_2d(&n.transform().matrix()))
            .collect();
        let joint_of = |node: usize| joints.iter().position(|&j| j == node);
        let mut names = Vec::new();
        let mut parents = Vec::new();
        let mut rest = Vec::new();
        let mut prefix = Vec::new();
        for (k, &node) in joints.iter().enumerate() {
            let n = doc.nodes().nth(node).expect("joint nodes exist");
            names.push(n.name().map_or_else(|| format!("joint{k}"), str::to_string));
            // Walk up to the nearest joint ancestor, folding in the transforms of nodes in between.
            let mut m = local[node];
            let mut up = node_parent[node];
            let mut parent = None;
            let mut guard = 0;
            while let Some(p) = up {
                guard += 1;
                if guard > node_count {
                    return Err(err("the node hierarchy has a cycle".into()));
                }
                if let Some(pj) = joint_of(p) {
                    parent = Some(pj);
                    break;
                }
                m = local[p] * m;
                up = node_parent[p];
            }
            let (scale, rotation, translation) = m.to_scale_rotation_translation();
            prefix.push(m * local[node].inverse());
            parents.push(parent);
            rest.push(LocalTransform {
                translation,
                rotation,
                scale,
            });
        }
        check_joints(&names, &parents, &rest).map_err(err)?;
        let vrm = vrm::read_vrm_humanoid(bytes, node_count).map_err(err)?;
        Ok(Self {
            names,
            parents,
            rest,
            nodes: joints,
            prefix,
            vrm,
        })
    }

    /// Number of joints.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// True when there are no joints.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Joint indices with every parent before its children (joints caught in a cycle are left out).
    pub fn parents_first(&self) -> Vec<usize> {
        let mut order = Vec::with_capacity(self.len());
        let mut placed = vec![false; self.len()];
        while order.len() < self.len() {
            let before = order.len();
            for k in 0..self.len() {
                if !placed[k] && self.parents[k].is_none_or(|p| placed[p]) {
                    placed[k] = true;
                    order.push(k);
                }
            }
            if order.len() == before {
                break;
            }
        }
        order
    }

    /// The skeleton as a joint set (joint names and parents), e.g. to declare a sensor layout on it.
    pub fn joint_set(&self, name: &str) -> crate::skeleton::JointSet {
        crate::skeleton::JointSet {
            name: name.into(),
            names: self.names.clone(),
            parents: self.parents.clone(),
        }
    }

    /// Index of the joint called `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// World matrices for given local transforms (one per joint, in this skeleton's order).
    pub fn world(&self, local: &[LocalTransform]) -> Vec<Mat4> {
        let mut out: Vec<Option<Mat4>> = vec![None; self.len()];
        fn resolve(
            k: usize,
            sk: &RigSkeleton,
            local: &[LocalTransform],
            out: &mut Vec<Option<Mat4>>,
        ) -> Mat4 {
            if let Some(m) = out[k] {
                return m;
            }
            let m = match sk.parents[k] {
                Some(p) => resolve(p, sk, local, out) * local[k].matrix(),
                None => local[k].matrix(),
            };
            out[k] = Some(m);
            m
        }
        (0..self.len())
            .map(|k| resolve(k, self, local, &mut out))
            .collect()
    }

    /// World positions of the joints at rest.
    pub fn rest_positions(&self) -> Vec<Vec3> {
        self.world(&self.rest)
            .iter()
            .map(|m| m.w_axis.truncate())
            .collect()
    }
}

crate::error::message_error! {
    /// A rig or an animal's skeleton that cannot be used as asked: no humanoid bones the matcher knows, no four legs,
    /// a map that names bones it lacks. Its text names the rig and what was missing.
    RigMapError
}

impl From<crate::SettingError> for RigMapError {
    fn from(e: crate::SettingError) -> Self {
        e.message.into()
    }
}

impl From<crate::skeleton::LayoutError> for RigMapError {
    fn from(e: crate::skeleton::LayoutError) -> Self {
        e.message.into()
    }
}

#[cfg(test)]
mod hierarchy_tests {
    use super::*;

    fn rest(n: usize) -> Vec<LocalTransform> {
        vec![
            LocalTransform {
                translation: Vec3::Y,
                rotation: glam::Quat::IDENTITY,
                scale: Vec3::ONE,
            };
            n
        ]
    }

    #[test]
    fn cycles_and_degenerate_scales_are_refused_with_the_joints_name() {
        let names: Vec<String> = ["hips", "spine", "head"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert!(check_joints(&names, &[None, Some(0), Some(1)], &rest(3)).is_ok());
        let e = check_joints(&names, &[None, Some(2), Some(1)], &rest(3)).unwrap_err();
        assert!(e.contains("cycle") && e.contains("`spine`"), "{e}");
        let e = check_joints(&names, &[Some(0), Some(0), Some(1)], &rest(3)).unwrap_err();
        assert!(e.contains("`hips` is its own ancestor"), "{e}");
        let mut flat = rest(3);
        flat[2].scale = Vec3::new(1.0, 0.0, 1.0);
        let e = check_joints(&names, &[None, Some(0), Some(1)], &flat).unwrap_err();
        assert!(
            e.contains("`head`") && e.contains("scales it to nothing"),
            "{e}"
        );
        let mut nan = rest(3);
        nan[1].translation.x = f32::NAN;
        assert!(
            check_joints(&names, &[None, Some(0), Some(1)], &nan)
                .unwrap_err()
                .contains("`spine`")
        );
    }
}
