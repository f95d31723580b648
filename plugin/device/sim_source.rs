//! The simulator as a live source: a motion through [`crate::sim`], paced in real time.
//!
//! Device ids are the node names (site names and `anchor_o/x/z`), so [`super::setup::CaptureSetup::by_name`] routes
//! them. The whole clip is simulated when the source starts; samples are then released at their times.
//! With [`SimExtras::anchor_ranges`] the anchors range each other too, for the whole clip.

use super::replay::{Pace, Pacer};
use super::{DeviceSample, SourceHandle, SourceStatus};
use crate::motion::Clip;
use crate::pwd::node_names;
use crate::sim::{SimConfig, simulate, simulate_anchor_ranges};
use std::sync::atomic::Ordering;

/// What the simulator source delivers beyond the body's ranges.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimExtras {
    /// The anchors range each other too.
    pub anchor_ranges: bool,
}

/// Starts a simulator source for `clip` (placed over the anchors' centroid).
pub fn spawn(
    name: &str,
    mut clip: Clip,
    cfg: SimConfig,
    extras: SimExtras,
    pace: Pace,
    capacity: usize,
) -> SourceHandle {
    SourceHandle::spawn(name, capacity, move |out| {
        let c = cfg.anchors.centroid();
        clip.center_at(c.x, c.z);
        let mut samples = simulate(&clip, &cfg);
        if extras.anchor_ranges {
            let duration = (clip.frame_count().max(1) - 1) as f64 / clip.fps;
            let sites = cfg.layout.site_names().len() as u16;
            samples.extend(simulate_anchor_ranges(
                &cfg.anchors,
                &cfg.noise,
                cfg.seed,
                duration,
                clip.fps,
                sites,
            ));
            samples.sort_by(|x, y| x.t.total_cmp(&y.t));
        }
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
