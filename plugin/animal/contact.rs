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

/// How far before and after a frame the metrics' rule looks for the floor under a foot, seconds: several
/// strides, so the lowest heights are a stance's, and short enough that a body that climbs onto a
/// platform stands on the platform within the second.
pub const TRUE_FLOOR_WINDOW_S: f64 = 1.0;

/// Contacts by the metrics' rule (`docs/metrics.md`, scaled to the body): a foot is in contact when it moves
/// slower than 0.2 m/s and lies within `0.1 · height` of its floor level (10 cm for a 1 m body). The floor
/// level is the foot's own 5th-percentile height within [`TRUE_FLOOR_WINDOW_S`] of the frame, because a
/// marker or tag sits above the sole by a different amount on each foot, and the ground under a foot is
/// not one level through a take (a dog that jumps onto a table stands on the table). `height` is the
/// standing body's ([`super::standing_withers_height`]). Non-causal (central differences); used on
/// ground truth only.
pub fn true_contacts(positions: &[DVec3], fps: f64, height: f64) -> Vec<bool> {
    let n = positions.len();
    let w = (TRUE_FLOOR_WINDOW_S * fps).round().max(1.0) as usize;
    let mut window: Vec<f64> = Vec::with_capacity(2 * w + 1);
    (0..n)
        .map(|f| {
            window.clear();
            window.extend(
                positions[f.saturating_sub(w)..(f + w + 1).min(n)]
                    .iter()
                    .map(|p| p.y),
            );
            let k = (window.len() - 1) / 20;
            let floor = *window.select_nth_unstable_by(k, f64::total_cmp).1;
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

/// Thresholds of [`centred_contacts`], the contact test that looks at both sides of each frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CentredContactParams {
    /// Half the window, seconds: how far before and past each frame the test looks.
    pub half_window_s: f64,
    /// A foot stands where its horizontal displacement across the window, over the window's duration, is
    /// below this, m/s.
    pub speed_on: f64,
}

impl CentredContactParams {
    /// For a body whose withers (or hips) stand `height` metres high, looking at most `lookahead_s` past
    /// each frame: the half window is 0.25 s at 0.9 m and scales with the square root of the height (as a
    /// step's duration does), never beyond the lookahead; the speed, like the site tracker's stance
    /// thresholds, is set by the range noise and not by the body. Both were chosen on half of the MANN
    /// dog clips and measured on the other half (`docs/measurements.md`).
    pub fn for_height(height: f64, lookahead_s: f64) -> Self {
        Self {
            half_window_s: (0.25 * (height.max(0.1) / 0.9).sqrt()).min(lookahead_s),
            speed_on: 0.6,
        }
    }
}

/// Contacts of one foot decided from both sides of each frame, for a take processed offline or an output
/// shown late enough (a fixed-lag one): the foot stands where its horizontal displacement across a window
/// centred on the frame is slow. Under UWB noise a foot's position is centimetres off at every frame, so
/// a causal test, which sees only the latest speed, takes a short swing for noise; across the window a
/// swing moves the foot a step's length, which stands out. `valid` marks the frames that measured the
/// foot: the window spans the measured frames nearest its ends; a frame with none on either side stands
/// nowhere (false). The speed threshold is fixed, where [`ContactDetector`]'s rise with the noise it
/// sees: on positions far noisier than the site tracker's (white noise of 10 cm or more per frame) the
/// causal detector can do better.
pub fn centred_contacts(
    positions: &[DVec3],
    valid: &[bool],
    fps: f64,
    p: &CentredContactParams,
) -> Vec<bool> {
    let n = positions.len().min(valid.len());
    let w = ((p.half_window_s * fps).round() as usize).max(1);
    (0..n)
        .map(|f| {
            let first = (f.saturating_sub(w)..=f).find(|&i| valid[i]);
            let last = (f..=(f + w).min(n - 1)).rev().find(|&i| valid[i]);
            match (first, last) {
                (Some(a), Some(b)) if b > a => {
                    let d = positions[b] - positions[a];
                    d.x.hypot(d.z) * fps / ((b - a) as f64) < p.speed_on
                }
                _ => false,
            }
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
    fn a_centred_window_tells_steps_from_noise_that_fools_the_causal_test() {
        let fps = 60.0;
        let (p, truth) = stepping(20.0, fps);
        let params = CentredContactParams::for_height(0.5, 1.0);
        assert!((params.half_window_s - 0.25 * (0.5f64 / 0.9).sqrt()).abs() < 1e-12);
        assert_eq!(
            CentredContactParams::for_height(0.5, 0.1).half_window_s,
            0.1
        );
        let score = |sigma: f64, seed: u64| {
            let mut rng = Rng::stream(seed, 0);
            let noisy: Vec<DVec3> = p
                .iter()
                .map(|q| *q + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * sigma)
                .collect();
            let got = centred_contacts(&noisy, &vec![true; p.len()], fps, &params);
            let ok = got.iter().zip(&truth).filter(|(g, t)| g == t).count();
            ok as f64 / p.len() as f64
        };
        // Clean, only the window's edges at each touch-down and lift-off disagree.
        assert!(score(0.0, 1) > 0.9, "clean {}", score(0.0, 1));
        // 5 cm of white noise per frame (about what the site tracker's filtered feet carry).
        let causal = {
            let mut rng = Rng::stream(4, 0);
            let mut det = ContactDetector::new(ContactParams::for_height(0.5), 1);
            let ok = p
                .iter()
                .zip(&truth)
                .enumerate()
                .filter(|(f, (q, c))| {
                    let noisy = **q + DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.05;
                    det.update(*f as f64 / fps, &[Some(noisy)])[0] == **c
                })
                .count();
            ok as f64 / p.len() as f64
        };
        let centred = score(0.05, 4);
        assert!(
            centred > 0.88 && centred > causal + 0.04,
            "centred {centred}, causal {causal}"
        );
        // Unmeasured frames: the window spans the measured ones; with none at all nothing stands.
        let mut valid = vec![true; p.len()];
        for v in valid.iter_mut().skip(100).take(5) {
            *v = false;
        }
        let gappy = centred_contacts(&p, &valid, fps, &params);
        let whole = centred_contacts(&p, &vec![true; p.len()], fps, &params);
        assert_eq!(gappy.len(), p.len());
        let w = (params.half_window_s * fps).round() as usize;
        let differ: Vec<usize> = (0..p.len()).filter(|&f| gappy[f] != whole[f]).collect();
        assert!(
            differ.iter().all(|f| (100 - w..105 + w).contains(f)),
            "{differ:?}"
        );
        assert!(
            centred_contacts(&p, &vec![false; p.len()], fps, &params)
                .iter()
                .all(|c| !c)
        );
        assert!(centred_contacts(&[], &[], fps, &params).is_empty());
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
    fn the_metrics_rule_stands_a_foot_on_a_raised_floor() {
        // Four strides on the ground, four on a 0.75 m platform (a dog on a table), four on the ground:
        // a foot planted on the platform touches its floor, although it is far above the take's lowest.
        let (mut p, c) = stepping(12.0, 30.0);
        for (f, q) in p.iter_mut().enumerate() {
            if (120..240).contains(&f) {
                q.y += 0.75;
            }
        }
        let t = true_contacts(&p, 30.0, 0.45);
        let on_platform: Vec<usize> = (150..210).filter(|&f| c[f]).collect();
        let agree = on_platform.iter().filter(|&&f| t[f]).count() as f64 / on_platform.len() as f64;
        assert!(
            agree > 0.8,
            "{agree} of the planted platform frames in contact"
        );
    }

    #[test]
    fn the_metrics_rule_finds_the_planted_frames() {
        let (p, c) = stepping(5.0, 60.0);
        let t = true_contacts(&p, 60.0, 1.0);
        let agree = t.iter().zip(&c).filter(|(a, b)| a == b).count() as f64 / c.len() as f64;
        assert!(agree > 0.9, "{agree}");
    }
}
