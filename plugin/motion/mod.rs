//! Motion: BVH files, forward kinematics, skeleton maps to SMPL-24, units, up axis, resampling, datasets.
//!
//! The usual entry point is [`load_clip`]: a BVH file in, an SMPL-24 [`Clip`] out (metres, Y up, floor at
//! y = 0, at the requested frame rate), with notes on everything it had to assume.

pub mod bvh;
pub mod clip;
pub mod dataset;
pub mod demo;
pub mod map;

pub use bvh::Bvh;
pub use clip::{Clip, ClipOptions, Units, UpAxis, clip_from_bvh, load_clip, load_skeleton_clip};
pub use map::{MapFile, SmplMap, build_map};

/// Errors from reading or converting motion. Every variant names where the problem is.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        message: String,
    },
    /// A syntax or value error at a line of a file.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The file (or `<demo>` for built-in text).
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The skeleton could not be mapped to SMPL-24.
    #[error("{path}: {message}")]
    Map {
        /// The file whose skeleton failed.
        path: String,
        /// What is missing or wrong.
        message: String,
    },
    /// A whole-input problem (empty directory, clip too short, …).
    #[error("{0}")]
    Invalid(String),
}
