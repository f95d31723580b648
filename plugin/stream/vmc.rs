//! The VMC protocol (Virtual Motion Capture, version 2.x/3.x): OSC over UDP to VTuber tools and engines.
//!
//! One OSC bundle per frame, as a performer (sender) writes it for a marionette (receiver):
//!
//! | address | arguments |
//! |---|---|
//! | `/VMC/Ext/OK` | `i` loaded (1), `i` calibration state (3: calibrated), `i` calibration mode (0: normal), `i` tracking (1: tracked, 0: lost) |
//! | `/VMC/Ext/T` | `f` seconds since the stream began |
//! | `/VMC/Ext/Root/Pos` | `s` `"root"`, `f` ×3 position, `f` ×4 rotation (x, y, z, w): the world origin |
//! | `/VMC/Ext/Bone/Pos` | `s` bone (`HumanBodyBones` name), `f` ×3 local position, `f` ×4 local rotation, once per [`HumanBone`] |
//!
//! Positions and rotations are in Unity's frame (left-handed, Y up, metres; [`super::to_unity_position`]);
//! each rotation is the bone's rotation relative to its parent's, away from a T-pose, which a receiver
//! applies to a normalised humanoid (VRM). The hips carry the body's world position at the reference
//! humanoid's size. While tracking is lost only `OK` (tracking 0) and `T` are sent, so receivers keep the
//! last pose and can show the state.

use super::humanoid::{HumanBone, HumanoidFrame};
use super::{to_unity_position, to_unity_rotation};
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

/// The port VMC receivers (marionettes) listen on by default.
pub const VMC_DEFAULT_PORT: u16 = 39539;

/// OSC's "immediately" time tag: receivers apply the bundle on arrival.
const IMMEDIATELY: OscTime = OscTime {
    seconds: 0,
    fractional: 1,
};

fn message(addr: &str, args: Vec<OscType>) -> OscPacket {
    OscPacket::Message(OscMessage {
        addr: addr.to_string(),
        args,
    })
}

fn transform_args(name: &str, p: glam::Vec3, q: glam::Quat) -> Vec<OscType> {
    let mut args = vec![OscType::String(name.to_string())];
    args.extend(
        [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
            .into_iter()
            .map(OscType::Float),
    );
    args
}

/// The datagram for one frame: `frame` the pose (`None` while tracking is lost), `time_s` the stream's time.
pub fn vmc_bundle(frame: Option<&HumanoidFrame>, time_s: f32) -> Vec<u8> {
    let tracked = i32::from(frame.is_some());
    let mut content = vec![
        message(
            "/VMC/Ext/OK",
            vec![
                OscType::Int(1),
                OscType::Int(3),
                OscType::Int(0),
                OscType::Int(tracked),
            ],
        ),
        message("/VMC/Ext/T", vec![OscType::Float(time_s)]),
    ];
    if let Some(frame) = frame {
        content.push(message(
            "/VMC/Ext/Root/Pos",
            transform_args("root", glam::Vec3::ZERO, glam::Quat::IDENTITY),
        ));
        for bone in HumanBone::ALL {
            let l = frame.local(bone);
            content.push(message(
                "/VMC/Ext/Bone/Pos",
                transform_args(
                    bone.unity_name(),
                    to_unity_position(l.position),
                    to_unity_rotation(l.rotation),
                ),
            ));
        }
    }
    rosc::encoder::encode(&OscPacket::Bundle(OscBundle {
        timetag: IMMEDIATELY,
        content,
    }))
    .expect("encoding into a Vec cannot fail")
}
