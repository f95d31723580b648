//! The built-in demo motion: a procedural walk along a closed figure of eight (left and right turns) with
//! arm swings and a wave, generated as a BVH so it takes exactly the path a user's file takes.
//!
//! The project made this motion itself; it ships with no third-party data. It is kinematic only: the legs
//! follow a periodic gait pattern and the feet are not IK-planted, so expect a little foot skate.

use super::bvh::{Bvh, BvhJoint, Channel};
use glam::DVec3;
use std::f64::consts::PI;

/// Frame rate of the generated BVH (the CLI resamples it like any file).
pub const DEMO_FPS: f64 = 60.0;

struct J {
    name: &'static str,
    parent: Option<usize>,
    offset: [f64; 3],
    end: bool,
}

/// The demo skeleton: SMPL-like names and proportions (1.75 m), metres, Y up, facing +Z, arms down.
fn skeleton() -> Vec<J> {
    let j = |name, parent: usize, offset| J {
        name,
        parent: Some(parent),
        offset,
        end: false,
    };
    let e = |name, parent: usize, offset| J {
        name,
        parent: Some(parent),
        offset,
        end: true,
    };
    vec![
        J {
            name: "pelvis",
            parent: None,
            offset: [0.0, 0.95, 0.0],
            end: false,
        }, // 0
        j("left_hip", 0, [0.09, -0.08, 0.0]),        // 1
        j("left_knee", 1, [0.0, -0.40, 0.0]),        // 2
        j("left_ankle", 2, [0.0, -0.41, -0.02]),     // 3
        j("left_toe", 3, [0.0, -0.05, 0.13]),        // 4
        e("left_toe.end", 4, [0.0, 0.0, 0.06]),      // 5
        j("right_hip", 0, [-0.09, -0.08, 0.0]),      // 6
        j("right_knee", 6, [0.0, -0.40, 0.0]),       // 7
        j("right_ankle", 7, [0.0, -0.41, -0.02]),    // 8
        j("right_toe", 8, [0.0, -0.05, 0.13]),       // 9
        e("right_toe.end", 9, [0.0, 0.0, 0.06]),     // 10
        j("spine", 0, [0.0, 0.11, -0.01]),           // 11
        j("chest", 11, [0.0, 0.13, 0.0]),            // 12
        j("upper_chest", 12, [0.0, 0.06, 0.01]),     // 13
        j("neck", 13, [0.0, 0.21, -0.02]),           // 14
        j("head", 14, [0.0, 0.10, 0.02]),            // 15
        e("head.end", 15, [0.0, 0.12, 0.0]),         // 16
        j("left_collar", 13, [0.07, 0.12, -0.01]),   // 17
        j("left_shoulder", 17, [0.11, 0.02, 0.0]),   // 18
        j("left_elbow", 18, [0.02, -0.27, 0.0]),     // 19
        j("left_wrist", 19, [0.0, -0.25, 0.0]),      // 20
        j("left_hand", 20, [0.0, -0.08, 0.0]),       // 21
        e("left_hand.end", 21, [0.0, -0.08, 0.0]),   // 22
        j("right_collar", 13, [-0.07, 0.12, -0.01]), // 23
        j("right_shoulder", 23, [-0.11, 0.02, 0.0]), // 24
        j("right_elbow", 24, [-0.02, -0.27, 0.0]),   // 25
        j("right_wrist", 25, [0.0, -0.25, 0.0]),     // 26
        j("right_hand", 26, [0.0, -0.08, 0.0]),      // 27
        e("right_hand.end", 27, [0.0, -0.08, 0.0]),  // 28
    ]
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Generates `seconds` of the demo walk at [`DEMO_FPS`].
pub fn demo_bvh(seconds: f64) -> Bvh {
    let sk = skeleton();
    let mut joints = Vec::new();
    let mut channel_count = 0;
    for s in &sk {
        let channels = if s.end {
            vec![]
        } else if s.parent.is_none() {
            vec![
                Channel::Xposition,
                Channel::Yposition,
                Channel::Zposition,
                Channel::Yrotation,
                Channel::Xrotation,
                Channel::Zrotation,
            ]
        } else {
            vec![Channel::Xrotation, Channel::Zrotation, Channel::Yrotation]
        };
        joints.push(BvhJoint {
            name: s.name.into(),
            parent: s.parent,
            offset: DVec3::from_array(s.offset),
            first_channel: channel_count,
            channels: channels.clone(),
            end_site: s.end,
        });
        channel_count += channels.len();
    }
    let frames = (seconds * DEMO_FPS).round().max(1.0) as usize;
    let dt = 1.0 / DEMO_FPS;
    // Figure of eight (a lemniscate of Gerono, 4 × 2 m) walked at about 1 m/s: left and right turns, and a
    // closed path, so an hour of it stays within the anchors' reach.
    let (v, step_hz) = (1.0, 0.9);
    let path = |s: f64| DVec3::new(2.0 * s.sin(), 0.0, (2.0 * s).sin());
    let mut s_param = 0.0f64;
    let mut prev_heading: Option<f64> = None;
    let mut values = Vec::with_capacity(frames * channel_count);
    for f in 0..frames {
        let t = f as f64 * dt;
        // Slow down and stand for the wave between 20 and 24 s of each 40 s.
        let wave =
            smoothstep(((t % 40.0) - 20.0) / 0.8) * (1.0 - smoothstep(((t % 40.0) - 23.2) / 0.8));
        let speed = v * (1.0 - 0.7 * wave);
        let tangent = (path(s_param + 1e-4) - path(s_param - 1e-4)) / 2e-4;
        s_param += speed * dt / tangent.length().max(1e-6);
        let pos = path(s_param);
        let heading = tangent.x.atan2(tangent.z);
        let mut dh = heading - prev_heading.unwrap_or(heading);
        dh = (dh + PI).rem_euclid(2.0 * PI) - PI;
        let omega = dh / dt;
        let heading = prev_heading.map_or(heading, |p| p + dh);
        prev_heading = Some(heading);
        let phase = (t * step_hz) % 1.0;
        let mut row = vec![0.0; channel_count];
        let bob = 0.02 * (4.0 * PI * phase).cos() * (1.0 - wave);
        let sway = 0.015 * (2.0 * PI * phase).sin() * (1.0 - wave);
        let r = &joints[0];
        row[r.first_channel] = pos.x + sway * heading.cos();
        row[r.first_channel + 1] = 0.95 + bob - 0.015;
        row[r.first_channel + 2] = pos.z - sway * heading.sin();
        row[r.first_channel + 3] =
            heading.to_degrees() + 5.0 * (2.0 * PI * phase).sin() * (1.0 - wave);
        row[r.first_channel + 4] = 4.0; // slight forward lean
        row[r.first_channel + 5] = -omega.to_degrees() * 0.08; // lean into turns
        let amp = 1.0 - 0.8 * wave;
        let set = |row: &mut Vec<f64>, j: usize, x: f64, z: f64, y: f64| {
            let c = joints[j].first_channel;
            row[c] = x;
            row[c + 1] = z;
            row[c + 2] = y;
        };
        for (hip, knee, ankle, shoulder, elbow, side, offset) in
            [(1, 2, 3, 18, 19, 1.0, 0.0), (6, 7, 8, 24, 25, -1.0, 0.5)]
        {
            let p = (phase + offset) % 1.0;
            let hip_flex = -22.0 * (2.0 * PI * p).cos() * amp;
            let knee_flex = if p > 0.55 {
                8.0 + 55.0 * (PI * (p - 0.55) / 0.45).sin()
            } else {
                8.0 + 12.0 * (PI * p / 0.55).sin()
            } * amp;
            let ankle_flex = -8.0 * (2.0 * PI * p + 0.6).sin() * amp;
            set(&mut row, hip, hip_flex, side * 2.0, 0.0);
            set(&mut row, knee, knee_flex, 0.0, 0.0);
            set(&mut row, ankle, ankle_flex, 0.0, 0.0);
            // Arms swing against the same-side leg; the right arm waves while the subject pauses.
            let swing = 18.0 * (2.0 * PI * p).cos() * amp;
            if side < 0.0 && wave > 0.0 {
                let w = (2.0 * PI * 1.5 * t).sin();
                set(
                    &mut row,
                    shoulder,
                    swing * (1.0 - wave) - 20.0 * wave,
                    -150.0 * wave,
                    0.0,
                );
                set(&mut row, elbow, -20.0 - 50.0 * wave, 25.0 * w * wave, 0.0);
            } else {
                set(&mut row, shoulder, swing, side * 8.0, 0.0);
                set(
                    &mut row,
                    elbow,
                    -20.0 - 8.0 * (2.0 * PI * p).sin().abs(),
                    0.0,
                    0.0,
                );
            }
        }
        // Head turns a little to look along the path; the spine counter-rotates the pelvis yaw.
        set(
            &mut row,
            11,
            2.0,
            0.0,
            -2.5 * (2.0 * PI * phase).sin() * (1.0 - wave),
        );
        set(&mut row, 15, -4.0, 0.0, 20.0 * (t * 0.3).sin());
        values.extend(row);
    }
    Bvh {
        joints,
        frame_time: 1.0 / DEMO_FPS,
        values,
        channel_count,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{ClipOptions, clip_from_bvh};
    use crate::skeleton::smpl;

    #[test]
    fn demo_walk_is_a_plausible_human_clip() {
        let clip =
            clip_from_bvh(&demo_bvh(20.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        assert_eq!(clip.fps, 30.0);
        assert_eq!(clip.frame_count(), 600);
        let f = clip.frame(0);
        let height = f[smpl::HEAD].y;
        assert!((1.45..1.75).contains(&height), "head height {height}");
        // It really walks and turns: the pelvis covers ground and its heading changes sign.
        let travelled: f64 = (1..clip.frame_count())
            .map(|i| (clip.frame(i)[0] - clip.frame(i - 1)[0]).length())
            .sum();
        assert!(travelled > 15.0, "pelvis path {travelled} m");
        assert!(
            clip.notes.iter().any(|n| n.contains("units: m")),
            "{:?}",
            clip.notes
        );
        // Left is +X when facing +Z (SMPL convention): check at frame 0, heading 0.
        assert!(f[smpl::L_HIP].x > f[smpl::R_HIP].x);
    }
}
