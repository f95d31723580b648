//! Replays: the project's recording format and raw CDP packet logs, in real time or as fast as possible.
//!
//! A raw CDP log (`.cdplog`) is text, one packet per line: the receive time in seconds, a space, and the UDP
//! payload in hex (`12.345678 4c433032…`); `#` starts a comment line. Bad lines are counted and skipped.
//!
//! Pacing: at `speed = s` a sample recorded at `t` is sent `(t − t₀)/s` after the replay starts, stamped
//! on the live clock ([`super::clock`]) so it mixes with live sources; with [`Pace::AsFastAsPossible`] the
//! recorded time stamps are kept exactly (a record → replay round trip is lossless).

use super::{DeviceSample, Outbox, SourceHandle, SourceStatus, cdp, clock};
use crate::recording::read_recording;
use std::io::BufRead;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// How fast to replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// Real time times a factor (1.0 = as recorded).
    Speed(f64),
    /// No waiting; recorded time stamps kept.
    AsFastAsPossible,
}

/// Waits until the sample recorded at `t` is due and returns the time stamp to give it (shared by every
/// source that releases pre-recorded or pre-computed samples).
pub(super) struct Pacer {
    pace: Pace,
    t0: Option<f64>,
    start: f64,
}

impl Pacer {
    pub(super) fn new(pace: Pace) -> Self {
        Self {
            pace,
            t0: None,
            start: clock(),
        }
    }
    pub(super) fn wait(&mut self, t: f64, out: &Outbox) -> Option<f64> {
        let Pace::Speed(speed) = self.pace else {
            return Some(t);
        };
        let t0 = *self.t0.get_or_insert(t);
        let due = self.start + (t - t0) / speed;
        loop {
            if out.stopping() {
                return None;
            }
            let now = clock();
            if now >= due {
                return Some(due);
            }
            std::thread::sleep(Duration::from_secs_f64((due - now).min(0.05)));
        }
    }
}

/// Replays a recording (CSV). Fails up front when the file cannot be read; device ids are the node names.
pub fn spawn_recording(path: &Path, pace: Pace, capacity: usize) -> Result<SourceHandle, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let origin = path.display().to_string();
    let rec = read_recording(std::io::BufReader::new(file), &origin).map_err(|e| e.to_string())?;
    Ok(SourceHandle::spawn(
        &format!("replay://{}", path.display()),
        capacity,
        move |out| {
            out.status(SourceStatus::Connected);
            if let Some(torn) = rec.torn_tail {
                out.counters().malformed.fetch_add(1, Ordering::Relaxed);
                out.status(SourceStatus::Error(format!(
                    "{origin}:{}: the last row was cut off ({} bytes, no newline: the recording stopped while it was written) and is skipped; the {} rows before it replay",
                    torn.line,
                    torn.bytes,
                    rec.samples.len()
                )));
            }
            let mut pacer = Pacer::new(pace);
            for s in &rec.samples {
                let Some(t) = pacer.wait(s.t, &out) else {
                    return;
                };
                out.counters().packets.fetch_add(1, Ordering::Relaxed);
                let d = DeviceSample {
                    t,
                    a: rec.nodes[s.node_a as usize].clone(),
                    b: rec.nodes[s.node_b as usize].clone(),
                    distance_m: s.distance_m,
                    quality: s.quality,
                    rssi_dbm: None,
                };
                if !out.sample(d) {
                    return;
                }
            }
            out.status(SourceStatus::Finished);
        },
    ))
}

/// Parses one `.cdplog` line into (time, payload).
pub fn parse_cdplog_line(line: &str) -> Option<(f64, Vec<u8>)> {
    let (t, hex) = line.trim().split_once(' ')?;
    let t: f64 = t.parse().ok().filter(|t: &f64| t.is_finite())?;
    let hex = hex.trim();
    if hex.len() % 2 != 0 {
        return None;
    }
    let bytes: Option<Vec<u8>> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok())
        .collect();
    Some((t, bytes?))
}

/// Formats one `.cdplog` line.
pub fn cdplog_line(t: f64, payload: &[u8]) -> String {
    let mut s = format!("{t:.6} ");
    for b in payload {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// Replays a raw CDP packet log.
pub fn spawn_cdplog(path: &Path, pace: Pace, capacity: usize) -> Result<SourceHandle, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(SourceHandle::spawn(
        &format!("replay://{}", path.display()),
        capacity,
        move |out| {
            out.status(SourceStatus::Connected);
            let mut sequences = cdp::SequenceGaps::default();
            let mut pacer = Pacer::new(pace);
            for line in std::io::BufReader::new(file).lines() {
                let Ok(line) = line else {
                    out.counters().malformed.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                if line.trim().is_empty() || line.starts_with('#') {
                    continue;
                }
                let Some((t, payload)) = parse_cdplog_line(&line) else {
                    out.counters().malformed.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                let Some(t) = pacer.wait(t, &out) else { return };
                if !cdp::deliver(&out, &payload, t, &mut sequences) {
                    return;
                }
            }
            out.status(SourceStatus::Finished);
        },
    ))
}
