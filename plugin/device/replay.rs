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
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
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

/// Live control of a recording's replay, shared with its thread: pause, speed, seek and loop.
///
/// Changes take effect at the next sample. After a pause, a seek or a change of speed, the replay's pacing
/// starts afresh from the next sample (at [`Pace::AsFastAsPossible`] the recorded time stamps are kept,
/// so a seek back makes the data clock jump back, which the reconstruction treats as a new take).
#[derive(Debug)]
pub struct ReplayControl {
    paused: AtomicBool,
    looping: AtomicBool,
    /// `f64` bits; 0 keeps the URI's pace.
    speed: AtomicU64,
    /// `f64` bits of a requested position (seconds from the take's start); NaN when none is pending.
    seek: AtomicU64,
    /// `f64` bits of the recorded time of the last sample sent, from the take's start.
    position: AtomicU64,
    duration_s: f64,
}

impl ReplayControl {
    fn new(duration_s: f64) -> Self {
        Self {
            paused: AtomicBool::new(false),
            looping: AtomicBool::new(false),
            speed: AtomicU64::new(0),
            seek: AtomicU64::new(f64::NAN.to_bits()),
            position: AtomicU64::new(0f64.to_bits()),
            duration_s,
        }
    }

    /// Pauses (true) or resumes (false) the replay.
    pub fn set_paused(&self, paused: bool) {
        self.paused.store(paused, Ordering::Relaxed);
    }

    /// Whether it is paused.
    pub fn is_paused(&self) -> bool {
        self.paused.load(Ordering::Relaxed)
    }

    /// Starts over from the beginning at the end, instead of finishing.
    pub fn set_looping(&self, looping: bool) {
        self.looping.store(looping, Ordering::Relaxed);
    }

    /// Whether it loops.
    pub fn is_looping(&self) -> bool {
        self.looping.load(Ordering::Relaxed)
    }

    /// Real time times `speed` from the next sample (a positive, finite factor; anything else is ignored).
    pub fn set_speed(&self, speed: f64) {
        if speed.is_finite() && speed > 0.0 {
            self.speed.store(speed.to_bits(), Ordering::Relaxed);
        }
    }

    /// The speed last set with [`ReplayControl::set_speed`]; `None` while the source's own pace holds
    /// (`?speed=` in its URI, or as fast as possible).
    pub fn speed(&self) -> Option<f64> {
        let s = f64::from_bits(self.speed.load(Ordering::Relaxed));
        (s > 0.0).then_some(s)
    }

    /// Jumps to `seconds` from the take's start (clamped to the take).
    pub fn seek(&self, seconds: f64) {
        if seconds.is_finite() {
            let s = seconds.clamp(0.0, self.duration_s);
            self.seek.store(s.to_bits(), Ordering::Relaxed);
        }
    }

    /// The recorded time of the last sample sent, seconds from the take's start.
    pub fn position_s(&self) -> f64 {
        f64::from_bits(self.position.load(Ordering::Relaxed))
    }

    /// The take's length, seconds.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    fn take_seek(&self) -> Option<f64> {
        let s = f64::from_bits(self.seek.swap(f64::NAN.to_bits(), Ordering::Relaxed));
        (!s.is_nan()).then_some(s)
    }

    fn pace(&self, default: Pace) -> Pace {
        match f64::from_bits(self.speed.load(Ordering::Relaxed)) {
            s if s > 0.0 => Pace::Speed(s),
            _ => default,
        }
    }
}

/// Replays a recording (CSV). Fails up front when the file cannot be read; device ids are the node names.
/// The handle's [`SourceHandle::replay`] pauses, seeks, loops and changes the speed while it runs.
pub fn spawn_recording(path: &Path, pace: Pace, capacity: usize) -> Result<SourceHandle, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let origin = path.display().to_string();
    let mut rec =
        read_recording(std::io::BufReader::new(file), &origin).map_err(|e| e.to_string())?;
    // Seeking needs time order; a recording is written in arrival order, which may interleave slightly.
    rec.samples.sort_by(|a, b| a.t.total_cmp(&b.t));
    let t_first = rec.samples.first().map_or(0.0, |s| s.t);
    let t_last = rec.samples.last().map_or(0.0, |s| s.t);
    let control = Arc::new(ReplayControl::new(t_last - t_first));
    let ctrl = control.clone();
    let mut handle = SourceHandle::spawn(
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
            let mut current = ctrl.pace(pace);
            let mut pacer = Pacer::new(current);
            let mut i = 0;
            loop {
                if out.stopping() {
                    return;
                }
                if let Some(target) = ctrl.take_seek() {
                    i = rec.samples.partition_point(|s| s.t - t_first < target);
                    pacer = Pacer::new(current);
                }
                if ctrl.is_paused() {
                    std::thread::sleep(Duration::from_millis(10));
                    pacer = Pacer::new(current); // resume from the next sample, not catch up
                    continue;
                }
                if ctrl.pace(pace) != current {
                    current = ctrl.pace(pace);
                    pacer = Pacer::new(current);
                }
                let Some(s) = rec.samples.get(i) else {
                    if ctrl.is_looping() && !rec.samples.is_empty() {
                        i = 0;
                        pacer = Pacer::new(current);
                        continue;
                    }
                    break;
                };
                let Some(t) = pacer.wait(s.t, &out) else {
                    return;
                };
                out.counters().packets.fetch_add(1, Ordering::Relaxed);
                ctrl.position
                    .store((s.t - t_first).to_bits(), Ordering::Relaxed);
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
                i += 1;
            }
            out.status(SourceStatus::Finished);
        },
    );
    handle.replay = Some(control);
    Ok(handle)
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
