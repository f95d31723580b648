//! The WiP runtime: a learned [`Solver`] that runs an ONNX model of the WiP contract
//! (docs/wip-contract.md) for every subject, every frame.
//!
//! - [`WipModel`]: a model file read and validated against the contract (no inference engine needed; the
//!   Bevy asset loader uses it too).
//! - [`WipSolver`]: the autoregressive loop on a [`Backend`] (ONNX Runtime or tract, see [`backend`]).
//!   Per subject it keeps the last W predicted full PWDs, the last W measurements and their measured
//!   priors (the model's input windows), the running head–pelvis scale, and its pose smoother's state. Many
//!   subjects are stacked into one batched run by [`Solver::step_many`].
//!
//! The loop, step by step (the Python reference is `training/wip_train/stream.py`; the parity test
//! `tests/wip_runtime.rs` holds the two together within 1e-4):
//! 1. Sanitise: a distance that is NaN, infinite, negative or beyond 300 m is masked, and counted in
//!    [`WipSolver::rejected_distances`]. Anchor–anchor entries come from the rig, never from the radio.
//! 2. Scale: `s` = running mean of the valid pelvis–head (measured nodes 0–1) distances. Before the first
//!    one there is no scale and no pose ([`SolveError::NotEnoughData`]). A first one of 5 m or more, and a
//!    later one more than 50 % from the mean so far, is left out and counted
//!    ([`WipSolver::rejected_scale_ranges`]): one bogus range would otherwise rescale the rest of the take.
//! 3. A frame with no valid measured pair holds the last pose (confidence 0) and leaves the history alone.
//! 4. Start-up (no history, after [`Solver::reset`] or a gap longer than [`WipOptions::reset_after_s`]):
//!    every history slot is the seed PWD — WiP-H: the model's mean body PWD, each joint's anchor ranges
//!    borrowed from its `nearest_site` (masked: the mean of the valid ranges to that anchor), anchor–anchor
//!    from the rig; WiP-SI: the first measurement itself — and every measurement slot is the first
//!    measurement (and its measured prior). Each frame's measured prior — the sites placed by least squares
//!    from that frame's ranges, with the model's `measured_prior` settings ([`crate::solve::multilateration`])
//!    — is computed once, when the frame arrives, and enters the window with it. Why a seed rather than MDS: the model was trained to refine from exactly this start
//!    (the same rule runs in training's evaluator), and it needs no full-body guess the sensors cannot give.
//! 5. Run, push the predicted PWD into the history, multiply the pose by `s`, fuse its sites with the
//!    site tracker's estimates ([`WipOptions::site_tracker`]; or, without it, the frame's own
//!    multilateration) weighed against the model's running site error ([`WipOptions::site_fusion`], see
//!    [`crate::solve::site_fusion`]; with fixed-lag smoothing, fusion runs on the smoothed pose with the
//!    tracker's fixed-lag estimates of the same frame), smooth it
//!    ([`WipOptions::smoothing`]: a One-Euro filter per joint on the frames' timestamps, or fixed-lag,
//!    which returns the pose `delay_s` older and [`crate::solve::SolveError::Delayed`] until one is due;
//!    `None` = off, see [`crate::solve::smoothing`]) and place it in the world through the anchors' frame.
//!
//! A non-finite model output resets that subject and holds its last pose: no NaN ever reaches a [`Pose`].

pub mod backend;
pub mod contract;
pub mod onnx_file;

#[cfg(feature = "wip-runtime")]
mod solver;

pub use backend::{ActiveBackend, Backend, BackendError, active_backend, onnxruntime_candidates};
pub use contract::{Contract, ContractError, SUPPORTED_CONTRACT_VERSIONS, Variant};
#[cfg(feature = "wip-runtime")]
pub use solver::{StepTiming, WipSolver};

use crate::solve::site_fusion::SiteFusion;
use crate::solve::smoothing::Smoothing;
use std::path::Path;
use std::sync::Arc;

/// A WiP model file, read and validated against the contract.
#[derive(Clone, Debug)]
pub struct WipModel {
    /// The validated contract.
    pub contract: Contract,
    /// Where it came from (a path, or a name given with the bytes).
    pub source: String,
    bytes: Arc<[u8]>,
}

/// The shipped WiP-H model (`assets/models/wip_h_feet.onnx`), built into the library.
pub const BUILTIN_WIP_H_FEET: &[u8] = include_bytes!("../../../assets/models/wip_h_feet.onnx");
/// The shipped WiP-SI model (`assets/models/wip_si.onnx`), built into the library.
pub const BUILTIN_WIP_SI: &[u8] = include_bytes!("../../../assets/models/wip_si.onnx");

impl WipModel {
    /// The built-in WiP-H model for the `feet` layout (see `assets/models/README.md`).
    pub fn builtin_human() -> Self {
        Self::from_bytes(BUILTIN_WIP_H_FEET.to_vec(), "wip_h_feet.onnx")
            .expect("the shipped WiP-H model follows the contract")
    }

    /// The built-in shape-invariant WiP-SI model (six sites, any morphology).
    pub fn builtin_shape_invariant() -> Self {
        Self::from_bytes(BUILTIN_WIP_SI.to_vec(), "wip_si.onnx")
            .expect("the shipped WiP-SI model follows the contract")
    }

    /// `wip` / `wip-h` (built-in WiP-H), `wip-si` (built-in WiP-SI), or a path to an `.onnx` file.
    pub fn open(name: &str) -> Result<Self, WipError> {
        match name {
            "wip" | "wip-h" => Ok(Self::builtin_human()),
            "wip-si" => Ok(Self::builtin_shape_invariant()),
            path => Self::from_file(path),
        }
    }

    /// Reads and validates a model file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, WipError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| WipError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_bytes(bytes, &path.display().to_string())
    }

    /// Validates a model held in memory; `source` names it in errors.
    pub fn from_bytes(bytes: impl Into<Arc<[u8]>>, source: &str) -> Result<Self, WipError> {
        let bytes = bytes.into();
        let contract = Contract::from_bytes(&bytes, source)?;
        Ok(Self {
            contract,
            source: source.into(),
            bytes,
        })
    }

    /// The file's bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// A short name for reports: the file name without its directory.
    pub fn name(&self) -> String {
        Path::new(&self.source)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| self.source.clone())
    }
}

/// Runtime settings of a [`WipSolver`].
#[derive(Clone, Debug)]
pub struct WipOptions {
    /// The inference engine.
    pub backend: Backend,
    /// The rig's anchors (the model works in their frame).
    pub anchors: crate::skeleton::Anchors,
    /// Pose smoothing (live One-Euro, or fixed-lag with a delay); `None` turns it off.
    pub smoothing: Option<Smoothing>,
    /// Measured-site fusion: each raw pose's sensor sites pulled towards where that frame's ranges put
    /// them, before smoothing ([`crate::solve::site_fusion`]); `None` turns it off.
    pub site_fusion: Option<SiteFusion>,
    /// Where site fusion's measurements come from: the site tracker with these settings
    /// ([`crate::solve::site_tracker`]; by default [`crate::solve::TrackerSettings::for_fusion`]; its mode
    /// follows `smoothing`: with fixed-lag smoothing the tracker smooths over the same delay), fused with
    /// the smoothed pose of the frame both show; or, with `None`, each frame's own multilateration, fused
    /// with the raw pose before smoothing.
    pub site_tracker: Option<crate::solve::TrackerSettings>,
    /// With a site tracker running (`site_fusion` and `site_tracker` set), the graph's measured prior
    /// takes each ranged site from the tracker's causal estimate instead of the frame's own least squares
    /// (the contract's `measured_prior` block says how that placement is made; the tracker's is steadier
    /// and weighs outliers down). On by default: live jerk about halves on the training lab's held-out
    /// motion with EEE within 0.1 cm, for 0.25 cm of GTE on another lab's (the model card).
    pub tracker_prior: bool,
    /// With a site tracker running, the distances of the current frame that the network reads are those
    /// between the tracker's causal estimates of each ranged pair's two ends (a pair with a lost site
    /// keeps its range) instead of the ranges themselves. The network was trained on unbiased range
    /// noise; a range through the body (NLoS) is always longer, and read raw it is taken for the body's
    /// shape, while the tracker weighs it down. On by default: under realistic noise, live EEE on the
    /// training lab's held-out motion 16.5 → 13.5 cm, on another lab's 16.5 → 15.5 cm; under the paper's
    /// unbiased noise it changes nothing measurable (the model card).
    pub tracker_ranges: bool,
    /// With a site tracker running, these sites (indices into the layout) are feet whose stance the
    /// tracker tests with these settings ([`crate::solve::SiteTracker::with_feet`]): a planted foot is
    /// held still and on the floor in what fusion measures. `None` by default; a quadruped's four paws,
    /// whose heights floor anchors barely see, gain most.
    pub tracker_feet: Option<(Vec<usize>, crate::solve::StanceSettings)>,
    /// A subject whose frames stop for longer than this (seconds) starts afresh.
    pub reset_after_s: f64,
    /// Threads one inference may use (1 keeps a game's other cores free).
    pub threads: usize,
}

impl WipOptions {
    /// Defaults for a rig: automatic backend, site fusion and the default One-Euro smoothing, reset after
    /// 0.5 s, one thread.
    pub fn new(anchors: crate::skeleton::Anchors) -> Self {
        Self {
            backend: Backend::Auto,
            anchors,
            smoothing: Some(Smoothing::default()),
            site_fusion: Some(SiteFusion::default()),
            site_tracker: Some(crate::solve::TrackerSettings::for_fusion()),
            tracker_prior: true,
            tracker_ranges: true,
            tracker_feet: None,
            reset_after_s: 0.5,
            threads: 1,
        }
    }
}

/// Why a WiP model or runtime could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WipError {
    /// The model file could not be read.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        message: String,
    },
    /// The model does not follow the contract.
    #[error(transparent)]
    Contract(#[from] ContractError),
    /// No inference backend.
    #[error(transparent)]
    Backend(#[from] BackendError),
    /// The backend refused the model.
    #[error("{model}: {backend} could not load the model: {message}")]
    Session {
        /// The model.
        model: String,
        /// The backend.
        backend: String,
        /// Its message.
        message: String,
    },
    /// The model does not fit the sensor layout it was asked to serve.
    #[error("{model}: {message}")]
    Layout {
        /// The model.
        model: String,
        /// What does not fit.
        message: String,
    },
    /// The options are unusable.
    #[error("WiP options: {0}")]
    Options(#[from] crate::SettingError),
    /// The model loads but answers a probe input (a subject standing among the anchors, exact ranges) with
    /// NaN or infinite values: its weights are broken, and it would give no pose for any frame.
    #[error("{model}: the model returns non-finite values on a probe input (broken weights?)")]
    Probe {
        /// The model.
        model: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_models_follow_the_contract() {
        assert_eq!(WipModel::builtin_human().contract.variant, Variant::Human);
        let si = WipModel::builtin_shape_invariant();
        assert_eq!(si.contract.variant, Variant::ShapeInvariant);
        assert_eq!(si.contract.nodes(), si.contract.measured());
    }

    #[test]
    fn unreadable_and_foreign_model_files_are_named() {
        let e = WipModel::from_file("/nonexistent/m.onnx").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/m.onnx"), "{e}");
        let e = WipModel::from_bytes(b"PK\x03\x04 zip".to_vec(), "x.onnx").unwrap_err();
        assert!(
            e.to_string().contains("x.onnx") && e.to_string().contains("byte"),
            "{e}"
        );
        let full = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/wip/tiny_h.onnx"
        ))
        .unwrap();
        let e = WipModel::from_bytes(full[..full.len() / 2].to_vec(), "half.onnx").unwrap_err();
        assert!(e.to_string().contains("half.onnx"), "{e}");
    }
}
