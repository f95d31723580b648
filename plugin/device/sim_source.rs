//! The simulator as a live source: a motion through [`crate::sim`], paced in real time.
//!
//! Device ids are the node names (site names and `anchor_o/x/z`), so [`super::setup::CaptureSetup::by_name`] routes
//! them. The whole clip is simulated when the source starts; samples are then released at their times.

use super::replay::{Pace, Pacer};
use super::{DeviceSample, SourceHandle, SourceStatus};
use crate::motion::Clip;
use crate::pwd::node_names;
use crate::sim::{SimConfig, simulate};
use std::sync::atomic::Ordering;

/// Starts a simulator source for `clip` (placed over the anchors' centroid).
pub fn spawn(
    name: &str,
    mut clip: Clip,
    cfg: SimConfig,
    pace: Pace,
    capacity: usize,
) -> SourceHandle {
    SourceHandle::spawn(name, capacity, move |out| {
        let c = cfg.anchors.centroid();
        clip.center_at(c.x, c.z);
        let samples = simulate(&clip, &cfg);
        let names = node_names(&cfg.layout.site_names(), &cfg.anchors);
        out.status(SourceStatus::Connected);
        let mut pacer = Pacer::new(pace);
        for s in samples {
            let Some(t) = pacer.wait(s.t, &out) else {
                return;
            };
            out.counters().packets.fetch_add(1, Ordering::Relaxed);
            let d = DeviceSample {
                t,
                a: names[s.node_a as usize].clone(),
                b: names[s.node_b as usize].clone(),
                distance_m: s.distance_m,
                quality: s.quality,
                rssi_dbm: None,
            };
            if !out.sample(d) {
                return;
            }
        }
        out.status(SourceStatus::Finished);
    })
}
