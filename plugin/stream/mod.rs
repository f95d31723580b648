//! Live poses out of the process: the VMC protocol and VRChat's OSC trackers, over UDP.
//!
//! - [`humanoid`]: bone rotations from joint positions, through the same retargeting and IK as every rig
//!   ([`ReferenceHumanoid`] → [`HumanoidFrame`]);
//! - [`vmc`]: one VMC bundle per frame (`/VMC/Ext/OK`, `/T`, `/Root/Pos`, `/Bone/Pos` per bone);
//! - [`vrchat`]: `/tracking/trackers/N/position` and `/rotation` per body tracker, and the head;
//! - [`PoseStreamer`]: both, to the addresses the user names, at a capped rate, counting what it sent and
//!   what failed (a receiver that is not listening yet is counted, never fatal).
//!
//! Coordinates: the project's world is right-handed with Y up; the receivers' (Unity's) is left-handed with
//! Y up, both in metres. A performer facing +Z with the left hand on +X is, in Unity, facing +Z with the
//! left hand on −X: positions flip X ([`to_unity_position`]) and rotations flip the Y and Z parts of their
//! quaternion ([`to_unity_rotation`]). OSC packets are encoded by the `rosc` crate.

pub mod humanoid;
pub mod vmc;
pub mod vrchat;

pub use humanoid::{BoneTransform, HumanBone, HumanoidFrame, ReferenceHumanoid};
pub use vmc::{VMC_DEFAULT_PORT, vmc_bundle};
pub use vrchat::{VRCHAT_DEFAULT_PORT, VrchatTracker, VrchatTrackers};

use crate::solve::Pose;
use glam::{Quat, Vec3};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

/// Why a stream could not start, or why a pose could not be streamed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StreamError {
    /// A target address did not parse or resolve.
    #[error("stream target `{text}`: {reason}")]
    BadTarget {
        /// What was given.
        text: String,
        /// Why it is not an address.
        reason: String,
    },
    /// No UDP socket towards a target.
    #[error("cannot open a UDP socket towards {target}: {reason}")]
    Socket {
        /// The target.
        target: SocketAddr,
        /// The operating system's error.
        reason: String,
    },
    /// A stream with neither a VMC nor a VRChat target.
    #[error("a stream needs a VMC or a VRChat target")]
    NoTarget,
    /// A send rate that is not a positive number.
    #[error("stream rate must be a positive number of Hz, got {0}")]
    BadRate(f64),
    /// The pose is not a full SMPL-24 body (a solver of sensor sites only).
    #[error("streaming needs full-body poses (24 joints); the solver gives {joints}")]
    NotFullBody {
        /// Joints in the pose.
        joints: usize,
    },
    /// Joints the pose marks invalid or that are not finite.
    #[error("the pose lacks {}", .joints.join(", "))]
    MissingJoints {
        /// Their SMPL names.
        joints: Vec<&'static str>,
    },
}

/// A position in the project's frame, in Unity's (X flipped).
pub fn to_unity_position(p: Vec3) -> Vec3 {
    Vec3::new(-p.x, p.y, p.z)
}

/// A rotation in the project's frame, in Unity's (the mirror in X: a rotation about axis `a` by `θ`
/// becomes one about the mirrored axis by `−θ`).
pub fn to_unity_rotation(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

/// Parses `HOST:PORT`, or `HOST` alone with `default_port` (`127.0.0.1`, `localhost:39539`, `[::1]:9000`).
pub fn parse_target(text: &str, default_port: u16) -> Result<SocketAddr, StreamError> {
    let bad = |reason: String| StreamError::BadTarget {
        text: text.to_string(),
        reason,
    };
    let t = text.trim();
    if t.is_empty() {
        return Err(bad("empty".into()));
    }
    let with_port = if t.parse::<SocketAddr>().is_ok() {
        t.to_string()
    } else if t.parse::<std::net::IpAddr>().is_ok() {
        match t.parse::<std::net::Ipv6Addr>() {
            Ok(_) => format!("[{t}]:{default_port}"),
            Err(_) => format!("{t}:{default_port}"),
        }
    } else if t
        .rsplit_once(':')
        .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
    {
        t.to_string()
    } else {
        format!("{t}:{default_port}")
    };
    with_port
        .to_socket_addrs()
        .map_err(|e| bad(e.to_string()))?
        .next()
        .ok_or_else(|| bad("resolves to no address".into()))
}

/// What one UDP target has been sent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SendStats {
    /// Datagrams handed to the operating system.
    pub datagrams: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Datagrams that could not be sent (no receiver listening, a full socket buffer, no route).
    pub failed: u64,
    /// The last failure.
    pub last_error: Option<String>,
}

/// A UDP socket connected to one target: it sends only there, never blocks, and counts failures.
#[derive(Debug)]
pub struct UdpTarget {
    socket: UdpSocket,
    target: SocketAddr,
    stats: SendStats,
}

impl UdpTarget {
    /// A socket towards `target`.
    pub fn connect(target: SocketAddr) -> Result<Self, StreamError> {
        let err = |e: std::io::Error| StreamError::Socket {
            target,
            reason: e.to_string(),
        };
        let local: SocketAddr = if target.is_ipv4() {
            "0.0.0.0:0".parse().expect("a literal address")
        } else {
            "[::]:0".parse().expect("a literal address")
        };
        let socket = UdpSocket::bind(local).map_err(err)?;
        socket.connect(target).map_err(err)?;
        // A slow receiver or a full buffer drops a frame (counted), it never stalls the caller.
        socket.set_nonblocking(true).map_err(err)?;
        Ok(Self {
            socket,
            target,
            stats: SendStats::default(),
        })
    }

    /// Where it sends.
    pub fn target(&self) -> SocketAddr {
        self.target
    }

    /// What it has sent.
    pub fn stats(&self) -> &SendStats {
        &self.stats
    }

    /// Sends one datagram; a failure is counted, not returned.
    pub fn send(&mut self, datagram: &[u8]) {
        match self.socket.send(datagram) {
            Ok(n) => {
                self.stats.datagrams += 1;
                self.stats.bytes += n as u64;
            }
            Err(e) => {
                self.stats.failed += 1;
                self.stats.last_error = Some(e.to_string());
            }
        }
    }
}

/// Where a [`PoseStreamer`] sends, and how often.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamSettings {
    /// VMC receiver (`127.0.0.1:39539` for one on this machine), or none.
    pub vmc: Option<SocketAddr>,
    /// VRChat (`127.0.0.1:9000`), or none.
    pub vrchat: Option<SocketAddr>,
    /// The trackers VRChat gets.
    pub vrchat_trackers: VrchatTrackers,
    /// Most frames per second sent (poses arriving faster are thinned out).
    pub rate_hz: f64,
}

impl Default for StreamSettings {
    fn default() -> Self {
        Self {
            vmc: None,
            vrchat: None,
            vrchat_trackers: VrchatTrackers::default(),
            rate_hz: 60.0,
        }
    }
}

/// What [`PoseStreamer::push`] did with a pose.
#[derive(Clone, Debug, PartialEq)]
pub enum Pushed {
    /// Too soon after the last frame sent (the rate cap).
    NotDue,
    /// The pose went out.
    Sent,
    /// No pose (tracking lost) or one that cannot be streamed: VMC receivers were told tracking is lost.
    Lost,
}

/// Counts of a stream's frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamStats {
    /// Frames whose pose went out.
    pub frames_sent: u64,
    /// Frames sent as "tracking lost".
    pub frames_lost: u64,
    /// Poses that could not be streamed (see `last_refusal`).
    pub poses_refused: u64,
    /// Why the last one could not.
    pub last_refusal: Option<String>,
    /// The VMC target's sends.
    pub vmc: Option<SendStats>,
    /// The VRChat target's sends.
    pub vrchat: Option<SendStats>,
}

/// Streams one subject's poses as VMC and VRChat OSC.
#[derive(Debug)]
pub struct PoseStreamer {
    humanoid: ReferenceHumanoid,
    vmc: Option<UdpTarget>,
    vrchat: Option<UdpTarget>,
    trackers: VrchatTrackers,
    period_s: f64,
    first_t: Option<f64>,
    last_sent_t: Option<f64>,
    stats: StreamStats,
}

impl PoseStreamer {
    /// Opens the sockets of `settings`' targets.
    pub fn new(settings: &StreamSettings) -> Result<Self, StreamError> {
        if settings.vmc.is_none() && settings.vrchat.is_none() {
            return Err(StreamError::NoTarget);
        }
        if !(settings.rate_hz.is_finite() && settings.rate_hz > 0.0) {
            return Err(StreamError::BadRate(settings.rate_hz));
        }
        Ok(Self {
            humanoid: ReferenceHumanoid::new(),
            vmc: settings.vmc.map(UdpTarget::connect).transpose()?,
            vrchat: settings.vrchat.map(UdpTarget::connect).transpose()?,
            trackers: settings.vrchat_trackers.clone(),
            period_s: 1.0 / settings.rate_hz,
            first_t: None,
            last_sent_t: None,
            stats: StreamStats::default(),
        })
    }

    /// The frame at time `t` (the data's clock, seconds): its pose, or `None` while the subject is lost.
    pub fn push(&mut self, t: f64, pose: Option<&Pose>) -> Pushed {
        // Frames a little early still count as due, so poses at the cap's own rate all go out.
        if let Some(last) = self.last_sent_t
            && t >= last
            && t - last < 0.9 * self.period_s
        {
            return Pushed::NotDue;
        }
        if self.first_t.is_none_or(|t0| t < t0) {
            self.first_t = Some(t); // the first frame, or a clock that jumped back (a replay restarted)
        }
        self.last_sent_t = Some(t);
        let time = (t - self.first_t.unwrap_or(t)) as f32;
        let frame = match pose.map(|p| self.humanoid.frame(p)) {
            Some(Ok(f)) => Some(f),
            Some(Err(e)) => {
                self.stats.poses_refused += 1;
                self.stats.last_refusal = Some(e.to_string());
                None
            }
            None => None,
        };
        if let Some(vmc) = &mut self.vmc {
            vmc.send(&vmc_bundle(frame.as_ref(), time));
        }
        match frame {
            Some(frame) => {
                if let Some(vrchat) = &mut self.vrchat {
                    for d in self.trackers.datagrams(&frame) {
                        vrchat.send(&d);
                    }
                }
                self.stats.frames_sent += 1;
                Pushed::Sent
            }
            None => {
                self.stats.frames_lost += 1;
                Pushed::Lost
            }
        }
    }

    /// Forgets the subject's scale and the stream's clock (a new performer, a restarted take).
    pub fn reset(&mut self) {
        self.humanoid.reset();
        self.first_t = None;
        self.last_sent_t = None;
    }

    /// What has been sent so far.
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            vmc: self.vmc.as_ref().map(|s| s.stats().clone()),
            vrchat: self.vrchat.as_ref().map(|s| s.stats().clone()),
            ..self.stats.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_parse_with_and_without_ports() {
        assert_eq!(
            parse_target("127.0.0.1", 39539).unwrap(),
            "127.0.0.1:39539".parse().unwrap()
        );
        assert_eq!(
            parse_target("127.0.0.1:9000", 39539).unwrap(),
            "127.0.0.1:9000".parse().unwrap()
        );
        assert_eq!(
            parse_target("::1", 9000).unwrap(),
            "[::1]:9000".parse().unwrap()
        );
        assert_eq!(parse_target("localhost:4000", 1).unwrap().port(), 4000);
        let e = parse_target("127.0.0.1:70000", 1).unwrap_err();
        assert!(e.to_string().contains("127.0.0.1:70000"), "{e}");
        assert!(parse_target("", 1).is_err());
    }

    #[test]
    fn the_mirror_keeps_rotations_rotations() {
        // Mirroring a rotation's action: R' = M R M with M = diag(-1, 1, 1).
        let q = Quat::from_axis_angle(Vec3::new(0.3, -0.8, 0.5).normalize(), 1.2);
        let v = Vec3::new(0.2, 0.7, -1.1);
        let direct = to_unity_position(q * v);
        let mirrored = to_unity_rotation(q) * to_unity_position(v);
        assert!((direct - mirrored).length() < 1e-5);
    }

    #[test]
    fn a_streamer_needs_a_target_and_a_rate() {
        assert_eq!(
            PoseStreamer::new(&StreamSettings::default()).unwrap_err(),
            StreamError::NoTarget
        );
        let s = StreamSettings {
            vmc: Some("127.0.0.1:39539".parse().unwrap()),
            rate_hz: 0.0,
            ..Default::default()
        };
        assert_eq!(
            PoseStreamer::new(&s).unwrap_err(),
            StreamError::BadRate(0.0)
        );
    }
}
