//! The Bevy layer: [`WipMocapPlugin`], a [`PluginGroup`] over the engine-agnostic core.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use wip_mocap::bevy::{MocapPose, WipMocapPlugin};
//!
//! fn main() {
//!     App::new()
//!         .add_plugins(DefaultPlugins)
//!         // The built-in simulator walking the built-in motion, reconstructed by the built-in WiP-H model.
//!         .add_plugins(WipMocapPlugin::new().with_source("sim://demo"))
//!         .add_systems(Update, |poses: Query<&MocapPose>| {
//!             for p in &poses {
//!                 if let Some(head) = p.joints.get(15) {
//!                     info!("head at {head} (t = {:.2} s, latency {:.1} ms)", p.t, p.latency_s * 1e3);
//!                 }
//!             }
//!         })
//!         .run();
//! }
//! ```
//!
//! # Sub-plugins (each can be replaced or disabled through the group's builder)
//!
//! | plugin | what it adds |
//! |---|---|
//! | [`MocapDevicesPlugin`] | the [`UwbDevices`] resource and the device messages |
//! | [`MocapReconstructionPlugin`] | [`MocapSubject`] → [`MocapPose`], solvers on worker threads, the `.onnx` asset loader |
//! | [`MocapJointsPlugin`] | the IK hook: [`MocapJoint`] entities follow their subject's joints |
//! | [`MocapRigPlugin`] | [`MocapRig`]: a spawned humanoid glTF rig follows its subject (retargeting + limb IK) |
//! | [`MocapQuadrupedPlugin`] | [`MocapQuadruped`]: a spawned quadruped glTF rig follows its subject's sites (contacts, foot locking, gait phase in [`MocapGait`], quadruped IK) |
//! | [`MocapStreamPlugin`] | [`MocapStream`]: a subject's poses sent out as VMC and VRChat OSC trackers over UDP, [`MocapStreamStatus`] |
//! | [`MocapGizmosPlugin`] | debug gizmos: bones, sites, anchors, links coloured by quality and age |
//! | `MocapUiPlugin` (feature `egui`) | egui panels: devices (status, per-link rate, age, quality, buttons that record a take and export it to glTF and BVH, check the tags' placement, assign the tags and survey the anchors) and subjects (solver, latency, dropped frames) |
//!
//! # Systems, schedules and sets
//!
//! | system | schedule | set | does |
//! |---|---|---|---|
//! | `open_startup_sources` | `Startup` | — | opens the sources and spawns the subjects the plugin was configured with |
//! | `read_devices` | `PreUpdate` | [`MocapSystems::ReadDevices`] | drains every source, routes samples to subjects (and to a running recording, placement check, tag assignment or anchor survey), updates link stats, writes and triggers [`DeviceConnected`] / [`DeviceDisconnected`] / [`DeviceError`] (the same error at most once a second per source) |
//! | `collect_poses` | `PreUpdate` | [`MocapSystems::Reconstruct`] | applies the newest finished reconstruction to [`MocapPose`], writes and triggers [`SubjectFound`] |
//! | `submit_frames` | `PreUpdate` | [`MocapSystems::Reconstruct`] (after `collect_poses`) | forgets despawned subjects, applies changed [`MocapSettings`] to running subjects (assembly restarts, solvers are rebuilt), assembles due frames and hands them to the solver workers without waiting; writes and triggers [`SubjectLost`] |
//! | `send_streams` | `PreUpdate` | [`MocapSystems::Stream`] | (re)opens each changed [`MocapStream`], sends each new pose (or "tracking lost"), updates [`MocapStreamStatus`] |
//! | `drive_joints` | `PostUpdate` | [`MocapSystems::SolveIk`] | writes the `Transform` of every [`MocapJoint`] |
//! | `follow_named_subjects::<MocapRig>` | `PostUpdate` | [`MocapSystems::SolveIk`] (before `drive_rigs`) | points each [`MocapRig::following`] a name at the subject of that name, again when it is replaced |
//! | `drive_rigs` | `PostUpdate` | [`MocapSystems::SolveIk`] (after `AnimationSystems`) | binds each [`MocapRig`]'s joints by `Name`, pauses its `AnimationPlayer`s, writes its joints' `Transform`s |
//! | `follow_named_subjects::<MocapQuadruped>` | `PostUpdate` | [`MocapSystems::Gait`] (before `bind_quadrupeds`) | the same for each [`MocapQuadruped::following`] a name |
//! | `bind_quadrupeds` | `PostUpdate` | [`MocapSystems::Gait`] (before `quadruped_gait`) | reads each [`MocapQuadruped`] made by `for_subject` from its spawned scene, once |
//! | `quadruped_gait` | `PostUpdate` | [`MocapSystems::Gait`] | foot contacts, gait averaging, locking, strikes, phase and pattern of each [`MocapQuadruped`] into its [`MocapGait`] |
//! | `drive_quadrupeds` | `PostUpdate` | [`MocapSystems::SolveIk`] | binds each [`MocapQuadruped`]'s joints, writes them from quadruped IK |
//! | `draw_mocap_gizmos` | `PostUpdate` | [`MocapSystems::Gizmos`] | draws the debug gizmos |
//! | `mocap_panels` (feature `egui`) | `EguiPrimaryContextPass` | — | draws the egui panels |
//!
//! Set order: `ReadDevices` → `Reconstruct` → `Stream` in `PreUpdate` (so `Update` systems see this frame's pose);
//! `Gait` → `SolveIk` → `Gizmos` in `PostUpdate`, all before `TransformSystems::Propagate`. `Gait` is where
//! foot contacts and gait phase are computed, before IK uses them.
//!
//! # Messages and events
//!
//! Device and subject changes are written as messages (read them with a `MessageReader`) and triggered
//! as events for observers: `app.add_observer(|e: On<SubjectLost>| …)`, or on the subject itself with
//! `commands.entity(subject).observe(|e: On<SubjectLost>| …)` ([`SubjectLost`] and [`SubjectFound`] are
//! entity events on the subject; the device events are global).
//!
//! # Time
//!
//! Frames are assembled on the data's own clock: a subject's frame clock (30 Hz by default) advances with
//! the newest sample time of its sources, never with the game's frame rate. Live sources stamp samples on
//! the device layer's monotonic clock; [`UwbDevices::add_simulated`] releases a simulated motion in step
//! with the app's `Time` and stamps samples with the motion's own time, which makes headless tests under
//! `TimeUpdateStrategy::ManualDuration` deterministic.

mod asset;
mod devices;
mod error;
#[cfg(feature = "wip-runtime")]
mod export;
mod follow;
mod gizmos;
mod joints;
mod quadruped;
mod reconstruction;
mod rig;
mod stream;
#[cfg(feature = "egui")]
mod ui;

pub use asset::{WipModelAsset, WipModelLoader};
pub use devices::{
    AssignStatus, CalibrationStatus, DeviceConnected, DeviceDisconnected, DeviceError,
    DeviceSource, DeviceStatus, LinkStats, MAX_OTHER_LINKS, MocapDevicesPlugin, PlacementStatus,
    SourceId, SurveyStatus, UwbDevices,
};
pub use error::MocapError;
#[cfg(feature = "wip-runtime")]
pub use export::{RigBytes, TakeExport};
pub use gizmos::{MocapGizmos, MocapGizmosPlugin};
pub use joints::{MocapJoint, MocapJointsPlugin, spawn_joint_proxies};
pub use quadruped::{MocapGait, MocapQuadruped, MocapQuadrupedPlugin};
pub use reconstruction::{
    MocapPose, MocapReconstructionPlugin, MocapSettings, MocapSubject, MocapSubjectStatus,
    SolverFactory, SubjectFound, SubjectLost, SubjectSolver,
};
pub use rig::{MocapRig, MocapRigPlugin};
pub use stream::{MocapStream, MocapStreamPlugin, MocapStreamStatus};
#[cfg(feature = "egui")]
pub use ui::MocapUiPlugin;

use bevy::app::PluginGroupBuilder;
use bevy::prelude::*;
use bevy::transform::TransformSystems;
use std::path::Path;

/// The plugin's system sets, in the order they run (see the module docs for the schedules).
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MocapSystems {
    /// `PreUpdate`: drain the UWB sources and route their samples to subjects.
    ReadDevices,
    /// `PreUpdate`, after `ReadDevices`: apply finished poses, submit new frames to the solvers.
    Reconstruct,
    /// `PreUpdate`, after `Reconstruct`: send new poses out (VMC, VRChat OSC).
    Stream,
    /// `PostUpdate`, before `SolveIk`: foot contacts and gait (an ordering point for such systems).
    Gait,
    /// `PostUpdate`, before `TransformSystems::Propagate`: write joint `Transform`s from poses.
    SolveIk,
    /// `PostUpdate`, after `SolveIk`: debug drawing.
    Gizmos,
}

/// Marks that the set order is configured.
#[derive(Resource)]
struct MocapSetsConfigured;

/// Configures the set order once, whichever sub-plugins are enabled.
pub(crate) fn ensure_sets(app: &mut App) {
    if app.world().contains_resource::<MocapSetsConfigured>() {
        return;
    }
    app.insert_resource(MocapSetsConfigured);
    app.configure_sets(
        PreUpdate,
        (
            MocapSystems::ReadDevices,
            MocapSystems::Reconstruct,
            MocapSystems::Stream,
        )
            .chain(),
    );
    app.configure_sets(
        PostUpdate,
        (
            MocapSystems::Gait,
            MocapSystems::SolveIk,
            MocapSystems::Gizmos,
        )
            .chain()
            .before(TransformSystems::Propagate),
    );
}

/// A source the plugin opens at start-up, with the subjects it spawns for it.
#[derive(Clone, Debug)]
pub(crate) struct StartupSource {
    pub(crate) uri: String,
    pub(crate) setup: Option<crate::device::setup::CaptureSetup>,
    /// The setup file it came from, where calibrations are saved.
    pub(crate) setup_file: Option<std::path::PathBuf>,
    /// Sources of one group (one setup file) feed the same subjects.
    pub(crate) group: usize,
}

/// Everything the plugin needs: add it to an app that has Bevy's `DefaultPlugins` (or `MinimalPlugins`
/// plus `AssetPlugin` and `TransformPlugin` for headless use).
#[derive(Clone, Debug, Default)]
pub struct WipMocapPlugin {
    settings: MocapSettings,
    startup: Vec<StartupSource>,
}

impl WipMocapPlugin {
    /// No sources yet; add them here or at run time through [`UwbDevices`].
    pub fn new() -> Self {
        Self::default()
    }

    /// Opens `uri` at start-up and spawns a subject for each subject of its capture setup (the simulator implies
    /// its setup; other sources need [`WipMocapPlugin::with_setup`] or a setup file).
    pub fn with_source(mut self, uri: &str) -> Self {
        let group = self.startup.len();
        self.startup.push(StartupSource {
            uri: uri.into(),
            setup: None,
            setup_file: None,
            group,
        });
        self
    }

    /// Opens `uri` at start-up with an explicit capture setup, spawning its subjects.
    pub fn with_setup(mut self, uri: &str, setup: crate::device::setup::CaptureSetup) -> Self {
        let group = self.startup.len();
        self.startup.push(StartupSource {
            uri: uri.into(),
            setup: Some(setup),
            setup_file: None,
            group,
        });
        self
    }

    /// Reads a capture setup file (see `assets/config/setup.example.toml`): its `sources` are opened at start-up and
    /// its subjects spawned with the solvers it names.
    pub fn from_setup_file(path: impl AsRef<Path>) -> Result<Self, MocapError> {
        let setup = crate::device::setup::CaptureSetup::read(
            path.as_ref(),
            &crate::skeleton::LayoutRegistry::default(),
        )?;
        if setup.sources.is_empty() {
            return Err(MocapError::NoSources {
                path: path.as_ref().to_path_buf(),
            });
        }
        let mut plugin = Self::new();
        for uri in &setup.sources {
            plugin.startup.push(StartupSource {
                uri: uri.clone(),
                setup: Some(setup.clone()),
                setup_file: Some(path.as_ref().to_path_buf()),
                group: 0,
            });
        }
        Ok(plugin)
    }

    /// Replaces the reconstruction settings.
    pub fn with_settings(mut self, settings: MocapSettings) -> Self {
        self.settings = settings;
        self
    }
}

impl PluginGroup for WipMocapPlugin {
    fn build(self) -> PluginGroupBuilder {
        let group = PluginGroupBuilder::start::<Self>()
            .add(MocapDevicesPlugin)
            .add(MocapReconstructionPlugin {
                settings: self.settings,
                startup: self.startup,
            })
            .add(MocapJointsPlugin)
            .add(MocapRigPlugin)
            .add(MocapQuadrupedPlugin)
            .add(MocapStreamPlugin)
            .add(MocapGizmosPlugin);
        #[cfg(feature = "egui")]
        let group = group.add(MocapUiPlugin);
        group
    }
}
