//! Writes a rig with a retargeted motion as a glTF animation (`.glb`), playable in any glTF viewer.

use super::glb::GlbBuilder;
use super::{LocalTransform, RigSkeleton};
use gltf::json;
use json::validation::Checked;

/// The input rig with its animations replaced by one animation, `name`, of `frames` (one local
/// transform per skeleton joint per frame) at `fps`: a rotation channel for every joint, and a translation
/// channel for the joints in `translated` (the root and any IK-placed ends). The rig must be a `.glb` with
/// its buffer embedded.
pub fn animated_glb(
    rig: &[u8],
    source_name: &str,
    skeleton: &RigSkeleton,
    frames: &[Vec<LocalTransform>],
    translated: &[bool],
    fps: f64,
    name: &str,
) -> Result<Vec<u8>, String> {
    let err = |m: String| format!("{source_name}: {m}");
    let glb =
        gltf::binary::Glb::from_slice(rig).map_err(|e| err(format!("not a GLB file: {e}")))?;
    let root: json::Root = json::deserialize::from_slice(&glb.json)
        .map_err(|e| err(format!("unreadable glTF JSON: {e}")))?;
    if root.buffers.len() != 1 || root.buffers[0].uri.is_some() {
        return Err(err(
            "the rig must keep its one buffer inside the .glb (external buffers are not supported)"
                .into(),
        ));
    }
    if frames.is_empty() {
        return Err(err("no frames to write".into()));
    }
    let bin = glb.bin.map(|b| b.into_owned()).unwrap_or_default();
    let mut g = GlbBuilder::from_parts(root, bin);
    g.root.animations.clear();
    use json::accessor::Type;
    let times: Vec<f32> = (0..frames.len()).map(|f| (f as f64 / fps) as f32).collect();
    let input = g.floats(&times, Type::Scalar, true, None);
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    for (k, &node) in skeleton.nodes.iter().enumerate() {
        let rot: Vec<f32> = frames
            .iter()
            .flat_map(|f| f[k].rotation.normalize().to_array())
            .collect();
        let mut paths = vec![(
            json::animation::Property::Rotation,
            g.floats(&rot, Type::Vec4, false, None),
        )];
        if translated.get(k).copied().unwrap_or(false) {
            let tr: Vec<f32> = frames
                .iter()
                .flat_map(|f| f[k].translation.to_array())
                .collect();
            paths.push((
                json::animation::Property::Translation,
                g.floats(&tr, Type::Vec3, false, None),
            ));
        }
        for (path, output) in paths {
            samplers.push(json::animation::Sampler {
                extensions: None,
                extras: Default::default(),
                input,
                interpolation: Checked::Valid(json::animation::Interpolation::Linear),
                output,
            });
            channels.push(json::animation::Channel {
                sampler: json::Index::new((samplers.len() - 1) as u32),
                target: json::animation::Target {
                    extensions: None,
                    extras: Default::default(),
                    node: json::Index::new(node as u32),
                    path: Checked::Valid(path),
                },
                extensions: None,
                extras: Default::default(),
            });
        }
    }
    g.root.push(json::Animation {
        extensions: None,
        extras: Default::default(),
        channels,
        name: Some(name.into()),
        samplers,
    });
    g.finish()
}
