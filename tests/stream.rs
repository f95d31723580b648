//! Streaming out: what `PoseStreamer` and `wip-mocap stream` put on the wire, read back with a decoder of
//! this file's own (OSC 1.0 as the specification lays it out, not the encoder's types), and checked for
//! addresses, argument types, the bone set, unit quaternions, Unity's frame and timing.

use glam::{DVec3, Quat, Vec3};
use std::collections::BTreeSet;
use std::net::UdpSocket;
use std::time::Duration;
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::motion::{ClipOptions, clip_from_bvh};
use wip_mocap::skeleton::smpl;
use wip_mocap::solve::Pose;
use wip_mocap::stream::{PoseStreamer, Pushed, StreamSettings, VrchatTracker, VrchatTrackers};

/// One OSC argument.
#[derive(Clone, Debug, PartialEq)]
enum Arg {
    I(i32),
    F(f32),
    S(String),
}

/// One OSC message.
#[derive(Clone, Debug)]
struct Msg {
    addr: String,
    args: Vec<Arg>,
}

/// A NUL-terminated string padded to four bytes, from `at`; returns it and the offset after it.
fn osc_string(b: &[u8], at: usize) -> (String, usize) {
    let end = at + b[at..].iter().position(|&c| c == 0).expect("string ends");
    let s = std::str::from_utf8(&b[at..end]).expect("utf-8").to_string();
    (s, (end + 4) & !3)
}

fn be32(b: &[u8], at: usize) -> [u8; 4] {
    b[at..at + 4].try_into().unwrap()
}

fn decode_message(b: &[u8]) -> Msg {
    let (addr, mut at) = osc_string(b, 0);
    assert!(addr.starts_with('/'), "address {addr:?}");
    let (tags, next) = osc_string(b, at);
    at = next;
    assert!(tags.starts_with(','), "type tags {tags:?}");
    let mut args = Vec::new();
    for t in tags[1..].chars() {
        match t {
            'i' => {
                args.push(Arg::I(i32::from_be_bytes(be32(b, at))));
                at += 4;
            }
            'f' => {
                args.push(Arg::F(f32::from_be_bytes(be32(b, at))));
                at += 4;
            }
            's' => {
                let (s, next) = osc_string(b, at);
                args.push(Arg::S(s));
                at = next;
            }
            other => panic!("unexpected type tag {other}"),
        }
    }
    assert_eq!(at, b.len(), "{addr}: trailing bytes");
    Msg { addr, args }
}

/// A bundle's messages (nested bundles flattened), with its time tag.
fn decode_bundle(b: &[u8]) -> (u64, Vec<Msg>) {
    assert_eq!(&b[..8], b"#bundle\0", "not a bundle");
    let tag = u64::from_be_bytes(b[8..16].try_into().unwrap());
    let mut at = 16;
    let mut out = Vec::new();
    while at < b.len() {
        let n = u32::from_be_bytes(be32(b, at)) as usize;
        at += 4;
        let element = &b[at..at + n];
        if element.starts_with(b"#bundle") {
            out.extend(decode_bundle(element).1);
        } else {
            out.push(decode_message(element));
        }
        at += n;
    }
    assert_eq!(at, b.len());
    (tag, out)
}

fn floats(args: &[Arg]) -> Vec<f32> {
    args.iter()
        .map(|a| match a {
            Arg::F(f) => *f,
            other => panic!("expected a float, got {other:?}"),
        })
        .collect()
}

fn receiver() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    s
}

/// What has arrived so far, without waiting (read between sends, so the socket's buffer never fills).
fn take_now(s: &UdpSocket, into: &mut Vec<Vec<u8>>) {
    s.set_nonblocking(true).unwrap();
    let mut buf = vec![0u8; 65536];
    while let Ok(n) = s.recv(&mut buf) {
        into.push(buf[..n].to_vec());
    }
    s.set_nonblocking(false).unwrap();
}

fn drain(s: &UdpSocket) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut buf = vec![0u8; 65536];
    while let Ok(n) = s.recv(&mut buf) {
        out.push(buf[..n].to_vec());
        s.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
    }
    out
}

fn demo_poses(seconds: f64) -> Vec<Pose> {
    let clip = clip_from_bvh(
        &demo_bvh(seconds),
        "demo",
        "<demo>",
        &ClipOptions::default(),
    )
    .unwrap();
    (0..clip.frame_count())
        .map(|f| Pose {
            t: f as f64 / clip.fps,
            joints: clip.frame(f).to_vec(),
            valid: vec![true; 24],
            confidence: 1.0,
            world_anchored: true,
            stance: Vec::new(),
        })
        .collect()
}

const BONES: [&str; 22] = [
    "Hips",
    "Spine",
    "Chest",
    "UpperChest",
    "Neck",
    "Head",
    "LeftShoulder",
    "LeftUpperArm",
    "LeftLowerArm",
    "LeftHand",
    "RightShoulder",
    "RightUpperArm",
    "RightLowerArm",
    "RightHand",
    "LeftUpperLeg",
    "LeftLowerLeg",
    "LeftFoot",
    "LeftToes",
    "RightUpperLeg",
    "RightLowerLeg",
    "RightFoot",
    "RightToes",
];

/// Unity's parent of each bone above (by name), to chain local rotations into world ones here.
fn unity_parent(bone: &str) -> Option<&'static str> {
    Some(match bone {
        "Hips" => return None,
        "Spine" | "LeftUpperLeg" | "RightUpperLeg" => "Hips",
        "Chest" => "Spine",
        "UpperChest" => "Chest",
        "Neck" | "LeftShoulder" | "RightShoulder" => "UpperChest",
        "Head" => "Neck",
        "LeftUpperArm" => "LeftShoulder",
        "LeftLowerArm" => "LeftUpperArm",
        "LeftHand" => "LeftLowerArm",
        "RightUpperArm" => "RightShoulder",
        "RightLowerArm" => "RightUpperArm",
        "RightHand" => "RightLowerArm",
        "LeftLowerLeg" => "LeftUpperLeg",
        "LeftFoot" => "LeftLowerLeg",
        "LeftToes" => "LeftFoot",
        "RightLowerLeg" => "RightUpperLeg",
        "RightFoot" => "RightLowerLeg",
        "RightToes" => "RightFoot",
        other => panic!("unknown bone {other}"),
    })
}

/// A project-frame position in Unity's frame, written out here rather than taken from the library.
fn unity(p: DVec3) -> Vec3 {
    Vec3::new(-p.x as f32, p.y as f32, p.z as f32)
}

#[test]
fn vmc_bundles_carry_every_bone_as_unit_rotations_in_unitys_frame() {
    let vmc = receiver();
    let mut streamer = PoseStreamer::new(&StreamSettings {
        vmc: Some(vmc.local_addr().unwrap()),
        rate_hz: 60.0,
        ..Default::default()
    })
    .unwrap();
    let poses = demo_poses(2.0);
    let mut got = Vec::new();
    for p in &poses {
        assert_eq!(streamer.push(p.t, Some(p)), Pushed::Sent);
        take_now(&vmc, &mut got);
    }
    got.extend(drain(&vmc));
    assert_eq!(
        got.len(),
        poses.len(),
        "one bundle per 30 Hz frame under a 60 Hz cap"
    );
    let stats = streamer.stats();
    assert_eq!(stats.frames_sent, poses.len() as u64);
    assert_eq!(stats.vmc.as_ref().unwrap().failed, 0);

    let mut last_t = -1.0f32;
    let mut worst_forearm = 0.0f32;
    let mut worst_shin = 0.0f32;
    for (f, datagram) in got.iter().enumerate() {
        let (tag, msgs) = decode_bundle(datagram);
        assert_eq!(tag, 1, "time tag: immediately");
        let ok: Vec<&Msg> = msgs.iter().filter(|m| m.addr == "/VMC/Ext/OK").collect();
        assert_eq!(ok.len(), 1);
        assert_eq!(ok[0].args, vec![Arg::I(1), Arg::I(3), Arg::I(0), Arg::I(1)]);
        let t: Vec<&Msg> = msgs.iter().filter(|m| m.addr == "/VMC/Ext/T").collect();
        assert_eq!(t.len(), 1);
        let t = floats(&t[0].args);
        assert_eq!(t.len(), 1);
        // The stream's clock: 1/30 s per frame from 0.
        assert!(
            (t[0] - f as f32 / 30.0).abs() < 1e-4,
            "frame {f}: T = {}",
            t[0]
        );
        assert!(t[0] > last_t);
        last_t = t[0];
        let root: Vec<&Msg> = msgs
            .iter()
            .filter(|m| m.addr == "/VMC/Ext/Root/Pos")
            .collect();
        assert_eq!(root.len(), 1);
        assert_eq!(root[0].args[0], Arg::S("root".into()));
        assert_eq!(floats(&root[0].args[1..]).len(), 7);

        let mut names = BTreeSet::new();
        let mut local = std::collections::HashMap::new();
        let mut hips = Vec3::ZERO;
        for m in msgs.iter().filter(|m| m.addr == "/VMC/Ext/Bone/Pos") {
            let Arg::S(name) = &m.args[0] else {
                panic!("bone name first: {:?}", m.args)
            };
            let v = floats(&m.args[1..]);
            assert_eq!(v.len(), 7, "{name}");
            assert!(v.iter().all(|x| x.is_finite()));
            let q = Quat::from_xyzw(v[3], v[4], v[5], v[6]);
            assert!(
                (q.length() - 1.0).abs() < 1e-4,
                "{name}: |q| = {}",
                q.length()
            );
            assert!(names.insert(name.clone()), "{name} twice");
            local.insert(name.clone(), q);
            if name == "Hips" {
                hips = Vec3::new(v[0], v[1], v[2]);
            }
        }
        assert_eq!(names, BONES.iter().map(|s| s.to_string()).collect());
        assert!(
            hips.y > 0.6 && hips.y < 1.2,
            "frame {f}: hips at {hips} (a standing body's height)"
        );
        // Chained into world rotations in Unity's frame, the T-pose's bone directions (Unity: the left arm
        // points along −X, legs down) must turn onto the subject's own limbs, mirrored into Unity's frame.
        let world = |bone: &str| {
            let mut q = local[bone];
            let mut p = unity_parent(bone);
            while let Some(parent) = p {
                q = local[parent] * q;
                p = unity_parent(parent);
            }
            q
        };
        let j = &poses[f].joints;
        let forearm = (unity(j[smpl::L_WRIST]) - unity(j[smpl::L_ELBOW])).normalize();
        worst_forearm = worst_forearm.max(
            (world("LeftLowerArm") * Vec3::NEG_X)
                .angle_between(forearm)
                .to_degrees(),
        );
        let shin = (unity(j[smpl::R_ANKLE]) - unity(j[smpl::R_KNEE])).normalize();
        worst_shin = worst_shin.max(
            (world("RightLowerLeg") * Vec3::NEG_Y)
                .angle_between(shin)
                .to_degrees(),
        );
    }
    assert!(worst_forearm < 15.0, "left forearm off by {worst_forearm}°");
    assert!(worst_shin < 15.0, "right shin off by {worst_shin}°");
}

#[test]
fn vrchat_trackers_sit_on_the_subjects_joints() {
    let vr = receiver();
    let mut streamer = PoseStreamer::new(&StreamSettings {
        vrchat: Some(vr.local_addr().unwrap()),
        vrchat_trackers: VrchatTrackers {
            trackers: VrchatTracker::parse_list("hip,feet,elbows").unwrap(),
            head: true,
        },
        ..Default::default()
    })
    .unwrap();
    let poses = demo_poses(1.0);
    let mut raw = Vec::new();
    for p in &poses {
        streamer.push(p.t, Some(p));
        take_now(&vr, &mut raw);
    }
    raw.extend(drain(&vr));
    let got: Vec<Msg> = raw.iter().map(|d| decode_message(d)).collect();
    // Five trackers and the head, a position and a rotation each, per frame.
    assert_eq!(got.len(), poses.len() * 12);
    let expected: BTreeSet<String> = ["1", "3", "4", "7", "8", "head"]
        .iter()
        .flat_map(|n| ["position", "rotation"].map(|k| format!("/tracking/trackers/{n}/{k}")))
        .collect();
    let seen: BTreeSet<String> = got.iter().map(|m| m.addr.clone()).collect();
    assert_eq!(seen, expected);
    for (f, frame) in got.chunks(12).enumerate() {
        let j = &poses[f].joints;
        for m in frame {
            let v = floats(&m.args);
            assert_eq!(v.len(), 3, "{}", m.addr);
            assert!(v.iter().all(|x| x.is_finite()));
            let joint = match m.addr.as_str() {
                "/tracking/trackers/1/position" => smpl::PELVIS,
                "/tracking/trackers/3/position" => smpl::L_ANKLE,
                "/tracking/trackers/4/position" => smpl::R_ANKLE,
                "/tracking/trackers/7/position" => smpl::L_ELBOW,
                "/tracking/trackers/8/position" => smpl::R_ELBOW,
                "/tracking/trackers/head/position" => smpl::HEAD,
                _ => {
                    // Euler angles in degrees.
                    assert!(v.iter().all(|a| a.abs() <= 360.0), "{}: {v:?}", m.addr);
                    continue;
                }
            };
            let p = Vec3::new(v[0], v[1], v[2]);
            assert!((p - unity(j[joint])).length() < 1e-5, "{}: {p}", m.addr);
        }
    }
}

#[test]
fn the_rate_cap_thins_frames_and_lost_tracking_is_said() {
    let vmc = receiver();
    let mut streamer = PoseStreamer::new(&StreamSettings {
        vmc: Some(vmc.local_addr().unwrap()),
        rate_hz: 10.0,
        ..Default::default()
    })
    .unwrap();
    let poses = demo_poses(3.0);
    let mut got = Vec::new();
    let mut sent = 0;
    for p in &poses {
        sent += usize::from(streamer.push(p.t, Some(p)) == Pushed::Sent);
        take_now(&vmc, &mut got);
    }
    got.extend(drain(&vmc));
    // A 10 Hz cap on 30 Hz poses: every third.
    assert_eq!(sent, poses.len().div_ceil(3));
    assert_eq!(got.len(), sent);
    let times: Vec<f32> = got
        .iter()
        .map(|d| {
            let (_, m) = decode_bundle(d);
            floats(&m.iter().find(|m| m.addr == "/VMC/Ext/T").unwrap().args)[0]
        })
        .collect();
    for w in times.windows(2) {
        assert!((w[1] - w[0] - 0.1).abs() < 1e-3, "{w:?}");
    }

    // No pose: tracking 0, no bones.
    assert_eq!(streamer.push(10.0, None), Pushed::Lost);
    let got = drain(&vmc);
    assert_eq!(got.len(), 1);
    let (_, msgs) = decode_bundle(&got[0]);
    let ok = msgs.iter().find(|m| m.addr == "/VMC/Ext/OK").unwrap();
    assert_eq!(ok.args[3], Arg::I(0));
    assert!(!msgs.iter().any(|m| m.addr == "/VMC/Ext/Bone/Pos"));

    // A pose of the sites only cannot drive a humanoid: refused, counted, sent as lost.
    let mut sparse = poses[0].clone();
    sparse.valid[smpl::R_KNEE] = false;
    assert_eq!(streamer.push(11.0, Some(&sparse)), Pushed::Lost);
    let s = streamer.stats();
    assert_eq!(s.poses_refused, 1);
    assert!(s.last_refusal.unwrap().contains("r_knee"));
}

#[test]
fn a_receiver_that_is_not_listening_is_counted_not_fatal() {
    // A port nobody listens on: bind one, learn its number, close it.
    let port = receiver().local_addr().unwrap();
    let mut streamer = PoseStreamer::new(&StreamSettings {
        vmc: Some(port),
        ..Default::default()
    })
    .unwrap();
    let poses = demo_poses(0.5);
    for p in &poses {
        streamer.push(p.t, Some(p));
    }
    let s = streamer.stats();
    let vmc = s.vmc.unwrap();
    let n = poses.len() as u64;
    assert_eq!(s.frames_sent, n);
    // Linux reports the refusal of one datagram on the next send; either way every frame is accounted for.
    assert_eq!(vmc.datagrams + vmc.failed, n, "{vmc:?}");
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "streams the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn the_stream_command_sends_both_protocols_and_reports_what_it_sent() {
    use std::process::Command;
    let (vmc, vr) = (receiver(), receiver());
    let (vmc_addr, vr_addr) = (vmc.local_addr().unwrap(), vr.local_addr().unwrap());
    // Read while the command runs, so no datagram waits in a full socket buffer.
    let collect = |s: UdpSocket| {
        std::thread::spawn(move || {
            s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
            let mut out = Vec::new();
            let mut buf = vec![0u8; 65536];
            while let Ok(n) = s.recv(&mut buf) {
                out.push(buf[..n].to_vec());
                // Once data flows, a second of silence means the command has stopped.
                s.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
            }
            out
        })
    };
    let (vmc_rx, vr_rx) = (collect(vmc), collect(vr));
    let o = Command::new(env!("CARGO_BIN_EXE_wip-mocap"))
        .args([
            "stream",
            "--source",
            "sim://demo?noise=paper",
            "--vmc",
            &vmc_addr.to_string(),
            "--vrchat",
            &vr_addr.to_string(),
            "--seconds",
            "4",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    assert!(err.contains("frames/s sent"), "no running report: {err}");
    let bundles = vmc_rx.join().unwrap();
    let trackers = vr_rx.join().unwrap();
    // What it says it sent is what arrived (loopback loses nothing at this rate).
    let sent: u64 = err
        .split("stopped after ")
        .nth(1)
        .and_then(|r| r.split(": ").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no summary: {err}"));
    assert!(sent >= 10, "only {sent} frames in 4 s: {err}");
    let tracked: Vec<_> = bundles
        .iter()
        .map(|b| decode_bundle(b).1)
        .filter(|m| m.iter().any(|m| m.addr == "/VMC/Ext/Bone/Pos"))
        .collect();
    assert_eq!(tracked.len() as u64, sent, "{err}");
    for msgs in &tracked {
        assert_eq!(
            msgs.iter()
                .filter(|m| m.addr == "/VMC/Ext/Bone/Pos")
                .count(),
            22
        );
    }
    // Hip, feet and head by default: eight messages per frame.
    assert_eq!(trackers.len() as u64, 8 * sent, "{err}");
    for d in &trackers {
        let m = decode_message(d);
        assert!(m.addr.starts_with("/tracking/trackers/"), "{}", m.addr);
        assert_eq!(floats(&m.args).len(), 3);
    }
}

#[test]
fn the_stream_command_refuses_what_it_cannot_do() {
    use std::process::Command;
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_wip-mocap"))
            .arg("stream")
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = run(&["--source", "sim://demo"]);
    assert!(e.contains("--vmc") && e.contains("--vrchat"), "{e}");
    let e = run(&["--source", "sim://demo", "--vmc", "127.0.0.1:99999"]);
    assert!(e.contains("127.0.0.1:99999"), "{e}");
    let e = run(&["--source", "sim://demo", "--vmc", "--solver", "track"]);
    assert!(e.contains("full-body"), "{e}");
    let e = run(&[
        "--source",
        "sim://demo",
        "--vrchat",
        "--vrchat-trackers",
        "tail",
    ]);
    assert!(e.contains("`tail`"), "{e}");
}
