//! VRChat's OSC trackers: body trackers for VRChat's calibrated full-body IK.
//!
//! Each tracker `N` (1–8) gets `/tracking/trackers/N/position` and `/tracking/trackers/N/rotation`, three
//! floats each: world position in Unity's frame (left-handed, Y up, metres, at the performer's real size)
//! and rotation as Unity Euler angles in degrees (applied Z, then X, then Y). `/tracking/trackers/head/…`
//! lets VRChat align the sender's space with its own. One OSC message per datagram. Positions are on the
//! subject's own joints; rotations come from the reference humanoid ([`super::humanoid`]).

use super::humanoid::{HumanBone, HumanoidFrame, tracker_joint};
use super::{to_unity_position, to_unity_rotation};
use rosc::{OscMessage, OscPacket, OscType};

/// The port VRChat listens for OSC on by default.
pub const VRCHAT_DEFAULT_PORT: u16 = 9000;

/// A body tracker VRChat accepts; its number (the address's `N`) is fixed per body part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VrchatTracker {
    /// Tracker 1, on the pelvis.
    Hip,
    /// Tracker 2, on the upper chest.
    Chest,
    /// Tracker 3, on the left ankle.
    LeftFoot,
    /// Tracker 4, on the right ankle.
    RightFoot,
    /// Tracker 5, on the left knee.
    LeftKnee,
    /// Tracker 6, on the right knee.
    RightKnee,
    /// Tracker 7, on the left elbow.
    LeftElbow,
    /// Tracker 8, on the right elbow.
    RightElbow,
}

impl VrchatTracker {
    /// Every tracker, in number order.
    pub const ALL: [VrchatTracker; 8] = [
        VrchatTracker::Hip,
        VrchatTracker::Chest,
        VrchatTracker::LeftFoot,
        VrchatTracker::RightFoot,
        VrchatTracker::LeftKnee,
        VrchatTracker::RightKnee,
        VrchatTracker::LeftElbow,
        VrchatTracker::RightElbow,
    ];

    /// Its number in the OSC address (1–8).
    pub fn number(self) -> u8 {
        self as u8 + 1
    }

    /// The bone whose rotation it carries and whose joint it sits on.
    pub fn bone(self) -> HumanBone {
        match self {
            VrchatTracker::Hip => HumanBone::Hips,
            VrchatTracker::Chest => HumanBone::UpperChest,
            VrchatTracker::LeftFoot => HumanBone::LeftFoot,
            VrchatTracker::RightFoot => HumanBone::RightFoot,
            VrchatTracker::LeftKnee => HumanBone::LeftLowerLeg,
            VrchatTracker::RightKnee => HumanBone::RightLowerLeg,
            VrchatTracker::LeftElbow => HumanBone::LeftLowerArm,
            VrchatTracker::RightElbow => HumanBone::RightLowerArm,
        }
    }

    /// Parses a list such as `hip,feet` or `all`: names `hip`, `chest`, `feet`, `knees`, `elbows`, or one
    /// side's `left_foot`, `right_knee`, …
    pub fn parse_list(text: &str) -> Result<Vec<VrchatTracker>, crate::SettingError> {
        use VrchatTracker::*;
        let mut out = Vec::new();
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let add: &[VrchatTracker] = match item {
                "all" => &Self::ALL,
                "hip" | "hips" => &[Hip],
                "chest" => &[Chest],
                "feet" => &[LeftFoot, RightFoot],
                "knees" => &[LeftKnee, RightKnee],
                "elbows" => &[LeftElbow, RightElbow],
                "left_foot" => &[LeftFoot],
                "right_foot" => &[RightFoot],
                "left_knee" => &[LeftKnee],
                "right_knee" => &[RightKnee],
                "left_elbow" => &[LeftElbow],
                "right_elbow" => &[RightElbow],
                other => {
                    return Err(format!(
                        "unknown VRChat tracker `{other}`: expected all, hip, chest, feet, knees, elbows, or left_/right_ foot, knee, elbow"
                    ).into());
                }
            };
            for t in add {
                if !out.contains(t) {
                    out.push(*t);
                }
            }
        }
        if out.is_empty() {
            return Err("no VRChat tracker named".into());
        }
        out.sort_by_key(|t| t.number());
        Ok(out)
    }
}

/// Which trackers a VRChat stream sends.
#[derive(Clone, Debug, PartialEq)]
pub struct VrchatTrackers {
    /// The body trackers (VRChat recommends few where positions are noisy: hip and feet by default).
    pub trackers: Vec<VrchatTracker>,
    /// Whether to send the head for aligning the spaces.
    pub head: bool,
}

impl Default for VrchatTrackers {
    fn default() -> Self {
        Self {
            trackers: vec![
                VrchatTracker::Hip,
                VrchatTracker::LeftFoot,
                VrchatTracker::RightFoot,
            ],
            head: true,
        }
    }
}

/// Unity Euler angles in degrees (x, y, z) of a rotation already in Unity's frame.
pub fn unity_euler_degrees(q: glam::Quat) -> [f32; 3] {
    // Unity applies z, then x, then y: R = Ry(y) · Rx(x) · Rz(z), whose matrix has −sin x at row 1,
    // column 2; y and z follow from the rest of that column and that row.
    let m = glam::Mat3::from_quat(q.normalize());
    let x = (-m.z_axis.y).clamp(-1.0, 1.0).asin();
    let y = m.z_axis.x.atan2(m.z_axis.z);
    let z = m.x_axis.y.atan2(m.y_axis.y);
    [x.to_degrees(), y.to_degrees(), z.to_degrees()]
}

fn vec3_message(addr: String, v: [f32; 3]) -> Vec<u8> {
    rosc::encoder::encode(&OscPacket::Message(OscMessage {
        addr,
        args: v.into_iter().map(OscType::Float).collect(),
    }))
    .expect("encoding into a Vec cannot fail")
}

impl VrchatTrackers {
    /// The datagrams for one frame (position then rotation of each tracker, then the head's).
    pub fn datagrams(&self, frame: &HumanoidFrame) -> Vec<Vec<u8>> {
        let mut out = Vec::with_capacity(2 * self.trackers.len() + 2);
        let mut push = |name: String, bone: HumanBone| {
            let p = to_unity_position(frame.joints[tracker_joint(bone)]);
            let r = unity_euler_degrees(to_unity_rotation(frame.world(bone).rotation));
            out.push(vec3_message(
                format!("/tracking/trackers/{name}/position"),
                p.to_array(),
            ));
            out.push(vec3_message(
                format!("/tracking/trackers/{name}/rotation"),
                r,
            ));
        };
        for t in &self.trackers {
            push(t.number().to_string(), t.bone());
        }
        if self.head {
            push("head".to_string(), HumanBone::Head);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{EulerRot, Quat};

    #[test]
    fn euler_angles_rebuild_the_rotation_in_unitys_order() {
        for (i, q) in [
            Quat::from_rotation_y(0.7),
            Quat::from_euler(EulerRot::XYZ, 0.3, -1.1, 0.4),
            Quat::from_axis_angle(glam::Vec3::new(1.0, 2.0, -0.5).normalize(), 2.0),
        ]
        .into_iter()
        .enumerate()
        {
            let [x, y, z] = unity_euler_degrees(q);
            let back = Quat::from_rotation_y(y.to_radians())
                * Quat::from_rotation_x(x.to_radians())
                * Quat::from_rotation_z(z.to_radians());
            assert!(back.dot(q).abs() > 1.0 - 1e-5, "case {i}: {back} vs {q}");
        }
    }

    #[test]
    fn tracker_lists_parse_and_name_what_is_wrong() {
        assert_eq!(
            VrchatTracker::parse_list("feet, hip").unwrap(),
            vec![
                VrchatTracker::Hip,
                VrchatTracker::LeftFoot,
                VrchatTracker::RightFoot
            ]
        );
        assert_eq!(VrchatTracker::parse_list("all").unwrap().len(), 8);
        let e = VrchatTracker::parse_list("hip,tail").unwrap_err();
        assert!(e.to_string().contains("`tail`"), "{e}");
        assert!(VrchatTracker::parse_list(" , ").is_err());
    }
}
