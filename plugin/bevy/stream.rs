//! Streaming subjects out: a [`MocapStream`] on a subject sends its poses as VMC and VRChat OSC trackers
//! ([`crate::stream`]) as they arrive.

use super::MocapSystems;
use super::reconstruction::{MocapPose, MocapSubjectStatus};
use crate::solve::Pose;
use crate::stream::{PoseStreamer, StreamSettings, StreamStats};
use bevy::prelude::*;

/// Streams this subject's poses: put it on an entity with [`super::MocapSubject`]. Changing it (targets,
/// trackers, rate, `enabled`) re-opens the stream on the next update; removing it stops the stream.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, from_reflect = false)]
pub struct MocapStream {
    /// Where to, which trackers, how often (not reflected: a core type).
    #[reflect(ignore)]
    pub settings: StreamSettings,
    /// Off: nothing is sent (the sockets close).
    pub enabled: bool,
}

impl MocapStream {
    /// An enabled stream with these settings.
    pub fn new(settings: StreamSettings) -> Self {
        Self {
            settings,
            enabled: true,
        }
    }
}

/// What a [`MocapStream`] has sent, written by `send_streams`.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Default, Debug, PartialEq, from_reflect = false)]
pub struct MocapStreamStatus {
    /// Frames, datagrams and failures so far (since the stream was last opened; not reflected: a core
    /// type).
    #[reflect(ignore)]
    pub stats: StreamStats,
    /// Why the stream could not open (a bad address, no socket), if it could not.
    pub error: Option<String>,
}

/// The open stream of a subject.
#[derive(Component)]
struct OpenStream {
    streamer: PoseStreamer,
    /// `MocapPose::updates` last sent.
    sent_updates: u64,
    /// App time of the last pose, to carry the stream's clock on while the subject is lost.
    last_pose: Option<(f64, f64)>,
}

/// Adds `send_streams` (`PreUpdate`, [`MocapSystems::Stream`]).
pub struct MocapStreamPlugin;

impl Plugin for MocapStreamPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.register_type::<MocapStream>()
            .register_type::<MocapStreamStatus>()
            .add_systems(PreUpdate, send_streams.in_set(MocapSystems::Stream));
    }
}

#[allow(clippy::type_complexity)]
fn send_streams(
    mut commands: Commands,
    time: Res<Time>,
    changed: Query<(Entity, &MocapStream), Changed<MocapStream>>,
    mut removed: RemovedComponents<MocapStream>,
    mut open: Query<(
        Entity,
        &mut OpenStream,
        &MocapPose,
        Option<&MocapSubjectStatus>,
        &mut MocapStreamStatus,
    )>,
) {
    let mut reopened: Vec<Entity> = Vec::new();
    for entity in removed.read() {
        if let Ok(mut e) = commands.get_entity(entity) {
            e.remove::<OpenStream>();
        }
        reopened.push(entity);
    }
    // (Re)open streams whose settings changed; a failure is kept in the status, not retried every frame.
    // Their old stream sends nothing more (its removal applies after this system).
    for (entity, stream) in &changed {
        reopened.push(entity);
        let mut e = commands.entity(entity);
        e.remove::<OpenStream>();
        if !stream.enabled {
            e.insert(MocapStreamStatus::default());
            continue;
        }
        match PoseStreamer::new(&stream.settings) {
            Ok(streamer) => {
                e.insert((
                    OpenStream {
                        streamer,
                        sent_updates: 0,
                        last_pose: None,
                    },
                    MocapStreamStatus::default(),
                ));
            }
            Err(err) => {
                warn!("wip_mocap: stream of {entity} not opened: {err}");
                e.insert(MocapStreamStatus {
                    stats: StreamStats::default(),
                    error: Some(err.to_string()),
                });
            }
        }
    }
    let now = time.elapsed_secs_f64();
    for (entity, mut s, pose, status, mut out) in &mut open {
        if reopened.contains(&entity) {
            continue;
        }
        let lost = status.is_some_and(|s| s.lost);
        if pose.updates != s.sent_updates && !lost {
            s.sent_updates = pose.updates;
            s.last_pose = Some((pose.t, now));
            let p = Pose {
                t: pose.t,
                joints: pose.joints.iter().map(|j| j.as_dvec3()).collect(),
                valid: pose.valid.clone(),
                confidence: pose.confidence,
                world_anchored: true,
                stance: Vec::new(),
            };
            s.streamer.push(p.t, Some(&p));
        } else if lost && let Some((t, at)) = s.last_pose {
            // The data clock stands still while nothing arrives; the stream's goes on with the app's.
            s.streamer.push(t + (now - at), None);
        }
        let stats = s.streamer.stats();
        if out.stats != stats {
            out.stats = stats;
        }
    }
}
