//! Takes recorded in the app exported to an animation without blocking a frame (feature `wip-runtime`).

use super::MocapError;
use crate::pipeline::drive::{ExportedTake, export_take};
use crate::skeleton::{Anchors, SensorLayout};
use crate::solve::Solver;
use crate::solve::smoothing::Smoothing;
use crate::solve::wip::{WipModel, WipOptions, WipSolver};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

/// A recorded take (as [`UwbDevices::stop_recording`](super::UwbDevices::stop_recording) returns it) being
/// exported on a thread of its own: the built-in WiP-H solves it again with fixed-lag smoothing (the take
/// is complete, so each pose may wait for the frames after it) onto a humanoid rig, written as an animated
/// glTF and as BVH beside the take (`take.csv` → `take.glb`, `take.bvh`). An existing file of those names
/// is replaced.
///
/// ```no_run
/// # use wip_mocap::bevy::TakeExport;
/// let mut export = TakeExport::start("take.csv", None); // the project's humanoid
/// // … each frame, until it answers:
/// if let Some(done) = export.poll() {
///     match done {
///         Ok(take) => println!("{} frames", take.report.frames),
///         Err(e) => eprintln!("{e}"),
///     }
/// }
/// ```
#[derive(Debug)]
pub struct TakeExport {
    glb: PathBuf,
    bvh: PathBuf,
    job: Option<JoinHandle<Result<ExportedTake, String>>>,
}

/// A humanoid rig given as its `.glb` bytes and a name for messages.
pub type RigBytes = (Vec<u8>, String);

impl TakeExport {
    /// Starts exporting `take` onto `rig` (`None`: the project's generated humanoid,
    /// [`crate::rig::generate::humanoid`]).
    pub fn start(take: impl AsRef<Path>, rig: Option<RigBytes>) -> Self {
        let take = take.as_ref().to_path_buf();
        let (glb, bvh) = (take.with_extension("glb"), take.with_extension("bvh"));
        let (out_glb, out_bvh) = (glb.clone(), bvh.clone());
        let job = std::thread::spawn(move || {
            let (bytes, name) = match rig {
                Some(rig) => rig,
                None => (
                    crate::rig::generate::humanoid().to_glb()?,
                    "the project's humanoid".to_string(),
                ),
            };
            export_take(
                &take,
                &bytes,
                &name,
                None,
                wip_h_fixed_lag,
                30.0,
                &out_glb,
                Some(&out_bvh),
            )
        });
        Self {
            glb,
            bvh,
            job: Some(job),
        }
    }

    /// Where the glTF and the BVH are written.
    pub fn outputs(&self) -> (&Path, &Path) {
        (&self.glb, &self.bvh)
    }

    /// The outcome once the export has finished (given once; `None` before and after).
    pub fn poll(&mut self) -> Option<Result<ExportedTake, MocapError>> {
        if !self.job.as_ref()?.is_finished() {
            return None;
        }
        Some(self.wait_finished())
    }

    /// Waits for the export to finish (for headless tools; an app polls).
    pub fn wait(mut self) -> Result<ExportedTake, MocapError> {
        self.wait_finished()
    }

    fn wait_finished(&mut self) -> Result<ExportedTake, MocapError> {
        let job = self.job.take().ok_or(MocapError::Export(
            "the export's outcome was already taken".into(),
        ))?;
        match job.join() {
            Ok(outcome) => outcome.map_err(MocapError::Export),
            Err(_) => Err(MocapError::Export(format!(
                "the export to {} stopped with a panic",
                self.glb.display()
            ))),
        }
    }
}

/// The built-in WiP-H with fixed-lag smoothing, for a take's layout and anchors.
fn wip_h_fixed_lag(layout: &SensorLayout, anchors: &Anchors) -> Result<Box<dyn Solver>, String> {
    let mut opts = WipOptions::new(anchors.clone());
    opts.smoothing = Smoothing::parse("fixed-lag")?;
    let solver = WipSolver::new(&WipModel::builtin_human(), layout.clone(), opts);
    Ok(Box::new(solver.map_err(|e| e.to_string())?))
}
