//! The offline pipelines, above every layer they combine (motion, simulator, assembly, solvers, rigs,
//! animals): nothing below imports them.
//!
//! - [`eval`]: motion → simulated UWB → frames → a solver → the metrics (`wip-mocap eval`);
//! - [`animal`]: the same for quadrupeds, with contacts, foot locking and gait averaging;
//! - [`drive`]: motion → a solver (or the truth) → retargeting onto a glTF rig → an animated `.glb` and a
//!   BVH (`wip-mocap drive`);
//! - [`calibrate`]: tag-to-site assignment on simulated takes with shuffled tag ids (`wip-mocap assign
//!   --simulate`);
//! - [`bench`]: the WiP runtime's step timing against a bare ONNX Runtime session (`wip-mocap bench`).

pub mod animal;
#[cfg(feature = "wip-runtime")]
pub mod bench;
pub mod calibrate;
pub mod drive;
pub mod eval;
