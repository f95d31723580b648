//! Setup without a tape measure: what the capture setup can learn from its own ranges.
//!
//! - [`survey`]: the anchors' positions from the ranges they measure to each other
//!   (`wip-mocap survey`), refined by tags walked through the capture area.
//! - [`assign`]: which tag sits on which body site, from a few seconds of ordinary movement
//!   (`wip-mocap assign`).
//! - [`placement`]: whether the tags sit where the setup says, from a few seconds of standing still
//!   (`wip-mocap check`).
//!
//! Engine-agnostic and below the device layer: it takes (device id, device id, range) triples, whatever
//! delivered them, and answers with positions and the evidence for them.

pub mod assign;
pub mod placement;
mod robust;
pub mod survey;
mod survey_walk;

pub use assign::{AssignError, Assignment, Decision, DecisionKind, TagAssigner};
pub use placement::{Finding, PlacementCheck, PlacementError, PlacementOptions, PlacementReport};
pub use survey::{
    AnchorSurvey, SurveyError, SurveyOptions, SurveyResult, WalkOutcome, WalkSummary,
};
