//! VRM humanoids: the bone map a VRM file declares for itself, so its bones are never guessed by name.
//!
//! - VRM 0.x: the glTF extension `VRM`, `humanoid.humanBones` an array of `{ "bone": NAME, "node": N }`;
//!   its models face −Z.
//! - VRM 1.0: the extension `VRMC_vrm`, `humanoid.humanBones` an object `{ NAME: { "node": N } }`; its
//!   models face +Z.
//!
//! Bone names are VRM's (`hips`, `leftUpperArm`, …). Retargeting finds the facing from the hips and the
//! spine, so both versions drive alike; the version is kept for reports.

use crate::skeleton::smpl;
use serde_json::Value;

/// Which VRM specification a file follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VrmVersion {
    /// VRM 0.x (extension `VRM`).
    V0,
    /// VRM 1.0 (extension `VRMC_vrm`).
    V1,
}

/// The humanoid a VRM file declares: its bones' glTF nodes by VRM bone name.
#[derive(Clone, Debug, PartialEq)]
pub struct VrmHumanoid {
    /// The specification.
    pub version: VrmVersion,
    /// `(VRM bone name, glTF node index)`, in file order.
    pub bones: Vec<(String, usize)>,
}

/// The SMPL joint each VRM bone carries (bones the retargeting does not drive, such as fingers, eyes and
/// the jaw, carry none).
pub fn smpl_joint(vrm_bone: &str) -> Option<usize> {
    Some(match vrm_bone {
        "hips" => smpl::PELVIS,
        "neck" => smpl::NECK,
        "head" => smpl::HEAD,
        "leftShoulder" => smpl::L_COLLAR,
        "rightShoulder" => smpl::R_COLLAR,
        "leftUpperArm" => smpl::L_SHOULDER,
        "rightUpperArm" => smpl::R_SHOULDER,
        "leftLowerArm" => smpl::L_ELBOW,
        "rightLowerArm" => smpl::R_ELBOW,
        "leftHand" => smpl::L_WRIST,
        "rightHand" => smpl::R_WRIST,
        "leftUpperLeg" => smpl::L_HIP,
        "rightUpperLeg" => smpl::R_HIP,
        "leftLowerLeg" => smpl::L_KNEE,
        "rightLowerLeg" => smpl::R_KNEE,
        "leftFoot" => smpl::L_ANKLE,
        "rightFoot" => smpl::R_ANKLE,
        "leftToes" => smpl::L_FOOT,
        "rightToes" => smpl::R_FOOT,
        _ => return None,
    })
}

/// The JSON document of a `.gltf` (the bytes themselves) or a `.glb` (its first chunk).
fn json_of(bytes: &[u8]) -> Result<Value, String> {
    let text = if bytes.starts_with(b"glTF") {
        let u32_at = |at: usize| -> Result<u32, String> {
            bytes
                .get(at..at + 4)
                .map(|b| u32::from_le_bytes(b.try_into().expect("four bytes")))
                .ok_or_else(|| format!("the GLB ends at byte {} inside its header", bytes.len()))
        };
        let len = u32_at(12)? as usize;
        if u32_at(16)? != 0x4E4F_534A {
            return Err("the GLB's first chunk (byte 16) is not JSON".into());
        }
        bytes
            .get(20..20 + len)
            .ok_or_else(|| format!("the GLB's JSON chunk of {len} bytes runs past its end"))?
    } else {
        bytes
    };
    serde_json::from_slice(text).map_err(|e| format!("the glTF JSON does not parse: {e}"))
}

/// The humanoid a VRM file declares, `None` for a glTF without one. A declaration that is there but
/// malformed (a bone without a node, a node that does not exist) is an error naming the bone.
pub fn read_vrm_humanoid(bytes: &[u8], node_count: usize) -> Result<Option<VrmHumanoid>, String> {
    let doc = json_of(bytes)?;
    let node_of = |name: &str, v: &Value| -> Result<usize, String> {
        let n = v
            .get("node")
            .and_then(Value::as_u64)
            .ok_or_else(|| format!("VRM bone `{name}` has no node index"))?
            as usize;
        if n >= node_count {
            return Err(format!(
                "VRM bone `{name}` names node {n}; the file has {node_count} nodes"
            ));
        }
        Ok(n)
    };
    let ext = doc.get("extensions");
    if let Some(bones) = ext
        .and_then(|e| e.get("VRMC_vrm"))
        .and_then(|v| v.get("humanoid"))
        .and_then(|h| h.get("humanBones"))
    {
        let obj = bones
            .as_object()
            .ok_or("VRMC_vrm humanoid.humanBones is not an object")?;
        let bones = obj
            .iter()
            .map(|(name, v)| Ok((name.clone(), node_of(name, v)?)))
            .collect::<Result<Vec<_>, String>>()?;
        return Ok(Some(VrmHumanoid {
            version: VrmVersion::V1,
            bones,
        }));
    }
    if let Some(bones) = ext
        .and_then(|e| e.get("VRM"))
        .and_then(|v| v.get("humanoid"))
        .and_then(|h| h.get("humanBones"))
    {
        let list = bones
            .as_array()
            .ok_or("VRM humanoid.humanBones is not an array")?;
        let bones = list
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let name = v
                    .get("bone")
                    .and_then(Value::as_str)
                    .ok_or_else(|| format!("VRM humanBones[{i}] has no bone name"))?;
                Ok((name.to_string(), node_of(name, v)?))
            })
            .collect::<Result<Vec<_>, String>>()?;
        return Ok(Some(VrmHumanoid {
            version: VrmVersion::V0,
            bones,
        }));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_versions_are_read_and_bad_declarations_named() {
        let v1 = br#"{"asset":{"version":"2.0"},"extensions":{"VRMC_vrm":{"humanoid":{"humanBones":{"hips":{"node":0},"head":{"node":2}}}}}}"#;
        let h = read_vrm_humanoid(v1, 3).unwrap().unwrap();
        assert_eq!(h.version, VrmVersion::V1);
        assert_eq!(h.bones, vec![("head".into(), 2), ("hips".into(), 0)]);
        let v0 =
            br#"{"extensions":{"VRM":{"humanoid":{"humanBones":[{"bone":"hips","node":1}]}}}}"#;
        let h = read_vrm_humanoid(v0, 3).unwrap().unwrap();
        assert_eq!(h.version, VrmVersion::V0);
        assert_eq!(h.bones, vec![("hips".into(), 1)]);
        assert_eq!(read_vrm_humanoid(br#"{"asset":{}}"#, 3).unwrap(), None);
        let e = read_vrm_humanoid(
            br#"{"extensions":{"VRM":{"humanoid":{"humanBones":[{"bone":"head","node":9}]}}}}"#,
            3,
        )
        .unwrap_err();
        assert!(e.contains("`head`") && e.contains("node 9"), "{e}");
        let e = read_vrm_humanoid(b"glTF\x02\0\0\0", 3).unwrap_err();
        assert!(e.contains("header"), "{e}");
    }
}
