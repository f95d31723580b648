//! Foot contacts from noisy foot positions, and foot locking.
//!
//! [`ContactDetector`] is causal (one frame at a time, usable live). Per foot it
//! 1. smooths the position with an exponential filter (time constant `smoothing_s`), because UWB noise on a
//!    foot's position is several centimetres frame to frame;
//! 2. tracks the foot's own floor level as a low percentile of its recent heights (a tag sits some
//!    centimetres above the sole, and a reconstruction may be offset vertically);
//! 3. raises its thresholds by what the noise itself produces: the spread of the low heights (10th to 30th
//!    percentile) and the speed a planted foot seems to have (the 20th percentile of recent speeds), so a
//!    noisy reconstruction is not read as a foot that never stops moving;
//! 4. plants the foot when it is low *and* slow, lifts it when it is high *or* fast, with separate on/off
//!    thresholds (hysteresis), and keeps each state for a minimum time so noise cannot flicker it.
//!
//! [`FootLock`] keeps a planted foot where it landed, blending in and out over a few frames.

use glam::DVec3;
use std::collections::VecDeque;

/// Thresholds of the contact detector. [`ContactParams::for_height`] scales them to a body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactParams {
    /// A foot can plant below this height above its floor level, metres.
    pub height_on: f64,
    /// A planted foot lifts above this height, metres.
    pub height_off: f64,
    /// A foot can plant below this speed, m/s.
    pub speed_on: f64,
    /// A planted foot lifts above this speed, m/s.
    pub speed_off: f64,
    /// A plant lasts at least this long, seconds.
    pub min_plant_s: f64,
    /// A swing lasts at least this long, seconds.
    pub min_swing_s: f64,
    /// Time constant of the position filter, seconds (0: none).
    pub smoothing_s: f64,
    /// Window of the floor-level estimate, seconds.
    pub floor_window_s: f64,
}

impl ContactParams {
    /// Thresholds for a body whose withers (or hips) stand `height` metres high: heights scale with the
    /// body, speeds with the square root of it (dynamic similarity: walking speeds go as √(g·h)).
    /// What they give on the dog motion capture in `../shared/data`, clean and noisy, is measured by
    /// `wip-mocap eval --layout quadruped` (figures in `docs/measurements.md`).
    pub fn for_height(height: f64) -> Self {
        let h = height.max(0.05);
        let v = (h / 0.5).sqrt();
        Self {
            height_on: 0.06 * h,
            height_off: 0.12 * h,
            speed_on: 0.45 * v,
            speed_off: 0.9 * v,
            min_plant_s: 0.1,
            min_swing_s: 0.08,
            smoothing_s: 0.05,
            floor_window_s: 10.0,
        }
    }
}

/// One foot's detector state.
#[derive(Clone, Debug)]
struct FootState {
    smoothed: Option<DVec3>,
    last_t: f64,
    /// Recent (time, height, speed).
    history: VecDeque<(f64, f64, f64)>,
    planted: bool,
    since: f64,
    speed: f64,
}

impl FootState {
    fn new() -> Self {
        Self {
            smoothed: None,
            last_t: f64::NEG_INFINITY,
            history: VecDeque::new(),
            planted: false,
            since: f64::NEG_INFINITY,
            speed: 0.0,
        }
    }
}

/// Causal contact detection for several feet.
#[derive(Clone, Debug)]
pub struct ContactDetector {
    params: ContactParams,
    feet: Vec<FootState>,
}

impl ContactDetector {
    /// A detector for `feet` feet.
    pub fn new(params: ContactParams, feet: usize) -> Self {
        Self {
            params,
            feet: (0..feet).map(|_| FootState::new()).collect(),
        }
    }

    /// The thresholds in use.
    pub fn params(&self) -> &ContactParams {
        &self.params
    }

    /// Feeds one frame (time `t`, one position per foot; `None` where a foot is not measured, which keeps
    /// its state) and returns the contact state of every foot.
    pub fn update(&mut self, t: f64, feet: &[Option<DVec3>]) -> Vec<bool> {
        let p = self.params;
        for (s, pos) in self.feet.iter_mut().zip(feet) {
            let Some(pos) = *pos else { continue };
            let dt = t - s.last_t;
            let prev = s.smoothed;
            let smoothed = match prev {
                Some(prev) if dt > 0.0 && dt < 0.5 => {
                    let a = if p.smoothing_s > 0.0 {
                        1.0 - (-dt / p.smoothing_s).exp()
                    } else {
                        1.0
                    };
                    prev.lerp(pos, a)
                }
                _ => pos,
            };
            s.speed = match prev {
                Some(prev) if dt > 0.0 && dt < 0.5 => (smoothed - prev).length() / dt,
                _ => 0.0,
            };
            s.smoothed = Some(smoothed);
            s.last_t = t;
            s.history.push_back((t, smoothed.y, s.speed));
            while s
                .history
                .front()
                .is_some_and(|&(t0, _, _)| t - t0 > p.floor_window_s)
            {
                s.history.pop_front();
            }
            let sorted = |f: fn(&(f64, f64, f64)) -> f64| {
                let mut v: Vec<f64> = s.history.iter().map(f).collect();
                v.sort_by(f64::total_cmp);
                v
            };
            let pct = |v: &[f64], q: f64| v[((v.len() - 1) as f64 * q) as usize];
            let hs = sorted(|h| h.1);
            let floor = pct(&hs, 0.1);
            let spread = pct(&hs, 0.3) - floor;
            let still = pct(&sorted(|h| h.2), 0.2);
            let height = smoothed.y - floor;
            let (h_on, h_off) = (p.height_on + spread, p.height_off + 1.5 * spread);
            let (v_on, v_off) = (p.speed_on + 1.5 * still, p.speed_off + 2.0 * still);
            let held = t - s.since;
            if s.planted {
                if held >= p.min_plant_s && (height > h_off || s.speed > v_off) {
                    s.planted = false;
                    s.since = t;
                }
            } else if held >= p.min_swing_s && height < h_on && s.speed < v_on {
                s.planted = true;
                s.since = t;
            }
        }
        self.feet.iter().map(|s| s.planted).collect()
    }
}

/// Contacts by the metrics' rule (`docs/metrics.md`, scaled to the body): a foot is in contact when it moves
/// slower than 0.2 m/s and lies within `0.1 · height` of its floor level (10 cm for a 1 m body). The floor
/// level is the foot's own 5th-percentile height over the clip, because a marker or tag sits above the sole
/// by a different amount on each foot. Non-causal (central differences); used on ground truth only.
pub fn true_contacts(positions: &[DVec3], fps: f64, height: f64) -> Vec<bool> {
    let n = positions.len();
    if n == 0 {
        return Vec::new();
    }
    let mut ys: Vec<f64> = positions.iter().map(|p| p.y).collect();
    ys.sort_by(f64::total_cmp);
    let floor = ys[(n - 1) / 20];
    (0..n)
        .map(|f| {
            let (a, b) = (f.saturating_sub(1), (f + 1).min(n - 1));
            let speed = if b > a {
                (positions[b] - positions[a]).length() * fps / (b - a) as f64
            } else {
                0.0
            };
            speed < 0.2 && positions[f].y - floor < 0.1 * height
        })
        .collect()
}

/// Keeps planted feet in place in the world.
///
/// When a foot plants, its position is recorded; while planted the output moves from the live position to
/// the recorded one over `blend_frames` frames, and back to the live one over as many frames after lift-off.
#[derive(Clone, Debug)]
pub struct FootLock {
    blend_frames: usize,
    locks: Vec<(Option<DVec3>, f64)>,
}

impl FootLock {
    /// A lock for `feet` feet blending over `blend_frames` frames (at least 1).
    pub fn new(feet: usize, blend_frames: usize) -> Self {
        Self {
            blend_frames: blend_frames.max(1),
            locks: vec![(None, 0.0); feet],
        }
    }

    /// The locked positions for one frame's live positions and contact states.
    pub fn update(&mut self, live: &[DVec3], planted: &[bool]) -> Vec<DVec3> {
        let step = 1.0 / self.blend_frames as f64;
        self.locks
            .iter_mut()
            .zip(live.iter().zip(planted))
            .map(|((at, w), (&p, &down))| {
                if down {
                    if at.is_none() {
                        *at = Some(p);
                    }
                    *w = (*w + step).min(1.0);
                } else {
                    *w = (*w - step).max(0.0);
                    if *w == 0.0 {
                        *at = None;
                    }
                }
                match at {
                    Some(a) => p.lerp(*a, *w),
                    None => p,
                }
            })
            .collect()
    }
}

/// Foot skate: mean horizontal speed of each foot over the frames where `planted`, m/s (`None` when no frame
/// is planted).
pub fn foot_skate(positions: &[DVec3], planted: &[bool], fps: f64) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for f in 1..positions.len() {
        if planted[f] && planted[f - 1] {
            let d = positions[f] - positions[f - 1];
            sum += DVec3::new(d.x, 0.0, d.z).length() * fps;
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::rng::Rng;

    /// A foot stepping: 0.6 s planted, 0.4 s swinging forward 0.5 m with a 12 cm lift, at 60 fps.
    fn stepping(seconds: f64, fps: f64) -> (Vec<DVec3>, Vec<bool>) {
        let (mut p, mut c) = (Vec::new(), Vec::new());
        for f in 0..(seconds * fps) as usize {
            let t = f as f64 / fps;
            let k = t.floor();
            let ph = t - k;
            let (x, y, down) = if ph < 0.6 {
                (k * 0.5, 0.02, true)
            } else {
                let s = (ph - 0.6) / 0.4;
                (
                    k * 0.5 + 0.5 * s,
                    0.02 + 0.12 * (std::f64::consts::PI * s).sin(),
                    false,
                )
            };
            p.push(DVec3::new(x, y, 0.0));
            c.push(down);
        }
        (p, c)
    }

    fn accuracy(sigma: f64, seed: u64) -> f64 {
        let fps = 60.0;
        let (p, truth) = stepping(20.0, fps);
        let mut rng = Rng::stream(seed, 0);
        let mut det = ContactDetector::new(ContactParams::for_height(0.5), 1);
        let mut ok = 0;
        for (f, (q, &c)) in p.iter().zip(&truth).enumerate() {
            let noisy = *q + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
            let got = det.update(f as f64 / fps, &[Some(noisy)])[0];
            ok += (got == c) as usize;
        }
        ok as f64 / p.len() as f64
    }

    #[test]
    fn clean_steps_are_detected_and_noise_does_not_flicker_them() {
        assert!(accuracy(0.0, 1) > 0.88, "clean {}", accuracy(0.0, 1));
        // 1 and 3 cm of white noise per frame on the foot's position.
        assert!(accuracy(0.01, 2) > 0.85, "1 cm {}", accuracy(0.01, 2));
        assert!(accuracy(0.03, 3) > 0.75, "3 cm {}", accuracy(0.03, 3));
    }

    #[test]
    fn states_last_at_least_their_minimum_time() {
        let fps = 60.0;
        let (p, _) = stepping(10.0, fps);
        let mut rng = Rng::stream(3, 0);
        let mut det = ContactDetector::new(ContactParams::for_height(0.5), 1);
        let states: Vec<bool> = p
            .iter()
            .enumerate()
            .map(|(f, q)| {
                let noisy = *q + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.03;
                det.update(f as f64 / fps, &[Some(noisy)])[0]
            })
            .collect();
        let mut run = 0;
        for w in states.windows(2) {
            run += 1;
            if w[0] != w[1] {
                let min = if w[0] { 0.1 } else { 0.08 };
                assert!(run as f64 / fps >= min - 1e-9, "a run of {run} frames");
                run = 0;
            }
        }
    }

    #[test]
    fn a_locked_foot_stays_put_and_blends_out() {
        let mut lock = FootLock::new(1, 4);
        let mut out = Vec::new();
        for f in 0..20 {
            let live = DVec3::new(f as f64 * 0.01, 0.0, 0.0);
            out.push(lock.update(&[live], &[f < 12])[0]);
        }
        // Blending in over 4 frames, then fixed at where it landed.
        assert!((out[3] - DVec3::ZERO).length() < 1e-12);
        assert!((out[11] - DVec3::ZERO).length() < 1e-12);
        // After lift-off it returns to the live position over 4 frames.
        assert!(out[13].x > 0.0 && out[13].x < 0.13);
        assert!((out[16].x - 0.16).abs() < 1e-12);
        let planted = [true; 20];
        assert!(foot_skate(&out[3..12], &planted[3..12], 30.0).unwrap() < 1e-9);
    }

    #[test]
    fn the_metrics_rule_finds_the_planted_frames() {
        let (p, c) = stepping(5.0, 60.0);
        let t = true_contacts(&p, 60.0, 1.0);
        let agree = t.iter().zip(&c).filter(|(a, b)| a == b).count() as f64 / c.len() as f64;
        assert!(agree > 0.9, "{agree}");
    }
}
