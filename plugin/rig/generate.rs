//! The project's own rigs (`assets/rigs/*.glb`): a humanoid, a camel-like and a donkey-like quadruped.
//!
//! Each rig is a joint hierarchy in a rest pose (metres, Y up, facing +Z, the character's left on +X, the
//! floor at y = 0) and a low-poly body: one box per bone, from the joint to the mean of its children (or
//! to a given tip), rigidly skinned to that joint and coloured per body part (vertex colours). Rest
//! rotations are identity, so a joint's local translation is the offset from its parent.
//! `wip-mocap rigs --out assets/rigs` writes them.

use super::glb::GlbBuilder;
use glam::{Mat4, Vec3};
use gltf::json;
use json::validation::Checked;
use std::collections::BTreeMap;

/// One bone of a generated rig.
#[derive(Clone, Debug, PartialEq)]
pub struct BoneSpec {
    /// Joint name.
    pub name: &'static str,
    /// Parent bone index (earlier in the list), `None` for the root.
    pub parent: Option<usize>,
    /// Joint position at rest, world space.
    pub head: Vec3,
    /// Where the box of a bone without children ends.
    pub tip: Option<Vec3>,
    /// Half-thickness of the box.
    pub radius: f32,
    /// Linear RGB colour.
    pub color: [f32; 3],
}

/// A generated rig.
#[derive(Clone, Debug, PartialEq)]
pub struct RigSpec {
    /// Rig name (the file stem).
    pub name: &'static str,
    /// Its bones, parents first.
    pub bones: Vec<BoneSpec>,
}

const SKIN: [f32; 3] = [0.85, 0.62, 0.48];
const SHIRT: [f32; 3] = [0.12, 0.35, 0.75];
const TROUSERS: [f32; 3] = [0.18, 0.18, 0.22];
const SHOES: [f32; 3] = [0.55, 0.12, 0.08];
const CAMEL: [f32; 3] = [0.78, 0.6, 0.35];
const CAMEL_DARK: [f32; 3] = [0.55, 0.4, 0.22];
const DONKEY: [f32; 3] = [0.45, 0.42, 0.4];
const DONKEY_LIGHT: [f32; 3] = [0.75, 0.72, 0.7];
const HOOF: [f32; 3] = [0.12, 0.1, 0.08];

fn bone(
    name: &'static str,
    parent: Option<usize>,
    head: [f32; 3],
    tip: Option<[f32; 3]>,
    radius: f32,
    color: [f32; 3],
) -> BoneSpec {
    BoneSpec {
        name,
        parent,
        head: Vec3::from_array(head),
        tip: tip.map(Vec3::from_array),
        radius,
        color,
    }
}

/// A 1.75 m humanoid in a T-pose with Mixamo-style bone names (`Hips`, `Spine`, `LeftArm`, …).
pub fn humanoid() -> RigSpec {
    let mut b = vec![
        bone("Hips", None, [0.0, 0.95, 0.0], None, 0.12, TROUSERS),
        bone("Spine", Some(0), [0.0, 1.05, 0.0], None, 0.13, SHIRT),
        bone("Spine1", Some(1), [0.0, 1.18, 0.0], None, 0.14, SHIRT),
        bone("Spine2", Some(2), [0.0, 1.32, 0.0], None, 0.15, SHIRT),
        bone("Neck", Some(3), [0.0, 1.5, 0.0], None, 0.05, SKIN),
        bone(
            "Head",
            Some(4),
            [0.0, 1.6, 0.02],
            Some([0.0, 1.8, 0.02]),
            0.1,
            SKIN,
        ),
    ];
    for (side, x) in [("Left", 1.0f32), ("Right", -1.0)] {
        let names: [&'static str; 8] = if side == "Left" {
            [
                "LeftShoulder",
                "LeftArm",
                "LeftForeArm",
                "LeftHand",
                "LeftUpLeg",
                "LeftLeg",
                "LeftFoot",
                "LeftToeBase",
            ]
        } else {
            [
                "RightShoulder",
                "RightArm",
                "RightForeArm",
                "RightHand",
                "RightUpLeg",
                "RightLeg",
                "RightFoot",
                "RightToeBase",
            ]
        };
        let s = b.len();
        b.push(bone(
            names[0],
            Some(3),
            [0.06 * x, 1.45, 0.0],
            None,
            0.05,
            SHIRT,
        ));
        b.push(bone(
            names[1],
            Some(s),
            [0.18 * x, 1.45, 0.0],
            None,
            0.05,
            SHIRT,
        ));
        b.push(bone(
            names[2],
            Some(s + 1),
            [0.46 * x, 1.45, 0.0],
            None,
            0.04,
            SKIN,
        ));
        b.push(bone(
            names[3],
            Some(s + 2),
            [0.72 * x, 1.45, 0.0],
            Some([0.88 * x, 1.45, 0.0]),
            0.035,
            SKIN,
        ));
        b.push(bone(
            names[4],
            Some(0),
            [0.09 * x, 0.9, 0.0],
            None,
            0.075,
            TROUSERS,
        ));
        b.push(bone(
            names[5],
            Some(s + 4),
            [0.09 * x, 0.5, 0.0],
            None,
            0.06,
            TROUSERS,
        ));
        b.push(bone(
            names[6],
            Some(s + 5),
            [0.09 * x, 0.09, 0.0],
            None,
            0.05,
            SHOES,
        ));
        b.push(bone(
            names[7],
            Some(s + 6),
            [0.09 * x, 0.03, 0.13],
            Some([0.09 * x, 0.03, 0.2]),
            0.04,
            SHOES,
        ));
    }
    RigSpec {
        name: "humanoid",
        bones: b,
    }
}

/// Proportions and colours of a generated quadruped.
struct Quadruped {
    name: &'static str,
    /// Height of the withers, metres.
    withers_h: f32,
    /// Pelvis-to-withers length, metres.
    body: f32,
    /// Neck length, metres.
    neck: f32,
    /// Hump height, metres (0 for none).
    hump: f32,
    coat: [f32; 3],
    belly: [f32; 3],
    ears: bool,
}

/// Shared quadruped topology: pelvis, spine, withers, neck, head, tail, four 4-joint legs.
fn quadruped(q: Quadruped) -> RigSpec {
    let Quadruped {
        name,
        withers_h,
        body,
        neck,
        hump,
        coat,
        belly,
        ears,
    } = q;
    let back = withers_h - 0.05;
    let rear_z = -body / 2.0;
    let front_z = body / 2.0;
    let mut b = vec![
        bone(
            "Pelvis",
            None,
            [0.0, back, rear_z],
            None,
            0.2 * body / 1.2,
            coat,
        ),
        bone(
            "Spine",
            Some(0),
            [0.0, back + hump * 0.6, 0.0],
            None,
            0.24 * body / 1.2 + hump * 0.5,
            coat,
        ),
        bone(
            "Withers",
            Some(1),
            [0.0, withers_h + hump * 0.2, front_z * 0.8],
            None,
            0.2 * body / 1.2,
            coat,
        ),
        bone(
            "Neck1",
            Some(2),
            [0.0, withers_h + 0.05, front_z + 0.1],
            None,
            0.09,
            coat,
        ),
        bone(
            "Neck2",
            Some(3),
            [0.0, withers_h + neck * 0.45, front_z + neck * 0.55],
            None,
            0.08,
            coat,
        ),
        bone(
            "Head",
            Some(4),
            [0.0, withers_h + neck * 0.8, front_z + neck * 0.75],
            Some([0.0, withers_h + neck * 0.65, front_z + neck * 0.75 + 0.45]),
            0.09,
            belly,
        ),
        bone(
            "Tail1",
            Some(0),
            [0.0, back - 0.02, rear_z - 0.12],
            None,
            0.04,
            coat,
        ),
        bone(
            "Tail2",
            Some(6),
            [0.0, back - 0.3, rear_z - 0.2],
            Some([0.0, back - 0.6, rear_z - 0.22]),
            0.03,
            belly,
        ),
    ];
    if ears {
        b.push(bone(
            "EarL",
            Some(5),
            [0.06, withers_h + neck * 0.85, front_z + neck * 0.75],
            Some([0.12, withers_h + neck * 0.85 + 0.25, front_z + neck * 0.7]),
            0.025,
            coat,
        ));
        b.push(bone(
            "EarR",
            Some(5),
            [-0.06, withers_h + neck * 0.85, front_z + neck * 0.75],
            Some([-0.12, withers_h + neck * 0.85 + 0.25, front_z + neck * 0.7]),
            0.025,
            coat,
        ));
    }
    let half_w = 0.11 + 0.08 * body / 1.2;
    let leg_r = 0.045 + 0.02 * withers_h / 1.9;
    for (front, z, parent) in [(true, front_z * 0.8, 2usize), (false, rear_z, 0usize)] {
        for (x, left) in [(half_w, true), (-half_w, false)] {
            let names: [&'static str; 4] = match (front, left) {
                (true, true) => [
                    "FrontLeftShoulder",
                    "FrontLeftElbow",
                    "FrontLeftFetlock",
                    "FrontLeftHoof",
                ],
                (true, false) => [
                    "FrontRightShoulder",
                    "FrontRightElbow",
                    "FrontRightFetlock",
                    "FrontRightHoof",
                ],
                (false, true) => [
                    "RearLeftHip",
                    "RearLeftStifle",
                    "RearLeftHock",
                    "RearLeftHoof",
                ],
                (false, false) => [
                    "RearRightHip",
                    "RearRightStifle",
                    "RearRightHock",
                    "RearRightHoof",
                ],
            };
            let s = b.len();
            let top = back - 0.15;
            // Front: elbow below the shoulder; rear: the stifle forward, the hock back (a quadruped's
            // reversed-looking rear leg).
            let (mid_z, low_z) = if front {
                (z + 0.03, z)
            } else {
                (z + 0.12, z - 0.1)
            };
            b.push(bone(
                names[0],
                Some(parent),
                [x, top, z],
                None,
                leg_r * 1.5,
                coat,
            ));
            b.push(bone(
                names[1],
                Some(s),
                [x, top - 0.45 * withers_h * 0.7, mid_z],
                None,
                leg_r,
                coat,
            ));
            b.push(bone(
                names[2],
                Some(s + 1),
                [x, 0.12 * withers_h, low_z],
                None,
                leg_r * 0.7,
                belly,
            ));
            b.push(bone(
                names[3],
                Some(s + 2),
                [x, 0.035, low_z + 0.04],
                Some([x, 0.035, low_z + 0.14]),
                0.035,
                HOOF,
            ));
        }
    }
    RigSpec { name, bones: b }
}

/// A camel-like rig: tall (withers 1.85 m), long-legged, long curved neck, a hump.
pub fn camel() -> RigSpec {
    quadruped(Quadruped {
        name: "camel",
        withers_h: 1.85,
        body: 1.5,
        neck: 0.95,
        hump: 0.3,
        coat: CAMEL,
        belly: CAMEL_DARK,
        ears: false,
    })
}

/// A donkey-like rig: withers 1.1 m, short neck, long ears.
pub fn donkey() -> RigSpec {
    quadruped(Quadruped {
        name: "donkey",
        withers_h: 1.1,
        body: 1.0,
        neck: 0.5,
        hump: 0.0,
        coat: DONKEY,
        belly: DONKEY_LIGHT,
        ears: true,
    })
}

/// Every generated rig.
pub fn all() -> Vec<RigSpec> {
    vec![humanoid(), camel(), donkey()]
}

impl RigSpec {
    /// The rig's skeleton, as [`super::RigSkeleton::from_gltf`] reads it from [`Self::to_glb`]'s file
    /// (joint `k` is bone `k`; rest rotations identity, translations the offsets from the parent).
    pub fn skeleton(&self) -> super::RigSkeleton {
        super::RigSkeleton {
            names: self.bones.iter().map(|b| b.name.to_string()).collect(),
            parents: self.bones.iter().map(|b| b.parent).collect(),
            rest: self
                .bones
                .iter()
                .map(|b| super::LocalTransform {
                    translation: b.head - b.parent.map_or(Vec3::ZERO, |p| self.bones[p].head),
                    rotation: glam::Quat::IDENTITY,
                    scale: Vec3::ONE,
                })
                .collect(),
            nodes: (0..self.bones.len()).collect(),
            prefix: vec![Mat4::IDENTITY; self.bones.len()],
            vrm: None,
        }
    }

    /// Where each bone's box ends.
    fn tails(&self) -> Vec<Vec3> {
        let mut sum: BTreeMap<usize, (Vec3, u32)> = BTreeMap::new();
        for b in &self.bones {
            if let Some(p) = b.parent {
                let e = sum.entry(p).or_insert((Vec3::ZERO, 0));
                e.0 += b.head;
                e.1 += 1;
            }
        }
        self.bones
            .iter()
            .enumerate()
            .map(|(k, b)| {
                b.tip.unwrap_or_else(|| match sum.get(&k) {
                    Some((s, n)) => *s / *n as f32,
                    None => b.head + Vec3::Y * 0.05,
                })
            })
            .collect()
    }

    /// The rig as GLB bytes.
    pub fn to_glb(&self) -> Result<Vec<u8>, String> {
        self.to_glb_with(serde_json::Map::new())
    }

    /// The rig as GLB bytes with top-level glTF extensions (name → JSON; a VRM declaration, say).
    pub fn to_glb_with(
        &self,
        extensions: serde_json::Map<String, serde_json::Value>,
    ) -> Result<Vec<u8>, String> {
        let tails = self.tails();
        let (mut pos, mut nrm, mut col, mut jnt, mut wgt, mut idx) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::<u16>::new(),
        );
        for (k, b) in self.bones.iter().enumerate() {
            let (a, t) = (b.head, tails[k]);
            let axis = (t - a).normalize_or(Vec3::Y);
            let side = axis.any_orthonormal_vector();
            let up = axis.cross(side);
            let r = b.radius;
            let corner = |end: Vec3, s: f32, u: f32| end + side * (s * r) + up * (u * r);
            let c = [
                corner(a, -1.0, -1.0),
                corner(a, 1.0, -1.0),
                corner(a, 1.0, 1.0),
                corner(a, -1.0, 1.0),
                corner(t, -1.0, -1.0),
                corner(t, 1.0, -1.0),
                corner(t, 1.0, 1.0),
                corner(t, -1.0, 1.0),
            ];
            let centre = (a + t) / 2.0;
            for face in [
                [0, 1, 2, 3],
                [4, 5, 6, 7],
                [0, 1, 5, 4],
                [1, 2, 6, 5],
                [2, 3, 7, 6],
                [3, 0, 4, 7],
            ] {
                let mut f = face.map(|i| c[i]);
                let fc = (f[0] + f[1] + f[2] + f[3]) / 4.0;
                let mut n = (f[1] - f[0]).cross(f[2] - f[0]).normalize_or(Vec3::Y);
                if n.dot(fc - centre) < 0.0 {
                    f.reverse();
                    n = -n;
                }
                let base = (pos.len() / 3) as u16;
                for p in f {
                    pos.extend_from_slice(&p.to_array());
                    nrm.extend_from_slice(&n.to_array());
                    col.extend_from_slice(&[b.color[0], b.color[1], b.color[2], 1.0]);
                    jnt.extend_from_slice(&[k as u16, 0, 0, 0]);
                    wgt.extend_from_slice(&[1.0, 0.0, 0.0, 0.0]);
                }
                idx.extend_from_slice(&[base, base + 1, base + 2, base, base + 2, base + 3]);
            }
        }
        if pos.len() / 3 > u16::MAX as usize {
            return Err(format!(
                "{}: too many vertices for 16-bit indices",
                self.name
            ));
        }
        let mut g = GlbBuilder::new();
        g.extensions = extensions;
        use json::accessor::Type;
        use json::buffer::Target;
        let a_pos = g.floats(&pos, Type::Vec3, true, Some(Target::ArrayBuffer));
        let a_nrm = g.floats(&nrm, Type::Vec3, false, Some(Target::ArrayBuffer));
        let a_col = g.floats(&col, Type::Vec4, false, Some(Target::ArrayBuffer));
        let a_jnt = g.u16s(&jnt, Type::Vec4, Some(Target::ArrayBuffer));
        let a_wgt = g.floats(&wgt, Type::Vec4, false, Some(Target::ArrayBuffer));
        let a_idx = g.u16s(&idx, Type::Scalar, Some(Target::ElementArrayBuffer));
        let ibm: Vec<f32> = self
            .bones
            .iter()
            .flat_map(|b| Mat4::from_translation(b.head).inverse().to_cols_array())
            .collect();
        let a_ibm = g.floats(&ibm, Type::Mat4, false, None);
        let material = g.root.push(json::Material {
            name: Some("vertex colour".into()),
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(0.8),
                ..Default::default()
            },
            ..Default::default()
        });
        use json::mesh::Semantic;
        let attributes = [
            (Semantic::Positions, a_pos),
            (Semantic::Normals, a_nrm),
            (Semantic::Colors(0), a_col),
            (Semantic::Joints(0), a_jnt),
            (Semantic::Weights(0), a_wgt),
        ]
        .into_iter()
        .map(|(s, a)| (Checked::Valid(s), a))
        .collect();
        let mesh = g.root.push(json::Mesh {
            extensions: None,
            extras: Default::default(),
            name: Some(format!("{} body", self.name)),
            primitives: vec![json::mesh::Primitive {
                attributes,
                extensions: None,
                extras: Default::default(),
                indices: Some(a_idx),
                material: Some(material),
                mode: Checked::Valid(json::mesh::Mode::Triangles),
                targets: None,
            }],
            weights: None,
        });
        // Joint nodes first (node k = bone k), then the mesh node.
        let children: Vec<Vec<json::Index<json::Node>>> = (0..self.bones.len())
            .map(|k| {
                self.bones
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.parent == Some(k))
                    .map(|(i, _)| json::Index::new(i as u32))
                    .collect()
            })
            .collect();
        for (k, b) in self.bones.iter().enumerate() {
            let offset = b.head - b.parent.map_or(Vec3::ZERO, |p| self.bones[p].head);
            g.root.push(json::Node {
                name: Some(b.name.into()),
                translation: Some(offset.to_array()),
                children: (!children[k].is_empty()).then(|| children[k].clone()),
                ..Default::default()
            });
        }
        let skin = g.root.push(json::Skin {
            extensions: None,
            extras: Default::default(),
            inverse_bind_matrices: Some(a_ibm),
            joints: (0..self.bones.len())
                .map(|k| json::Index::new(k as u32))
                .collect(),
            name: Some(format!("{} skin", self.name)),
            skeleton: Some(json::Index::new(0)),
        });
        let mesh_node = g.root.push(json::Node {
            name: Some(format!("{} body", self.name)),
            mesh: Some(mesh),
            skin: Some(skin),
            ..Default::default()
        });
        let scene = g.root.push(json::Scene {
            extensions: None,
            extras: Default::default(),
            name: Some(self.name.into()),
            nodes: vec![json::Index::new(0), mesh_node],
        });
        g.root.scene = Some(scene);
        g.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigSkeleton;

    #[test]
    fn skeleton_is_what_the_file_reads_back_as() {
        for spec in all() {
            let read = RigSkeleton::from_gltf(&spec.to_glb().unwrap(), spec.name).unwrap();
            let direct = spec.skeleton();
            assert_eq!(direct.names, read.names, "{}", spec.name);
            assert_eq!(direct.parents, read.parents, "{}", spec.name);
            assert_eq!(direct.nodes, read.nodes, "{}", spec.name);
            for (a, b) in direct.rest.iter().zip(&read.rest) {
                assert!(
                    (a.translation - b.translation).length() < 1e-6,
                    "{}",
                    spec.name
                );
                assert!(a.rotation.angle_between(b.rotation) < 1e-6, "{}", spec.name);
            }
        }
    }

    #[test]
    fn every_rig_reimports_with_its_joints_and_rest_pose() {
        for spec in all() {
            let bytes = spec.to_glb().unwrap();
            let sk = RigSkeleton::from_gltf(&bytes, spec.name).unwrap();
            assert_eq!(sk.len(), spec.bones.len(), "{}", spec.name);
            let rest = sk.rest_positions();
            for (k, b) in spec.bones.iter().enumerate() {
                assert_eq!(sk.names[k], b.name);
                assert_eq!(sk.parents[k], b.parent);
                assert!(
                    (rest[k] - b.head).length() < 1e-5,
                    "{} {}",
                    spec.name,
                    b.name
                );
            }
            // Feet (or hooves) stand on the floor, nothing below it.
            let doc = gltf::Gltf::from_slice(&bytes).unwrap();
            let mesh = doc.meshes().next().unwrap();
            let bb = mesh.primitives().next().unwrap().bounding_box();
            assert!(
                bb.min[1] > -0.05 && bb.min[1] < 0.05,
                "{}: lowest point {}",
                spec.name,
                bb.min[1]
            );
        }
    }

    #[test]
    fn the_committed_rigs_are_what_the_generator_writes() {
        for spec in all() {
            let path = format!(
                "{}/assets/rigs/{}.glb",
                env!("CARGO_MANIFEST_DIR"),
                spec.name
            );
            let committed = std::fs::read(&path).expect("committed rig");
            assert!(
                committed == spec.to_glb().unwrap(),
                "{path} is stale: run `wip-mocap rigs --out assets/rigs`"
            );
        }
    }

    #[test]
    fn a_file_without_a_skin_is_refused_by_name() {
        let e =
            RigSkeleton::from_gltf(b"{\"asset\":{\"version\":\"2.0\"}}", "plain.gltf").unwrap_err();
        assert!(
            e.to_string().contains("plain.gltf") && e.to_string().contains("no skin"),
            "{e}"
        );
        let e = RigSkeleton::from_gltf(b"garbage", "x.glb").unwrap_err();
        assert!(e.to_string().contains("not a readable glTF"), "{e}");
    }
}
