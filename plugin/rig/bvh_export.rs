//! A retargeted motion as BVH (for tools that read BVH rather than glTF).
//!
//! Each rig joint becomes a BVH joint (parents first) whose OFFSET is its rest translation and whose
//! `Zrotation Xrotation Yrotation` channels carry its full local rotation (BVH has no rest rotation);
//! joints whose translation the retargeter drives (the root, IK-placed ends) also get position channels.
//! Metres, as everywhere in the project. Joints with a non-unit scale cannot be written (BVH has none).

use super::{LocalTransform, RigSkeleton};
use crate::motion::bvh::{Bvh, BvhJoint, Channel};
use glam::{DVec3, EulerRot, Vec3};

/// The motion as a BVH document.
pub fn to_bvh(
    skeleton: &RigSkeleton,
    frames: &[Vec<LocalTransform>],
    translated: &[bool],
    fps: f64,
) -> Result<Bvh, String> {
    if let Some(k) = (0..skeleton.len())
        .find(|&k| (skeleton.rest[k].scale - Vec3::ONE).abs().max_element() > 1e-3)
    {
        return Err(format!(
            "joint `{}` is scaled ({}); BVH has no scale channels",
            skeleton.names[k], skeleton.rest[k].scale
        ));
    }
    // Depth-first, parents first: the order BVH text nests joints in (and lists their channels in).
    let mut order = Vec::new();
    let mut stack: Vec<usize> = (0..skeleton.len())
        .rev()
        .filter(|&k| skeleton.parents[k].is_none())
        .collect();
    while let Some(k) = stack.pop() {
        if order.contains(&k) {
            return Err("the joint hierarchy has a cycle".into());
        }
        order.push(k);
        stack.extend(
            (0..skeleton.len())
                .rev()
                .filter(|&c| skeleton.parents[c] == Some(k)),
        );
    }
    if order.len() != skeleton.len() {
        return Err("the joint hierarchy has a cycle".into());
    }
    let mut index = vec![0; skeleton.len()];
    let mut joints: Vec<BvhJoint> = Vec::new();
    let mut first_channel = 0;
    let rot = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
    let pos = [Channel::Xposition, Channel::Yposition, Channel::Zposition];
    // The rig joint behind each BVH joint (None for End Sites).
    let mut rig_joint: Vec<Option<usize>> = Vec::new();
    for &k in &order {
        let channels: Vec<Channel> = if translated[k] || skeleton.parents[k].is_none() {
            pos.iter().chain(rot.iter()).copied().collect()
        } else {
            rot.to_vec()
        };
        index[k] = joints.len();
        rig_joint.push(Some(k));
        let n = channels.len();
        joints.push(BvhJoint {
            name: skeleton.names[k].clone(),
            parent: skeleton.parents[k].map(|p| index[p]),
            offset: skeleton.rest[k].translation.as_dvec3(),
            channels,
            first_channel,
            end_site: false,
        });
        first_channel += n;
        let has_child = (0..skeleton.len()).any(|c| skeleton.parents[c] == Some(k));
        if !has_child {
            joints.push(BvhJoint {
                name: format!("{}.end", skeleton.names[k]),
                parent: Some(index[k]),
                offset: DVec3::new(0.0, 0.05, 0.0),
                channels: Vec::new(),
                first_channel,
                end_site: true,
            });
            rig_joint.push(None);
        }
    }
    let channel_count = first_channel;
    let mut values = Vec::with_capacity(frames.len() * channel_count);
    for f in frames {
        for (j, k) in joints.iter().zip(&rig_joint) {
            let Some(k) = *k else { continue };
            let l = f[k];
            if j.channels.len() == 6 {
                values.extend(l.translation.as_dvec3().to_array());
            }
            let (z, x, y) = l.rotation.as_dquat().to_euler(EulerRot::ZXY);
            values.extend([z.to_degrees(), x.to_degrees(), y.to_degrees()]);
        }
    }
    Ok(Bvh {
        joints,
        frame_time: 1.0 / fps,
        values,
        channel_count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::forward_kinematics;
    use crate::motion::demo::demo_bvh;
    use crate::motion::{ClipOptions, clip_from_bvh};
    use crate::rig::generate::humanoid;
    use crate::rig::retarget::{HumanoidMap, Retargeter};

    #[test]
    fn the_bvh_round_trips_to_the_rigs_own_joint_positions() {
        let bytes = humanoid().to_glb().unwrap();
        let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
        let rt = Retargeter::new(sk.clone(), HumanoidMap::for_rig(&sk, None, "h").unwrap());
        let clip =
            clip_from_bvh(&demo_bvh(2.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        let scale = rt.scale_for(clip.frame(0));
        let frames: Vec<Vec<LocalTransform>> = (0..clip.frame_count())
            .map(|f| rt.retarget(clip.frame(f), scale).local)
            .collect();
        let translated: Vec<bool> = (0..sk.len()).map(|k| rt.moves_translation(k)).collect();
        let bvh = to_bvh(&sk, &frames, &translated, clip.fps).unwrap();
        let back = Bvh::parse(&bvh.to_text(), "rt.bvh").unwrap();
        assert_eq!(back.frame_count(), frames.len());
        let poses = back.local_poses();
        let mut out = Vec::new();
        for (f, local) in frames.iter().enumerate() {
            forward_kinematics(&back.joints, &poses[f], &mut out);
            let want = rt.world_positions(local);
            for (k, name) in sk.names.iter().enumerate() {
                let b = back.joints.iter().position(|j| &j.name == name).unwrap();
                assert!(
                    (out[b].as_vec3() - want[k]).length() < 1e-3,
                    "frame {f} joint {name}"
                );
            }
        }
    }
}
