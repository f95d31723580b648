//! Quadruped glTF rigs driven by a subject's sparse sites: foot contacts, locking and gait phase in
//! [`MocapSystems::Gait`], quadruped IK in [`MocapSystems::SolveIk`].
//!
//! Put [`MocapQuadruped`] on the root entity of a spawned quadruped rig. The subject's pose must carry the
//! quadruped layout's sites (withers, head, four feet first: [`crate::animal::quadruped_layout`]), from
//! WiP-SI or the geometric solvers. Each new pose's contacts come from the solver's own stance test where
//! it has one (the site tracker, [`super::SubjectSolver::Track`], tests a quadruped's paws), else from the
//! core's [`ContactDetector`] on the positions; then gait averaging ([`OnlineGaitAverage`]: towards the
//! averaged cycle of the last ten seconds' steady gait) and
//! [`FootLock`]; the reference foot's strikes give the phase and period, and the last ten seconds of
//! contacts the gait pattern, all in the [`MocapGait`] component. The subject's proportions (withers height,
//! body length) are measured over its first three seconds and mapped onto the rig
//! ([`crate::animal::retarget::SiteMapping`]). [`MocapQuadruped::for_subject`] reads the rig from the
//! spawned scene (no file bytes); a rig whose legs, spine or head cannot be found is warned about once.

use super::MocapSystems;
use super::follow::{FollowsSubject, follow_named_subjects};
use super::reconstruction::MocapPose;
use super::rig::{bind_joints, skeleton_from_scene, write_joints};
use crate::animal::contact::{ContactDetector, ContactParams, FootLock};
use crate::animal::gait::{GaitAnalysis, GaitParams, GaitPattern, OnlineGaitAverage};
use crate::animal::retarget::{QuadrupedRetargeter, QuadrupedTargets, SiteMapping};
use crate::rig::RigSkeleton;
use bevy::animation::AnimationPlayer;
use bevy::mesh::skinning::SkinnedMesh;
use bevy::prelude::*;
use glam::DVec3;
use std::collections::VecDeque;
use std::sync::Arc;

/// Frames of sites the subject's proportions are measured over (3 s at 30 Hz).
const MEASURE_FRAMES: usize = 90;
/// Contact frames kept for the gait pattern (10 s at 30 Hz).
const HISTORY_FRAMES: usize = 300;

/// Drives the quadruped rig below this entity from `subject`'s sites.
#[derive(Component, Clone, Reflect)]
#[reflect(Component, from_reflect = false)]
#[require(MocapGait)]
pub struct MocapQuadruped {
    /// The subject entity.
    pub subject: Entity,
    /// Keep planted feet where they landed.
    pub lock_feet: bool,
    /// Gait averaging while the animal moves ([`OnlineGaitAverage`] over the last ten seconds): the most any
    /// frame moves towards the averaged cycle of a steady gait (0 = off, 1 = up to the average; within it
    /// each site moves by its noise against its cycles' consistency, a planted foot not at all).
    pub gait_weight: f64,
    /// `None` until bound from the spawned scene ([`MocapQuadruped::for_subject`]).
    #[reflect(ignore)]
    retargeter: Option<Arc<QuadrupedRetargeter>>,
    joints: Option<Vec<Entity>>,
    #[reflect(ignore)]
    state: Option<Box<GaitState>>,
    /// Why the rig does not move, once said.
    warned: Option<String>,
    /// The subject's name, for a rig made by [`MocapQuadruped::following`].
    subject_name: Option<String>,
    /// Why no subject of that name is followed, once said.
    follow_problem: Option<String>,
}

/// Per-subject pipeline state.
#[derive(Clone)]
struct GaitState {
    detector: ContactDetector,
    lock: FootLock,
    average: OnlineGaitAverage,
    measured: Vec<Vec<DVec3>>,
    mapping: Option<SiteMapping>,
    history: VecDeque<[bool; 4]>,
    times: VecDeque<f64>,
    strikes: VecDeque<f64>,
    last_update: u64,
}

impl MocapQuadruped {
    /// A rig read from the scene spawned below this entity once it is there (parts found by shape and
    /// names, as [`crate::animal::QuadrupedParts::detect`] does; no file bytes needed).
    pub fn for_subject(subject: Entity) -> Self {
        Self {
            subject,
            lock_feet: true,
            gait_weight: 1.0,
            retargeter: None,
            joints: None,
            state: None,
            warned: None,
            subject_name: None,
            follow_problem: None,
        }
    }

    /// A rig read from the scene spawned below this entity, following the subject named `name` (a capture
    /// setup's subject name, `subject` for a source URI's one subject, or the subject entity's `Name`),
    /// whenever it exists; see [`MocapRig::following`](super::MocapRig::following).
    pub fn following(name: impl Into<String>) -> Self {
        Self {
            subject_name: Some(name.into()),
            ..Self::for_subject(Entity::PLACEHOLDER)
        }
    }

    /// A rig from its `.glb`/`.gltf` bytes (parts found by shape and names; see
    /// [`crate::animal::QuadrupedParts::detect`]).
    pub fn from_gltf(subject: Entity, bytes: &[u8], name: &str) -> Result<Self, super::MocapError> {
        let rig = super::MocapError::Rig;
        let sk = RigSkeleton::from_gltf(bytes, name).map_err(|e| rig(e.to_string().into()))?;
        let rt = QuadrupedRetargeter::new(sk).map_err(|e| rig(format!("{name}: {e}").into()))?;
        Ok(Self {
            retargeter: Some(Arc::new(rt)),
            ..Self::for_subject(subject)
        })
    }

    /// True once the joint entities were found.
    pub fn is_bound(&self) -> bool {
        self.joints.is_some()
    }

    /// The retargeter (rig parts and proportions); `None` while a rig read from its scene waits for it.
    pub fn retargeter(&self) -> Option<&QuadrupedRetargeter> {
        self.retargeter.as_deref()
    }

    /// Why the rig does not move (no subject has the name it follows, or its scene has no quadruped the
    /// parts detector recognises), if so.
    pub fn problem(&self) -> Option<&str> {
        self.follow_problem.as_deref().or(self.warned.as_deref())
    }
}

impl FollowsSubject for MocapQuadruped {
    fn subject_name(&self) -> Option<&str> {
        self.subject_name.as_deref()
    }
    fn subject(&self) -> Entity {
        self.subject
    }
    fn set_followed(&mut self, subject: Entity, problem: Option<String>) {
        if subject != self.subject {
            self.state = None; // another subject's contacts and gait are not this one's
        }
        self.subject = subject;
        self.follow_problem = problem;
    }
    fn follow_problem(&self) -> Option<&str> {
        self.follow_problem.as_deref()
    }
}

/// What the gait systems know about a quadruped subject (on the [`MocapQuadruped`] entity).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Default, Debug, from_reflect = false)]
pub struct MocapGait {
    /// Contact state of each foot, front left, front right, rear left, rear right.
    pub contacts: [bool; 4],
    /// Strikes counted per foot.
    pub strikes: [u64; 4],
    /// Phase of the newest pose in the reference foot's (front left) cycle, 0 to 1.
    pub phase: Option<f64>,
    /// Median of the last cycle lengths, seconds.
    pub period_s: Option<f64>,
    /// The pattern of the last ten seconds (not reflected: a core type).
    #[reflect(ignore)]
    pub pattern: GaitPattern,
    /// Each foot's mean strike phase relative to the reference foot, over the last ten seconds.
    pub offsets: [Option<f64>; 4],
    /// The mean weight this frame's sites moved towards the averaged gait cycle with (0: not averaged —
    /// no steady gait yet, a stop, noise-free sites, or [`MocapQuadruped::gait_weight`] 0).
    pub averaging: f64,
    /// The targets the rig is driven to this frame (rig frame; locked feet included; not reflected).
    #[reflect(ignore)]
    pub targets: Option<QuadrupedTargets>,
}

impl Default for MocapGait {
    fn default() -> Self {
        Self {
            contacts: [false; 4],
            strikes: [0; 4],
            phase: None,
            period_s: None,
            pattern: GaitPattern::Unknown,
            offsets: [None; 4],
            averaging: 0.0,
            targets: None,
        }
    }
}

/// Adds `follow_named_subjects::<MocapQuadruped>`, `bind_quadrupeds` and then `quadruped_gait` (in [`MocapSystems::Gait`]) and `drive_quadrupeds` (in
/// [`MocapSystems::SolveIk`]).
pub struct MocapQuadrupedPlugin;

impl Plugin for MocapQuadrupedPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        app.register_type::<MocapGait>()
            .register_type::<MocapQuadruped>()
            .add_systems(
                PostUpdate,
                (
                    follow_named_subjects::<MocapQuadruped>,
                    bind_quadrupeds,
                    quadruped_gait,
                )
                    .chain()
                    .in_set(MocapSystems::Gait),
            )
            .add_systems(PostUpdate, drive_quadrupeds.in_set(MocapSystems::SolveIk));
    }
}

fn median(v: impl Iterator<Item = f64>) -> Option<f64> {
    let mut s: Vec<f64> = v.collect();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied()
}

/// Reads each rig made by [`MocapQuadruped::for_subject`] from its spawned scene, once it is there.
fn bind_quadrupeds(
    mut rigs: Query<(Entity, &mut MocapQuadruped)>,
    children: Query<&Children>,
    skins: Query<&SkinnedMesh>,
    names: Query<&Name>,
    parents: Query<&ChildOf>,
    transforms: Query<&mut Transform>,
    mut players: Query<&mut AnimationPlayer>,
) {
    for (root, mut q) in &mut rigs {
        if q.retargeter.is_some() || q.warned.is_some() {
            continue;
        }
        let Some((sk, joints)) =
            skeleton_from_scene(root, &children, &skins, &names, &parents, &transforms)
        else {
            continue;
        };
        match QuadrupedRetargeter::new(sk) {
            Ok(rt) => {
                q.retargeter = Some(Arc::new(rt));
                q.joints = Some(joints);
                for e in children.iter_descendants(root).chain([root]) {
                    if let Ok(mut p) = players.get_mut(e) {
                        p.pause_all();
                    }
                }
            }
            Err(e) => {
                let why = format!("its scene is no quadruped rig: {e}");
                warn!("wip_mocap: the quadruped rig of {root} does not move: {why}");
                q.warned = Some(why);
            }
        }
    }
}

fn quadruped_gait(
    mut rigs: Query<(&mut MocapQuadruped, &mut MocapGait)>,
    poses: Query<&MocapPose>,
    settings: Option<Res<super::MocapSettings>>,
) {
    let fps = settings.map_or(30.0, |s| s.frame_rate_hz);
    for (mut q, mut gait) in &mut rigs {
        let Ok(pose) = poses.get(q.subject) else {
            continue;
        };
        if pose.site_joints.len() < 6 || pose.joints.is_empty() {
            continue;
        }
        let sites: Vec<DVec3> = pose
            .site_joints
            .iter()
            .map(|&j| pose.joints[j].as_dvec3())
            .collect();
        let valid: Vec<bool> = pose.site_joints.iter().map(|&j| pose.valid[j]).collect();
        let (lock_feet, gait_weight) = (q.lock_feet, q.gait_weight);
        let Some(rt) = q.retargeter.clone() else {
            continue; // the scene has not spawned yet
        };
        let st = q.state.get_or_insert_with(|| {
            // Thresholds scale with the subject's height, taken from its first pose.
            let h = crate::animal::withers_height(std::slice::from_ref(&sites));
            Box::new(GaitState {
                detector: ContactDetector::new(ContactParams::for_height(h), 4),
                lock: FootLock::new(4, 3),
                average: OnlineGaitAverage::new(fps, 10.0, 1.0, GaitParams::default(), gait_weight),
                measured: Vec::new(),
                mapping: None,
                history: VecDeque::new(),
                times: VecDeque::new(),
                strikes: VecDeque::new(),
                last_update: u64::MAX,
            })
        });
        if st.last_update == pose.updates {
            continue;
        }
        st.last_update = pose.updates;
        if st.measured.len() < MEASURE_FRAMES {
            st.measured.push(sites.clone());
            st.mapping = Some(SiteMapping::new(&rt, &st.measured, None, None));
        }
        // The solver's own stance test where it has one (the site tracker's: it sees each paw's
        // velocity and its uncertainty; a paw it says nothing about keeps its last contact), else the
        // detector on the positions, as offline.
        let prev = st.history.back().copied().unwrap_or([false; 4]);
        let contacts = if pose.stance.len() >= 6 {
            [0, 1, 2, 3].map(|k| pose.stance[2 + k].map_or(prev[k], |s| s.planted))
        } else {
            let feet: Vec<Option<DVec3>> = (0..4)
                .map(|k| valid[2 + k].then_some(sites[2 + k]))
                .collect();
            let c = st.detector.update(pose.t, &feet);
            [c[0], c[1], c[2], c[3]]
        };
        for k in 0..4 {
            if contacts[k] && !prev[k] {
                gait.strikes[k] += 1;
                if k == 0 {
                    st.strikes.push_back(pose.t);
                    if st.strikes.len() > 6 {
                        st.strikes.pop_front();
                    }
                }
            }
        }
        st.history.push_back(contacts);
        st.times.push_back(pose.t);
        if st.history.len() > HISTORY_FRAMES {
            st.history.pop_front();
            st.times.pop_front();
        }
        gait.contacts = contacts;
        gait.period_s = median(
            st.strikes
                .iter()
                .zip(st.strikes.iter().skip(1))
                .map(|(a, b)| b - a),
        );
        gait.phase = match (gait.period_s, st.strikes.back()) {
            (Some(p), Some(&s)) if p > 0.0 && pose.t - s < 2.0 * p => {
                Some(((pose.t - s) / p).min(0.999))
            }
            _ => None,
        };
        if pose.updates % 30 == 0 && st.history.len() > 60 {
            let span = st.times.back().unwrap() - st.times.front().unwrap();
            let fps = (st.times.len() - 1) as f64 / span.max(1e-3);
            let h: Vec<[bool; 4]> = st.history.iter().copied().collect();
            let g = GaitAnalysis::new(&h, fps, GaitParams::default());
            gait.pattern = g.pattern;
            gait.offsets = g.offsets;
        }
        st.average.set_cap(gait_weight);
        let mut out = st.average.push(pose.t, &sites, &valid, contacts);
        gait.averaging = st.average.weight();
        if lock_feet {
            let averaged = out[2..6].to_vec();
            for (k, p) in st.lock.update(&averaged, &contacts).into_iter().enumerate() {
                out[2 + k] = p;
            }
        }
        gait.targets = st.mapping.map(|m| m.targets(&out));
    }
}

fn drive_quadrupeds(
    mut rigs: Query<(Entity, &mut MocapQuadruped, &MocapGait)>,
    children: Query<&Children>,
    names: Query<&Name>,
    skins: Query<&SkinnedMesh>,
    mut transforms: Query<&mut Transform>,
    mut players: Query<&mut AnimationPlayer>,
) {
    for (root, mut q, gait) in &mut rigs {
        let Some(rt) = q.retargeter.clone() else {
            continue;
        };
        if q.joints.is_none() {
            let Some(found) =
                bind_joints(root, rt.skeleton(), &children, &names, &skins, &mut players)
            else {
                continue;
            };
            q.joints = Some(found);
        }
        let (Some(targets), Some(bound)) = (gait.targets, q.joints.as_ref()) else {
            continue;
        };
        let pose = rt.solve(&targets);
        write_joints(bound, rt.skeleton(), &pose.local, &mut transforms);
    }
}
