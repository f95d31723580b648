//! # wip_mocap
//!
//! Motion capture from UWB pairwise distances. Six tags on a body (pelvis, head, wrists, feet) range each
//! other and three or more ground anchors; solvers turn the noisy distance matrices into joint positions in the
//! anchors' world frame.
//!
//! This crate's engine-agnostic core (everything but [`crate::bevy`]) covers the data flow of one frame:
//!
//! ```text
//! device (UWB sources) or motion (BVH → SMPL-24 clip) ─▶ sim (UWB ranges + noise)
//!        ─▶ assemble (PwdFrame + mask) ─▶ solve (Solver: site tracker, WiP model, geometry) ─▶ Pose
//!        ─▶ rig / animal (retargeting, IK, contacts) ─▶ metrics; pipeline runs them offline
//! ```
//!
//! The layers, lowest first; each imports only those before it (tests aside): `linalg`, `skeleton` → `pwd`,
//! `motion`, `metrics` → `sim`, `recording` → `assemble` → `solve`, `ik`, `calibrate` → `rig` → `animal`,
//! `stream` → `device` → `pipeline` → `bevy`. `docs/architecture.md` draws them.
//!
//! The Bevy layer ([`crate::bevy`], feature `bevy`) wraps it as `WipMocapPlugin`: sources as a resource,
//! subjects as entities, inference on worker threads, poses as components. The smallest app that moves:
//!
//! ```no_run
//! # #[cfg(feature = "bevy")] {
//! use bevy::prelude::*;
//! use wip_mocap::bevy::{MocapPose, WipMocapPlugin};
//!
//! App::new()
//!     .add_plugins(DefaultPlugins)
//!     // The built-in simulator and walk, reconstructed by the built-in WiP-H model.
//!     .add_plugins(WipMocapPlugin::new().with_source("sim://demo"))
//!     .add_systems(Update, |poses: Query<&MocapPose>| {
//!         for pose in &poses {
//!             info!("pelvis at {:?}", pose.joints.first());
//!         }
//!     })
//!     .run();
//! # }
//! ```
//!
//! - [`skeleton`]: SMPL-24, sensor layouts (`feet`, `knees`, declared ones), anchors.
//! - [`motion`]: BVH read/write, forward kinematics, skeleton maps, units and axes, resampling, datasets.
//! - [`sim`]: the UWB simulator and its noise models (`clean`, `paper`, `realistic`).
//! - [`assemble`]: asynchronous range samples → fixed-rate [`pwd::PwdFrame`]s.
//! - [`solve`]: the [`solve::Solver`] trait, the site tracker ([`solve::SiteTracker`]), the WiP runtime
//!   ([`solve::wip`]: ONNX Runtime or tract), the geometric solvers ([`solve::MdsProcrustes`],
//!   [`solve::MultilaterationSolver`]), and [`solve::SolverWorker`] to run any solver off-thread.
//! - [`metrics`]: the project's metrics (`docs/metrics.md`).
//! - [`recording`]: the CSV recording format.
//! - [`ik`]: FABRIK (chains with poles, and trees with several end-effectors), CCD and two-bone IK on
//!   joint positions, with hinge and cone limits.
//! - [`rig`]: glTF rig skeletons, the generator of the project's own rigs, humanoid retargeting, glTF
//!   animation and BVH export.
//! - [`animal`]: quadruped layouts, foot contacts and locking, gait cycles, procedural gaits, and quadruped
//!   retargeting ([`animal::retarget`]).
//! - [`stream`]: live poses out of the process, as VMC and as VRChat's OSC trackers, with bone rotations
//!   from the same retargeting and IK as every rig.
//! - [`pipeline`]: the offline pipelines behind `wip-mocap eval`, `drive` and `bench`.
//! - [`calibrate`]: setup from the ranges themselves: the anchors' self-survey.
//! - [`device`]: UWB sources (CDP over UDP, NLink and text over serial, replays, the simulator), the
//!   capture setup (which device sits where), and the recorder.
//!
//! Conventions: metres and seconds; world frame right-handed, Y up, floor at y = 0, origin at the first
//! anchor, +X towards the second; joints in SMPL-24 order ([`skeleton::SMPL24_NAMES`]).
//!
//! ```
//! use wip_mocap::{motion::{demo::demo_bvh, clip_from_bvh, ClipOptions}, pipeline::eval::{evaluate_clip, EvalConfig, Placement},
//!     sim::NoiseModel, skeleton::{Anchors, SensorLayout}, solve::MdsProcrustes};
//!
//! let clip = clip_from_bvh(&demo_bvh(5.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
//! let cfg = EvalConfig { layout: SensorLayout::feet(), anchors: Anchors::square(3.0), placement: Placement::Centred,
//!     noise: NoiseModel::Clean, seed: 0, pair_timeout_s: 0.2 };
//! let mut solver = MdsProcrustes::new(cfg.layout.clone(), cfg.anchors.clone());
//! let m = evaluate_clip(&clip, &mut solver, 0, &cfg);
//! assert!(m.eee.unwrap() < 1e-4); // clean ranges: the sites come back to within 0.1 mm
//! ```
#![warn(missing_docs)]

pub mod animal;
pub mod assemble;
#[cfg(feature = "bevy")]
pub mod bevy;
pub mod calibrate;
pub mod device;
mod error;
pub mod ik;
pub mod linalg;
pub mod metrics;
pub mod motion;
pub mod pipeline;
pub mod pwd;
pub mod recording;
pub mod rig;
pub mod sim;
pub mod skeleton;
pub mod solve;
pub mod stream;

pub use error::SettingError;
#[cfg(test)]
mod test_support;

/// What most users of the crate need, in one import: `use wip_mocap::prelude::*;`.
///
/// With the `bevy` feature it holds the plugin group, its sub-plugins and sets, and every component,
/// resource and message a game uses; always the core types a pose, a solver and a stream are made of.
pub mod prelude {
    pub use crate::SettingError;
    #[cfg(all(feature = "bevy", feature = "wip-runtime"))]
    pub use crate::bevy::TakeExport;
    #[cfg(feature = "bevy")]
    pub use crate::bevy::{
        DeviceConnected, DeviceDisconnected, DeviceError, MocapDevicesPlugin, MocapError,
        MocapGait, MocapGizmos, MocapGizmosPlugin, MocapJoint, MocapJointsPlugin, MocapPose,
        MocapQuadruped, MocapQuadrupedPlugin, MocapReconstructionPlugin, MocapRig, MocapRigPlugin,
        MocapSettings, MocapStream, MocapStreamPlugin, MocapStreamStatus, MocapSubject,
        MocapSubjectStatus, MocapSystems, SourceId, SubjectFound, SubjectLost, SubjectSolver,
        UwbDevices, WipMocapPlugin,
    };
    pub use crate::device::setup::CaptureSetup;
    pub use crate::skeleton::{Anchors, SensorLayout};
    pub use crate::solve::{Pose, SiteTracker, Solver, TrackerSettings};
    pub use crate::stream::{StreamSettings, VrchatTracker, VrchatTrackers};
}
