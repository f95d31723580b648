//! Solvers: PWD frames in, poses out.
//!
//! A [`Solver`] keeps per-subject state (keyed by [`SubjectId`]) so one instance can serve many subjects.
//! Geometric solvers reconstruct the sensor sites only; learned ones (WiP) the full body — a [`Pose`] says
//! which of its joints are real through [`Pose::valid`] and the solver through [`Solver::reconstructs`].

pub mod body_shadow;
pub mod mds;
pub mod multilateration;
pub mod site_fusion;
pub mod site_tracker;
pub mod smoothing;
pub mod stance;
pub mod trilateration;
pub mod wip;
pub mod worker;

pub use body_shadow::{BodyShadow, ShadowUse};
pub use mds::MdsProcrustes;
pub use multilateration::MultilaterationSolver;
pub use site_tracker::{SiteTracker, TrackerMode, TrackerSettings};
pub use stance::{Stance, StanceSettings, person_stance};
pub use worker::{SolverWorker, WorkerOutput, WorkerStats};

use crate::pwd::PwdFrame;
use glam::DVec3;

/// Identifies a subject within a solver.
pub type SubjectId = u32;

/// What a solver's poses contain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reconstructs {
    /// Every joint of the layout's joint set.
    FullBody,
    /// Only the layout's sensor sites; other joints are marked invalid.
    SitesOnly,
}

/// One reconstructed pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    /// Time of the frame it was solved from, seconds.
    pub t: f64,
    /// Joint positions in the world (anchor) frame, metres; one per joint of the layout's joint set.
    /// Invalid joints hold a finite placeholder (the root site's position), never NaN.
    pub joints: Vec<DVec3>,
    /// Which joints were reconstructed.
    pub valid: Vec<bool>,
    /// 0 (a guess or a held pose) to 1 (all pairs measured and consistent).
    pub confidence: f32,
    /// True when the pose is placed in the anchors' frame; false when only its shape is known.
    pub world_anchored: bool,
    /// Per sensor site (layout order), whether it stands on the ground, for the sites the solver tests
    /// (the site tracker's feet: [`SiteTracker::with_feet`]); empty when it tests none.
    pub stance: Vec<Option<Stance>>,
}

impl Pose {
    /// A pose of the sensor sites only: `sites[k]` is site `k`'s position (in `layout`'s site order), `None`
    /// where it is not known. Every other joint holds the first known site, a finite placeholder, and is
    /// invalid. `None` when no site is known.
    pub fn of_sites(
        t: f64,
        layout: &crate::skeleton::SensorLayout,
        sites: &[Option<DVec3>],
        confidence: f32,
        world_anchored: bool,
    ) -> Option<Self> {
        let placeholder = sites.iter().flatten().next().copied()?;
        let mut joints = vec![placeholder; layout.joints.len()];
        let mut valid = vec![false; joints.len()];
        for (site, j) in sites.iter().zip(layout.site_joints()) {
            if let Some(p) = site {
                joints[j] = *p;
                valid[j] = true;
            }
        }
        Some(Self {
            t,
            joints,
            valid,
            confidence,
            world_anchored,
            stance: Vec::new(),
        })
    }
}

/// Why a solver produced no pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The frame's node count does not match the solver's layout.
    #[error("frame has {got} sites, the solver's layout has {expected}")]
    WrongShape {
        /// Sites the layout expects.
        expected: usize,
        /// Sites the frame has.
        got: usize,
    },
    /// Not enough valid pairs to place anything, and no earlier pose to hold.
    #[error("subject {subject}: only {measured} valid pairs at t={t} and no earlier pose to hold")]
    NotEnoughData {
        /// The subject.
        subject: SubjectId,
        /// Valid measured pairs in the frame.
        measured: usize,
        /// Frame time.
        t: f64,
    },
    /// The solver's fixed-lag smoothing is still waiting out its delay: the first pose of a subject (or of
    /// a fresh start) comes `delay_s` after its first frame.
    #[error(
        "subject {subject}: fixed-lag smoothing shows poses {delay_s} s late; none is due yet at t={t}"
    )]
    Delayed {
        /// The subject.
        subject: SubjectId,
        /// Frame time.
        t: f64,
        /// The smoothing's delay, seconds.
        delay_s: f64,
    },
    /// The solver's engine failed (a learned model's inference, a worker that stopped).
    #[error("solver runtime: {0}")]
    Runtime(String),
}

impl SolveError {
    /// `Ok` when `frame` has the `expected` number of sites, else [`SolveError::WrongShape`]: the check every
    /// solver makes before reading a frame.
    pub fn check_sites(expected: usize, frame: &PwdFrame) -> Result<(), SolveError> {
        if frame.sites == expected {
            Ok(())
        } else {
            Err(SolveError::WrongShape {
                expected,
                got: frame.sites,
            })
        }
    }
}

/// A reconstruction algorithm with per-subject state.
pub trait Solver: Send {
    /// Name for reports (`mds`, a model file, …).
    fn name(&self) -> String;
    /// Whether poses hold the full body or the sites only.
    fn reconstructs(&self) -> Reconstructs;
    /// Solves one frame of one subject, updating that subject's state.
    fn step(&mut self, subject: SubjectId, frame: &PwdFrame) -> Result<Pose, SolveError>;
    /// Forgets a subject's state (after a gap, or when the subject leaves).
    fn reset(&mut self, subject: SubjectId);
    /// Ends a subject's stream (a recording's last frame): returns the poses the solver still holds back,
    /// oldest first (a fixed-lag smoother's last `delay_s`), and forgets the subject. Solvers that hold
    /// nothing back keep this default, which only resets.
    fn flush(&mut self, subject: SubjectId) -> Vec<Pose> {
        self.reset(subject);
        Vec::new()
    }
    /// Solves one frame for each of several subjects; solvers that batch override this.
    fn step_many(&mut self, frames: &[(SubjectId, &PwdFrame)]) -> Vec<Result<Pose, SolveError>> {
        frames.iter().map(|(s, f)| self.step(*s, f)).collect()
    }
}
