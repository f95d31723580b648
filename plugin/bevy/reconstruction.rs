//! Subjects, their poses, and the solvers behind them (on worker threads).

use super::asset::{WipModelAsset, WipModelLoader};
use super::devices::{SourceId, UwbDevices};
use super::{MocapSystems, StartupSource};
use crate::assemble::{FrameAssembler, FrameClock, RangeBounds};
use crate::pwd::PwdFrame;
use crate::skeleton::{Anchors, SensorLayout};
use crate::solve::{MdsProcrustes, Reconstructs, SolveError, Solver, SolverWorker, SubjectId};
use bevy::prelude::*;
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

/// Builds a solver for a layout and anchors (for custom solvers; runs on the worker thread).
pub type SolverFactory =
    Arc<dyn Fn(&SensorLayout, &Anchors) -> Result<Box<dyn Solver>, String> + Send + Sync>;

/// Which solver reconstructs a subject.
#[derive(Clone)]
pub enum SubjectSolver {
    /// The built-in WiP-H model (feet layout; full body).
    BuiltinWip,
    /// The built-in WiP-SI model (sites only, any morphology with six sites).
    BuiltinWipSi,
    /// A WiP model loaded as an asset (`asset_server.load("models/x.onnx")`).
    Wip(Handle<WipModelAsset>),
    /// Classical MDS + Procrustes on the anchors (sites only; no model).
    Mds,
    /// The site tracker ([`crate::solve::site_tracker`]) with these settings: every sensor site from the
    /// ranges alone, with its uncertainty, on any layout (sites only; no model; live or fixed-lag as the
    /// settings' `mode` says). On a `quadruped…` layout it tests the four paws for stance and holds a
    /// planted paw still ([`crate::solve::SiteTracker::with_feet`], minimum times for a 0.9 m body); on a
    /// human layout, live, a person's feet ([`crate::solve::person_stance`]). The pose's
    /// [`MocapPose::stance`] says which stand. WiP's site fusion tests the same feet.
    Track(crate::solve::TrackerSettings),
    /// Anything implementing [`Solver`]; `name` tells workers apart.
    Custom {
        /// A stable name: subjects with the same name share one worker (and batch).
        name: String,
        /// Builds the solver.
        make: SolverFactory,
    },
}

impl std::fmt::Debug for SubjectSolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::BuiltinWip => f.write_str("BuiltinWip"),
            Self::BuiltinWipSi => f.write_str("BuiltinWipSi"),
            Self::Wip(h) => write!(f, "Wip({h:?})"),
            Self::Mds => f.write_str("Mds"),
            Self::Track(s) => write!(f, "Track({:?})", s.mode),
            Self::Custom { name, .. } => write!(f, "Custom({name})"),
        }
    }
}

impl SubjectSolver {
    /// `wip` / `wip-h`, `wip-si`, `mds`, `track` (the site tracker, default settings), or a model path loaded
    /// through the asset server.
    pub fn parse(name: &str, assets: &AssetServer) -> Self {
        match name {
            "wip" | "wip-h" => Self::BuiltinWip,
            "wip-si" => Self::BuiltinWipSi,
            "mds" => Self::Mds,
            "track" => Self::Track(crate::solve::TrackerSettings::default()),
            path => Self::Wip(assets.load(path.to_string())),
        }
    }
}

/// A person or animal wearing UWB tags: which sources feed it and which solver reconstructs it.
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug, from_reflect = false)]
#[require(MocapPose, MocapSubjectStatus)]
pub struct MocapSubject {
    /// The subject's name in its sources' rig (`subject` for the simulator).
    pub setup_subject: String,
    /// The sources whose samples it takes.
    pub sources: Vec<SourceId>,
    /// The solver (not reflected: it may hold a factory closure).
    #[reflect(ignore)]
    pub solver: SubjectSolver,
}

impl MocapSubject {
    /// A subject fed by one source, reconstructed by the built-in WiP-H model.
    pub fn new(source: SourceId, setup_subject: &str) -> Self {
        Self {
            setup_subject: setup_subject.into(),
            sources: vec![source],
            solver: SubjectSolver::BuiltinWip,
        }
    }

    /// The same subject with another solver.
    pub fn with_solver(mut self, solver: SubjectSolver) -> Self {
        self.solver = solver;
        self
    }
}

/// The newest reconstructed pose of a subject (world frame, metres, Y up).
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Default, Debug)]
pub struct MocapPose {
    /// One position per joint of the subject's layout's joint set (SMPL-24 for humans).
    pub joints: Vec<Vec3>,
    /// Which joints were reconstructed (a sites-only solver leaves the others false).
    pub valid: Vec<bool>,
    /// Joint names, in order.
    pub joint_names: Vec<String>,
    /// Parent of each joint (`None` for the root).
    pub parents: Vec<Option<usize>>,
    /// Joint index of each sensor site.
    pub site_joints: Vec<usize>,
    /// Time on the data's clock of the frame the pose shows, seconds (fixed-lag smoothing shows each
    /// pose its delay after the newest frame).
    pub t: f64,
    /// From frame submission to the pose being available, seconds (the solver's work; a fixed-lag
    /// smoothing delay comes on top).
    pub latency_s: f32,
    /// 0 (held or guessed) to 1 (every pair measured).
    pub confidence: f32,
    /// Poses applied so far.
    pub updates: u64,
    /// Per sensor site (layout order), whether it stands on the ground, for the sites the solver tests
    /// (the site tracker's paws on a quadruped layout, a person's feet on a human one while live); empty
    /// when it tests none.
    #[reflect(ignore)]
    pub stance: Vec<Option<crate::solve::Stance>>,
}

/// Bookkeeping of a subject's reconstruction.
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Default, Debug)]
pub struct MocapSubjectStatus {
    /// No samples within [`MocapSettings::lost_after_s`], or a source is gone.
    pub lost: bool,
    /// Frames handed to the solver.
    pub frames_submitted: u64,
    /// Frames dropped because the solver fell behind (or more frames came due than one update takes).
    pub frames_dropped: u64,
    /// Frames that gave no pose (not enough data yet, solver errors).
    pub frames_failed: u64,
    /// Samples rejected before assembly: unknown pair, invalid or implausible distance
    /// ([`crate::assemble::SampleError`]), rate-limited ones apart.
    pub samples_rejected: u64,
    /// Samples rejected because their pair delivered more than its rate limit
    /// ([`crate::assemble::RangeBounds::max_link_rate_hz`]).
    pub samples_rate_limited: u64,
    /// The newest solver error.
    pub last_error: Option<String>,
    /// The solver's name, once it answered.
    pub solver: String,
}

/// The subject was lost: its sources went silent or away. Written as a message and triggered as an entity
/// event on the subject (for global observers and the subject's own).
#[derive(Message, EntityEvent, Debug, Clone, PartialEq)]
pub struct SubjectLost {
    /// The subject entity.
    #[event_target]
    pub subject: Entity,
    /// Why.
    pub reason: String,
}

/// A lost (or new) subject has a pose again. Written as a message and triggered as an entity event on the
/// subject.
#[derive(Message, EntityEvent, Debug, Clone, PartialEq)]
pub struct SubjectFound {
    /// The subject entity.
    #[event_target]
    pub subject: Entity,
}

/// Reconstruction settings (reflected: the rates and timeouts; the solver options are core types, which
/// settings built through reflection take from [`MocapSettings::default`]).
#[derive(Resource, Clone, Debug, Reflect)]
#[reflect(Resource, Default, Debug)]
pub struct MocapSettings {
    /// Frame rate of assembly and reconstruction (the models are trained at 30 Hz).
    pub frame_rate_hz: f64,
    /// A pair older than this is masked, seconds.
    pub pair_timeout_s: f64,
    /// A subject with no samples for this long (app time) is lost, seconds.
    pub lost_after_s: f64,
    /// At most this many due frames are submitted per update; older ones are dropped and counted.
    pub max_frames_per_update: usize,
    /// WiP backend.
    #[reflect(ignore)]
    pub backend: crate::solve::wip::Backend,
    /// WiP pose smoothing: live One-Euro (the default), or fixed-lag (the character shows each pose a fixed
    /// delay late, much smoother); `None` = off.
    #[reflect(ignore)]
    pub smoothing: Option<crate::solve::smoothing::Smoothing>,
    /// WiP measured-site fusion (each pose's sensor sites pulled towards where the ranges put them,
    /// weighed against the model's running site error); `None` = off.
    #[reflect(ignore)]
    pub site_fusion: Option<crate::solve::site_fusion::SiteFusion>,
    /// Where WiP's site fusion measures the sites: the site tracker with these settings (by default
    /// [`crate::solve::TrackerSettings::for_fusion`]; its mode follows `smoothing`; it also places the
    /// geometry the network corrects and the distances it reads,
    /// [`crate::solve::wip::WipOptions::tracker_prior`] and
    /// [`crate::solve::wip::WipOptions::tracker_ranges`]), or, with `None`, each frame's own
    /// multilateration.
    #[reflect(ignore)]
    pub site_tracker: Option<crate::solve::TrackerSettings>,
}

impl Default for MocapSettings {
    fn default() -> Self {
        Self {
            frame_rate_hz: 30.0,
            pair_timeout_s: 0.2,
            lost_after_s: 1.0,
            max_frames_per_update: 4,
            backend: crate::solve::wip::Backend::Auto,
            smoothing: Some(crate::solve::smoothing::Smoothing::default()),
            site_fusion: Some(crate::solve::site_fusion::SiteFusion::default()),
            site_tracker: Some(crate::solve::TrackerSettings::for_fusion()),
        }
    }
}

/// Per-subject reconstruction state (inserted by the plugin).
#[derive(Component)]
struct SubjectRuntime {
    id: SubjectId,
    /// The sources it was set up with: a change restarts its assembly and solver state.
    sources: Vec<SourceId>,
    layout: SensorLayout,
    anchors: Anchors,
    /// The longest ranges its setup allows (kept for restarts).
    bounds: RangeBounds,
    assembler: FrameAssembler,
    clock: FrameClock,
    newest_t: Option<f64>,
    last_heard_app_s: f64,
    worker: WorkerKey,
    seen_first_pose: bool,
    /// Its sources' setup revisions when it was set up: a changed setup (tags or anchors in use anew)
    /// sets it up again.
    setup_revision: u64,
}

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct WorkerKey {
    solver: String,
    layout: String,
    anchors: Vec<u64>,
}

/// The solver workers, one per (solver, layout, anchors); subjects sharing one are batched.
#[derive(Resource, Default)]
struct Workers {
    workers: HashMap<WorkerKey, SolverWorker>,
    subject_entities: HashMap<SubjectId, Entity>,
    next_subject: SubjectId,
    /// The subjects of each worker's most recent batch: if the next submission replaces that batch in
    /// the queue, these are the subjects whose frames were dropped.
    last_batch: HashMap<WorkerKey, Vec<SubjectId>>,
}

/// Adds [`MocapSubject`] reconstruction, the `.onnx` asset, the subject messages and the startup sources.
#[derive(Default)]
pub struct MocapReconstructionPlugin {
    /// Settings (inserted as a resource unless the app has one).
    pub settings: MocapSettings,
    pub(crate) startup: Vec<StartupSource>,
}

#[derive(Resource, Clone)]
struct PendingStartup(Vec<StartupSource>);

impl Plugin for MocapReconstructionPlugin {
    fn build(&self, app: &mut App) {
        super::ensure_sets(app);
        if !app.world().contains_resource::<MocapSettings>() {
            app.insert_resource(self.settings.clone());
        }
        app.register_type::<MocapSubject>()
            .register_type::<MocapSettings>()
            .register_type::<MocapPose>()
            .register_type::<MocapSubjectStatus>()
            .register_type::<SourceId>()
            .init_asset::<WipModelAsset>()
            .init_asset_loader::<WipModelLoader>()
            .init_resource::<Workers>()
            .add_message::<SubjectLost>()
            .add_message::<SubjectFound>()
            .insert_resource(PendingStartup(self.startup.clone()))
            .add_systems(Startup, open_startup_sources)
            .add_systems(
                PreUpdate,
                (collect_poses, submit_frames)
                    .chain()
                    .in_set(MocapSystems::Reconstruct),
            );
    }
}

fn open_startup_sources(
    mut commands: Commands,
    pending: Res<PendingStartup>,
    mut devices: ResMut<UwbDevices>,
    assets: Res<AssetServer>,
) {
    // Sources of one group (one setup file) feed the same subjects.
    let mut groups: Vec<(usize, Vec<SourceId>)> = Vec::new();
    for s in &pending.0 {
        let result = match &s.setup {
            Some(setup) => devices.add_with_setup(&s.uri, setup.clone()),
            None => devices.add(&s.uri),
        };
        if let (Ok(id), Some(path)) = (&result, &s.setup_file) {
            // Calibrations done in the app are saved into the file the source came from.
            _ = devices.set_setup_file(*id, path.clone());
        }
        match result {
            Ok(id) => match groups.iter_mut().find(|(g, _)| *g == s.group) {
                Some((_, ids)) => ids.push(id),
                None => groups.push((s.group, vec![id])),
            },
            Err(e) => error!("wip_mocap: cannot open {}: {e}", s.uri),
        }
    }
    for (_, ids) in groups {
        let Some(setup) = devices.get(ids[0]).map(|d| d.setup.clone()) else {
            continue;
        };
        for subject in &setup.subjects {
            let solver = subject
                .solver
                .as_deref()
                .map_or(SubjectSolver::BuiltinWip, |n| {
                    SubjectSolver::parse(n, &assets)
                });
            commands.spawn((
                Name::new(subject.name.clone()),
                MocapSubject {
                    setup_subject: subject.name.clone(),
                    sources: ids.clone(),
                    solver,
                },
            ));
        }
    }
}

/// The anchors' positions bit for bit: subjects share a worker only over identical anchors.
fn anchors_key(a: &Anchors) -> Vec<u64> {
    a.positions
        .iter()
        .flat_map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()])
        .collect()
}

/// A quadruped layout's paws and their stance test, for the site tracker alone or in WiP's site fusion:
/// a planted paw is held still and on the floor, as `wip-mocap eval` and `drive` do. A live subject's
/// height is not known when the tracker starts: the settings are those of a 0.9 m body.
fn quadruped_stance(layout: &SensorLayout) -> Option<(Vec<usize>, crate::solve::StanceSettings)> {
    (layout.name.starts_with("quadruped") && layout.sites.len() >= 6).then(|| {
        (
            crate::animal::FOOT_SITES.to_vec(),
            crate::solve::StanceSettings::for_height(0.9),
        )
    })
}

/// Starts a worker for a solver choice; the solver is built on the worker thread.
fn spawn_worker(
    solver: &SubjectSolver,
    layout: &SensorLayout,
    anchors: &Anchors,
    settings: &MocapSettings,
    models: &Assets<WipModelAsset>,
) -> Option<SolverWorker> {
    let (layout, anchors) = (layout.clone(), anchors.clone());
    // The feet the tracker tests for stance: a quadruped's paws, or a person's feet where the output is
    // live (`person_stance`).
    let feet_for = |fixed_lag: bool| {
        quadruped_stance(&layout).or_else(|| crate::solve::person_stance(&layout, fixed_lag))
    };
    let wip_opts = {
        let mut o = crate::solve::wip::WipOptions::new(anchors.clone());
        o.backend = settings.backend;
        o.smoothing = settings.smoothing;
        o.site_fusion = settings.site_fusion;
        o.site_tracker = settings.site_tracker;
        o.tracker_feet = feet_for(matches!(
            settings.smoothing,
            Some(crate::solve::smoothing::Smoothing::FixedLag(_))
        ));
        o
    };
    let wip = |model: Option<crate::solve::wip::WipModel>, name: &str| -> SolverWorker {
        let name = name.to_string();
        let (layout, wip_opts) = (layout.clone(), wip_opts.clone());
        SolverWorker::spawn_with(&name.clone(), Reconstructs::FullBody, move || {
            #[cfg(feature = "wip-runtime")]
            {
                let model = model.ok_or_else(|| format!("{name}: no model"))?;
                crate::solve::wip::WipSolver::new(&model, layout, wip_opts)
                    .map(|s| Box::new(s) as Box<dyn Solver>)
                    .map_err(|e| e.to_string())
            }
            #[cfg(not(feature = "wip-runtime"))]
            {
                let _ = (model, layout, wip_opts);
                Err(format!(
                    "{name}: this build has no WiP runtime (feature `wip-runtime`)"
                ))
            }
        })
    };
    Some(match solver {
        SubjectSolver::Mds => SolverWorker::spawn(Box::new(MdsProcrustes::new(layout, anchors))),
        SubjectSolver::Track(tracker) => {
            let tracker = *tracker;
            let feet = feet_for(tracker.mode != crate::solve::TrackerMode::Live);
            SolverWorker::spawn_with("track", Reconstructs::SitesOnly, move || {
                let t = crate::solve::SiteTracker::new(layout, anchors, tracker)
                    .map_err(String::from)?;
                let t = match feet {
                    Some((feet, stance)) => {
                        t.with_feet(&feet, stance).map_err(|e| e.to_string())?
                    }
                    None => t,
                };
                Ok(Box::new(t) as Box<dyn Solver>)
            })
        }
        SubjectSolver::BuiltinWip => wip(
            Some(crate::solve::wip::WipModel::builtin_human()),
            "wip_h_feet.onnx",
        ),
        SubjectSolver::BuiltinWipSi => wip(
            Some(crate::solve::wip::WipModel::builtin_shape_invariant()),
            "wip_si.onnx",
        ),
        SubjectSolver::Wip(handle) => {
            // Not loaded yet: try again next frame.
            let model = models.get(handle)?;
            wip(Some(model.0.clone()), &model.0.name())
        }
        SubjectSolver::Custom { name, make } => {
            let make = make.clone();
            SolverWorker::spawn_with(name, Reconstructs::SitesOnly, move || {
                make(&layout, &anchors)
            })
        }
    })
}

fn solver_name(solver: &SubjectSolver) -> String {
    match solver {
        SubjectSolver::BuiltinWip => "builtin:wip-h".into(),
        SubjectSolver::BuiltinWipSi => "builtin:wip-si".into(),
        SubjectSolver::Wip(h) => format!("asset:{:?}", h.id()),
        SubjectSolver::Mds => "mds".into(),
        // Subjects share a worker only when they share the settings.
        SubjectSolver::Track(s) => format!("track:{s:?}"),
        SubjectSolver::Custom { name, .. } => format!("custom:{name}"),
    }
}

/// Applies finished reconstructions: the newest pose per subject wins.
fn collect_poses(
    mut workers: ResMut<Workers>,
    mut subjects: Query<(&mut MocapPose, &mut MocapSubjectStatus, &mut SubjectRuntime)>,
    mut found: MessageWriter<SubjectFound>,
    mut commands: Commands,
) {
    let workers = &mut *workers;
    let mut outputs = Vec::new();
    for w in workers.workers.values_mut() {
        let name = w.solver_name().to_string();
        outputs.extend(w.drain().into_iter().map(|o| (name.clone(), o)));
    }
    for (name, out) in outputs {
        for (sid, result) in out.results {
            let Some(&entity) = workers.subject_entities.get(&sid) else {
                continue;
            };
            let Ok((mut pose, mut status, mut rt)) = subjects.get_mut(entity) else {
                continue;
            };
            status.solver = name.clone();
            match result {
                Ok(p) => {
                    // A worker answers in submission order, so this is the newest pose (its time may go
                    // back after the subject restarted on other sources).
                    pose.joints = p.joints.iter().map(|j| j.as_vec3()).collect();
                    pose.valid = p.valid;
                    pose.t = p.t;
                    pose.latency_s = out.latency.as_secs_f32();
                    pose.confidence = p.confidence;
                    pose.stance = p.stance;
                    pose.updates += 1;
                    if pose.joint_names.is_empty() {
                        pose.joint_names = rt.layout.joints.names.clone();
                        pose.parents = rt.layout.joints.parents.clone();
                        pose.site_joints = rt.layout.site_joints();
                    }
                    // Found: the first pose, or a measured (not held) pose after being lost.
                    let first = !rt.seen_first_pose && !status.lost;
                    let back = status.lost && p.confidence > 0.0;
                    if first || back {
                        status.lost = false;
                        rt.seen_first_pose = true;
                        commands.trigger(SubjectFound { subject: entity });
                        found.write(SubjectFound { subject: entity });
                    }
                }
                // Fixed-lag smoothing waiting out its delay after a (re)start: nothing failed.
                Err(SolveError::Delayed { .. }) => {}
                Err(e) => {
                    status.frames_failed += 1;
                    status.last_error = Some(e.to_string());
                }
            }
        }
    }
}

/// Assembles due frames and submits them, one batch per worker, without waiting.
#[allow(clippy::too_many_arguments)]
fn submit_frames(
    mut commands: Commands,
    time: Res<Time>,
    settings: Res<MocapSettings>,
    mut devices: ResMut<UwbDevices>,
    mut workers: ResMut<Workers>,
    models: Res<Assets<WipModelAsset>>,
    new_subjects: Query<(Entity, &MocapSubject), Without<SubjectRuntime>>,
    mut subjects: Query<(
        Entity,
        &MocapSubject,
        &mut SubjectRuntime,
        &mut MocapSubjectStatus,
    )>,
    mut lost: MessageWriter<SubjectLost>,
    mut warned: Local<HashSet<Entity>>,
    mut despawned: RemovedComponents<MocapSubject>,
) {
    let now = time.elapsed_secs_f64();
    let workers = &mut *workers;
    // A subject that is gone: its solvers forget its state, the plugin its id.
    for entity in despawned.read() {
        warned.remove(&entity);
        let ids: Vec<SubjectId> = workers
            .subject_entities
            .iter()
            .filter(|(_, e)| **e == entity)
            .map(|(id, _)| *id)
            .collect();
        for id in ids {
            workers.subject_entities.remove(&id);
            for w in workers.workers.values() {
                w.reset(id);
            }
        }
    }
    // Changed settings apply to running subjects: assembly restarts at the new rate and timeout, and the
    // solvers are built again with the new options for the next frames.
    if settings.is_changed() && !settings.is_added() {
        workers.workers.clear();
        workers.last_batch.clear();
        for (_, _, mut rt, _) in &mut subjects {
            restart(&mut rt, &settings, workers);
        }
    }
    // Register new subjects once their sources' rig is known.
    for (entity, subject) in &new_subjects {
        let Some(src) = subject.sources.first().and_then(|id| devices.get(*id)) else {
            continue;
        };
        let Some(k) = src.setup_subject(&subject.setup_subject) else {
            // Said once per entity, not every frame while it waits.
            if warned.insert(entity) {
                error!(
                    "wip_mocap: subject `{}` is not in the capture setup of {} (it has {})",
                    subject.setup_subject,
                    src.uri,
                    src.setup
                        .subjects
                        .iter()
                        .map(|s| format!("`{}`", s.name))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            continue;
        };
        warned.remove(&entity);
        let setup_revision = setup_revision(&devices, &subject.sources).unwrap_or_default();
        let layout = src.setup.subjects[k].layout.clone();
        let anchors = src.setup.anchors.clone();
        let bounds = src.setup.bounds(k);
        let id = workers.next_subject;
        workers.next_subject += 1;
        workers.subject_entities.insert(id, entity);
        commands.entity(entity).insert(SubjectRuntime {
            id,
            sources: subject.sources.clone(),
            assembler: FrameAssembler::new(
                layout.sites.len(),
                anchors.clone(),
                settings.pair_timeout_s,
            )
            .with_bounds(bounds),
            bounds,
            clock: FrameClock::new(settings.frame_rate_hz),
            worker: WorkerKey {
                solver: solver_name(&subject.solver),
                layout: layout.name.clone(),
                anchors: anchors_key(&anchors),
            },
            layout,
            anchors,
            newest_t: None,
            last_heard_app_s: now,
            seen_first_pose: false,
            setup_revision,
        });
    }

    let mut batches: HashMap<WorkerKey, Vec<(SubjectId, PwdFrame)>> = HashMap::new();
    for (entity, subject, mut rt, mut status) in &mut subjects {
        if setup_revision(&devices, &subject.sources).is_some_and(|r| r != rt.setup_revision) {
            // Its tags or anchors changed: set up again (next frame) from the new setup.
            workers.subject_entities.remove(&rt.id);
            if let Some(w) = workers.workers.get(&rt.worker) {
                w.reset(rt.id);
            }
            commands.entity(entity).remove::<SubjectRuntime>();
            continue;
        }
        if subject.sources != rt.sources {
            // Other sources (one re-added, a replay restarted): their clock is not the old one.
            rt.sources = subject.sources.clone();
            restart(&mut rt, &settings, workers);
        }
        let mut heard = false;
        let mut missing = Vec::new();
        let mut frames = Vec::new();
        let mut pending: Vec<crate::sim::RangeSample> = Vec::new();
        for &sid in &subject.sources {
            let Some(src) = devices.get(sid) else {
                missing.push(sid);
                continue;
            };
            let Some(k) = src.setup_subject(&subject.setup_subject) else {
                continue;
            };
            if let Some(samples) = devices.inbox.remove(&(sid, k)) {
                for s in samples {
                    if rt.newest_t.is_some_and(|t| s.t < t - 1.0) {
                        // The data clock jumped back: a new take; what came before it is dropped
                        // with the old solver state.
                        pending.clear();
                        frames.clear();
                        restart(&mut rt, &settings, workers);
                    }
                    rt.newest_t = Some(rt.newest_t.map_or(s.t, |t: f64| t.max(s.t)));
                    pending.push(s);
                    heard = true;
                }
            }
        }
        assemble_due(&mut rt, &mut pending, &mut status, &settings, &mut frames);
        if heard {
            rt.last_heard_app_s = now;
        }
        let silent = now - rt.last_heard_app_s > settings.lost_after_s;
        if (silent || !missing.is_empty()) && !status.lost && rt.seen_first_pose {
            status.lost = true;
            let e = SubjectLost {
                subject: entity,
                reason: if missing.is_empty() {
                    format!("no samples for {:.1} s", now - rt.last_heard_app_s)
                } else {
                    format!("source {:?} was removed", missing)
                },
            };
            commands.trigger(e.clone());
            lost.write(e);
        }
        for frame in frames {
            batches
                .entry(rt.worker.clone())
                .or_default()
                .push((rt.id, frame));
            status.frames_submitted += 1;
        }
        if !workers.workers.contains_key(&rt.worker)
            && let Some(w) =
                spawn_worker(&subject.solver, &rt.layout, &rt.anchors, &settings, &models)
        {
            workers.workers.insert(rt.worker.clone(), w);
        }
    }
    for (key, frames) in batches {
        let ids: Vec<SubjectId> = frames.iter().map(|f| f.0).collect();
        let dropped: Vec<SubjectId> = match workers.workers.get_mut(&key) {
            // The model asset is still loading: these frames are dropped and counted.
            None => ids.clone(),
            Some(worker) => {
                if worker.submit(frames) {
                    Vec::new()
                } else {
                    workers.last_batch.get(&key).cloned().unwrap_or_default()
                }
            }
        };
        workers.last_batch.insert(key, ids);
        for sid in dropped {
            count_drop(workers.subject_entities.get(&sid).copied(), &mut subjects);
        }
    }
}

/// Assembles the frames that `pending` (samples in arrival order, none yet pushed) brings due: samples go
/// into the assembler in time order, each frame after the samples up to its own time — an update that
/// brings several frames' samples at once (a slow app frame, a burst from the radio) would otherwise give
/// the earlier frames only samples from their future, which they leave out. Nothing new, no frames: stale
/// data is not resubmitted.
fn assemble_due(
    rt: &mut SubjectRuntime,
    pending: &mut Vec<crate::sim::RangeSample>,
    status: &mut MocapSubjectStatus,
    settings: &MocapSettings,
    frames: &mut Vec<PwdFrame>,
) {
    let (Some(data_now), false) = (rt.newest_t, pending.is_empty()) else {
        return;
    };
    pending.sort_by(|a, b| a.t.total_cmp(&b.t));
    let (due, skipped) = rt
        .clock
        .due(data_now, settings.max_frames_per_update.max(1));
    status.frames_dropped += skipped;
    let mut next = 0;
    for t in due {
        while next < pending.len() && pending[next].t <= t + 1e-9 {
            push_sample(&mut rt.assembler, &pending[next], status);
            next += 1;
        }
        frames.push(rt.assembler.frame_at(t + 1e-9));
    }
    for s in &pending[next..] {
        push_sample(&mut rt.assembler, s, status);
    }
    pending.clear();
}

/// One sample into the assembler; one that cannot be right is skipped and counted by kind.
fn push_sample(
    assembler: &mut FrameAssembler,
    s: &crate::sim::RangeSample,
    status: &mut MocapSubjectStatus,
) {
    match assembler.push(s) {
        Ok(()) => {}
        Err(crate::assemble::SampleError::RateLimited { .. }) => status.samples_rate_limited += 1,
        Err(_) => status.samples_rejected += 1,
    }
}

/// The sum of the sources' setup revisions, which changes whenever one of their setups does; `None` while
/// a source is missing (then the subject is reported lost instead).
fn setup_revision(devices: &UwbDevices, sources: &[SourceId]) -> Option<u64> {
    sources
        .iter()
        .map(|id| devices.get(*id).map(|s| s.setup_revision))
        .sum()
}

/// Starts a subject's assembly, frame clock and solver state afresh.
fn restart(rt: &mut SubjectRuntime, settings: &MocapSettings, workers: &Workers) {
    rt.assembler = FrameAssembler::new(
        rt.layout.sites.len(),
        rt.anchors.clone(),
        settings.pair_timeout_s,
    )
    .with_bounds(rt.bounds);
    rt.clock = FrameClock::new(settings.frame_rate_hz);
    rt.newest_t = None;
    if let Some(w) = workers.workers.get(&rt.worker) {
        w.reset(rt.id);
    }
}

fn count_drop(
    entity: Option<Entity>,
    subjects: &mut Query<(
        Entity,
        &MocapSubject,
        &mut SubjectRuntime,
        &mut MocapSubjectStatus,
    )>,
) {
    if let Some(e) = entity
        && let Ok((_, _, _, mut status)) = subjects.get_mut(e)
    {
        status.frames_dropped += 1;
    }
}
