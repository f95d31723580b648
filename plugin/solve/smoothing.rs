//! Pose smoothing, one [`Smoothing`] per solver:
//!
//! - [`OneEuro`] (live, no delay): a One-Euro filter per joint (Casiez, Roussel and Vogel, CHI 2012). A
//!   learned solver passes some of the radio's frame-to-frame noise into its poses. A fixed low-pass filter
//!   removes it but lags in fast moves; the One-Euro filter lowers its cut-off when a joint is slow (where
//!   jitter shows) and raises it with the joint's speed (where lag shows). The Python reference loop
//!   (`training/wip_train/stream.py`) runs the same arithmetic, and the runtime parity test holds the two
//!   together.
//! - [`FixedLag`] (a fixed delay, for recordings and for live use that can wait): every pose is shown
//!   `delay_s` late, as a raised-cosine-weighted mean of the poses around it, the later ones included. A
//!   causal filter can only trade jitter for lag; waiting for the poses after a frame removes far more
//!   jitter at no lag beyond the delay itself (the model card gives the measurements).
//!
//! Both work on the frames' own timestamps, so an irregular frame rate needs no tuning.

use glam::DVec3;
use std::collections::VecDeque;
use std::f64::consts::TAU;

/// One-Euro filter settings, shared by every joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OneEuro {
    /// Cut-off frequency for a joint at rest, Hz: lower removes more jitter.
    pub min_cutoff_hz: f64,
    /// How fast the cut-off rises with the joint's speed, Hz per m/s: higher lags less in fast moves.
    pub beta: f64,
    /// Cut-off of the speed estimate itself, Hz.
    pub derivative_cutoff_hz: f64,
}

impl Default for OneEuro {
    /// The WiP default: 1 Hz at rest, +3 Hz per m/s, speed smoothed at 1 Hz. Chosen on simulated
    /// training-split motion, clean and with the paper's noise, as the balance between jitter removed under
    /// noise and lag added on clean input (the model card gives the measurements).
    fn default() -> Self {
        Self {
            min_cutoff_hz: 1.0,
            beta: 3.0,
            derivative_cutoff_hz: 1.0,
        }
    }
}

impl OneEuro {
    /// Checks that every setting is finite and the cut-offs are above zero.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.min_cutoff_hz) || !ok(self.derivative_cutoff_hz) {
            return Err(format!(
                "One-Euro cut-offs must be finite and above 0 Hz, got min {} and derivative {}",
                self.min_cutoff_hz, self.derivative_cutoff_hz
            )
            .into());
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(format!(
                "One-Euro beta must be finite and 0 or more, got {}",
                self.beta
            )
            .into());
        }
        Ok(())
    }
}

/// Fixed-lag smoothing: each pose is shown `delay_s` after its frame, as the mean of the poses within
/// `delay_s` before and after it, weighted by a raised cosine of their time offset (a Hann window: 1 at the
/// frame, falling smoothly to 0 at ±`delay_s`, so no frame-to-frame jitter leaks through the window's
/// edges). The window is symmetric, so a steady move is not delayed or shortened beyond the fixed `delay_s`.
/// A live subject that starts afresh (after a gap longer than the solver's reset time) drops the poses
/// still held back; at the end of a recording, `Solver::flush` returns them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixedLag {
    /// How late every pose is shown, seconds; also the half-width of the averaging window.
    pub delay_s: f64,
}

impl Default for FixedLag {
    /// 0.2 s (6 frames at 30 fps): on held-out motion under the paper's noise this brings the jerk within
    /// 2× the truth's and lowers every position error; a shorter delay keeps more jitter, a longer one
    /// rounds off fast moves (the model card gives the measurements).
    fn default() -> Self {
        Self { delay_s: 0.2 }
    }
}

impl FixedLag {
    /// The longest delay accepted, seconds: longer would hold many frames per subject for no gain.
    pub const MAX_DELAY_S: f64 = 2.0;

    /// Checks that the delay is finite, above zero and at most [`Self::MAX_DELAY_S`].
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        if self.delay_s.is_finite() && self.delay_s > 0.0 && self.delay_s <= Self::MAX_DELAY_S {
            Ok(())
        } else {
            Err(format!(
                "fixed-lag delay must be above 0 and at most {} s, got {}",
                Self::MAX_DELAY_S,
                self.delay_s
            )
            .into())
        }
    }
}

/// Which smoothing a solver applies to its poses (`None` where it is off).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Smoothing {
    /// Live, no delay: a One-Euro filter per joint.
    OneEuro(OneEuro),
    /// A fixed delay: a raised-cosine mean over the poses before and after each one.
    FixedLag(FixedLag),
}

impl Default for Smoothing {
    /// The live default: [`OneEuro::default`].
    fn default() -> Self {
        Self::OneEuro(OneEuro::default())
    }
}

impl From<OneEuro> for Smoothing {
    fn from(s: OneEuro) -> Self {
        Self::OneEuro(s)
    }
}

impl From<FixedLag> for Smoothing {
    fn from(s: FixedLag) -> Self {
        Self::FixedLag(s)
    }
}

impl Smoothing {
    /// Reads the CLI's `--smoothing`: `off` (gives `None`); `MIN_CUTOFF_HZ,BETA` or
    /// `MIN_CUTOFF_HZ,BETA,DERIVATIVE_CUTOFF_HZ` for One-Euro (the derivative cut-off defaults to 1 Hz);
    /// `fixed-lag` or `fixed-lag:DELAY_S` for fixed-lag smoothing (the delay defaults to 0.2 s).
    pub fn parse(text: &str) -> Result<Option<Self>, crate::SettingError> {
        let text = text.trim();
        if text.eq_ignore_ascii_case("off") {
            return Ok(None);
        }
        let number = |v: &str| {
            v.trim().parse::<f64>().map_err(|e| {
                format!(
                    "smoothing `{text}`: `{}`: {e}; expected {SMOOTHING_FORMAT}",
                    v.trim()
                )
            })
        };
        let lower = text.to_ascii_lowercase();
        let settings = if let Some(rest) = lower.strip_prefix("fixed-lag") {
            let delay_s = match rest.strip_prefix(':') {
                Some(v) => number(v)?,
                None if rest.is_empty() => FixedLag::default().delay_s,
                None => {
                    return Err(format!("smoothing `{text}`: expected {SMOOTHING_FORMAT}").into());
                }
            };
            Self::FixedLag(FixedLag { delay_s })
        } else {
            let values = text.split(',').map(number).collect::<Result<Vec<_>, _>>()?;
            Self::OneEuro(match values[..] {
                [min_cutoff_hz, beta] => OneEuro {
                    min_cutoff_hz,
                    beta,
                    ..OneEuro::default()
                },
                [min_cutoff_hz, beta, derivative_cutoff_hz] => OneEuro {
                    min_cutoff_hz,
                    beta,
                    derivative_cutoff_hz,
                },
                _ => return Err(format!("smoothing `{text}`: expected {SMOOTHING_FORMAT}").into()),
            })
        };
        settings
            .validate()
            .map_err(|e| format!("smoothing `{text}`: {e}"))?;
        Ok(Some(settings))
    }

    /// Checks the settings (see [`OneEuro::validate`] and [`FixedLag::validate`]).
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        match self {
            Self::OneEuro(s) => s.validate(),
            Self::FixedLag(s) => s.validate(),
        }
    }

    /// How late the smoothed poses are shown, seconds (0 for One-Euro).
    pub fn delay_s(&self) -> f64 {
        match self {
            Self::OneEuro(_) => 0.0,
            Self::FixedLag(s) => s.delay_s,
        }
    }
}

/// What `Smoothing::parse` accepts, for its error messages.
const SMOOTHING_FORMAT: &str =
    "off, MIN_CUTOFF_HZ,BETA[,DERIVATIVE_CUTOFF_HZ] (One-Euro) or fixed-lag[:DELAY_S]";

/// Shortest step the filter accepts, seconds: frames with the same (or an earlier) timestamp are treated
/// as this far apart, so a repeated timestamp never divides by zero.
const MIN_STEP_S: f64 = 1e-4;

/// Smoothing factor of a first-order low-pass at `cutoff_hz` for a step of `dt` seconds.
fn alpha(cutoff_hz: f64, dt: f64) -> f64 {
    1.0 / (1.0 + 1.0 / (TAU * cutoff_hz * dt))
}

/// Timestamps this close are the same instant, seconds.
const SAME_TIME_S: f64 = 1e-6;

/// A smoothed pose: the time it shows (later than the newest frame's by the smoothing's delay), its joints
/// and the confidence of the frame it shows.
#[derive(Clone, Debug, PartialEq)]
pub struct SmoothedPose {
    /// Time the pose shows, seconds.
    pub t: f64,
    /// Smoothed joint positions.
    pub joints: Vec<DVec3>,
    /// The shown frame's confidence.
    pub confidence: f32,
}

/// One raw pose held by the fixed-lag smoother.
#[derive(Clone, Debug)]
struct Held {
    t: f64,
    joints: Vec<DVec3>,
    confidence: f32,
}

/// The smoothing state for one subject: the One-Euro filter's positions and speeds, or the poses the
/// fixed-lag smoother holds.
#[derive(Clone, Debug, Default)]
pub struct PoseSmoother {
    /// One-Euro: the last frame's time, and every joint's filtered position and speed.
    last_t: f64,
    position: Vec<DVec3>,
    velocity: Vec<DVec3>,
    /// Fixed-lag: raw poses, oldest first, from the window's start to the newest frame.
    held: VecDeque<Held>,
    /// Fixed-lag: the time of the last pose shown.
    shown_t: Option<f64>,
}

impl PoseSmoother {
    /// Smooths one pose taken at `t` (seconds). One-Euro returns the filtered pose at `t` (the first pose,
    /// and the first after the joint count changes, pass through). Fixed-lag returns the pose of the
    /// newest held frame at least `delay_s` older than `t`, or `None` while it has none yet (after a gap,
    /// frames that fall due together show only the newest: one pose per call); frames that go back in time
    /// or change the joint count start it afresh.
    pub fn filter(
        &mut self,
        settings: &Smoothing,
        t: f64,
        raw: &[DVec3],
        confidence: f32,
    ) -> Option<SmoothedPose> {
        match settings {
            Smoothing::OneEuro(s) => Some(SmoothedPose {
                t,
                joints: self.one_euro(s, t, raw),
                confidence,
            }),
            Smoothing::FixedLag(s) => self.fixed_lag(s, t, raw, confidence),
        }
    }

    /// The poses a fixed-lag smoother still holds back at the end of a stream, each averaged over the
    /// poses that exist around it (the window's later half is cut short); empty for One-Euro. Call it
    /// when a recording ends, so its last `delay_s` is not lost. The smoother starts afresh afterwards.
    pub fn drain(&mut self, settings: &Smoothing) -> Vec<SmoothedPose> {
        let Smoothing::FixedLag(s) = settings else {
            return Vec::new();
        };
        let pending: Vec<f64> = self
            .held
            .iter()
            .map(|h| h.t)
            .filter(|&t| self.shown_t.is_none_or(|shown| t > shown + SAME_TIME_S))
            .collect();
        let out = pending
            .into_iter()
            .filter_map(|t| self.window_mean(s, t))
            .collect();
        self.reset();
        out
    }

    fn one_euro(&mut self, settings: &OneEuro, t: f64, raw: &[DVec3]) -> Vec<DVec3> {
        if self.position.len() != raw.len() {
            self.position = raw.to_vec();
            self.velocity = vec![DVec3::ZERO; raw.len()];
            self.last_t = t;
            return raw.to_vec();
        }
        let dt = (t - self.last_t).max(MIN_STEP_S);
        self.last_t = t;
        let a_speed = alpha(settings.derivative_cutoff_hz, dt);
        for ((x, v), &r) in self.position.iter_mut().zip(&mut self.velocity).zip(raw) {
            *v += ((r - *x) / dt - *v) * a_speed;
            let cutoff = settings.min_cutoff_hz + settings.beta * v.length();
            *x += (r - *x) * alpha(cutoff, dt);
        }
        self.position.clone()
    }

    fn fixed_lag(
        &mut self,
        settings: &FixedLag,
        t: f64,
        raw: &[DVec3],
        confidence: f32,
    ) -> Option<SmoothedPose> {
        let restart = self
            .held
            .back()
            .is_some_and(|h| t < h.t - SAME_TIME_S || h.joints.len() != raw.len());
        if restart {
            self.reset();
        }
        self.held.push_back(Held {
            t,
            joints: raw.to_vec(),
            confidence,
        });
        let due = t - settings.delay_s + SAME_TIME_S;
        let shown = self
            .held
            .iter()
            .rev()
            .map(|h| h.t)
            .find(|&ht| ht <= due)
            .filter(|&ht| self.shown_t.is_none_or(|s| ht > s + SAME_TIME_S))?;
        let out = self.window_mean(settings, shown)?;
        self.shown_t = Some(shown);
        // Later poses never look back past this one's window.
        while self
            .held
            .front()
            .is_some_and(|h| h.t < shown - settings.delay_s - SAME_TIME_S)
        {
            self.held.pop_front();
        }
        Some(out)
    }

    /// The raised-cosine mean of the held poses within `delay_s` of the held frame at `center`.
    fn window_mean(&self, settings: &FixedLag, center: f64) -> Option<SmoothedPose> {
        let middle = self
            .held
            .iter()
            .find(|h| (h.t - center).abs() <= SAME_TIME_S)?;
        let mut sum = vec![DVec3::ZERO; middle.joints.len()];
        let mut total = 0.0;
        for h in &self.held {
            let offset = h.t - center;
            if offset.abs() >= settings.delay_s {
                continue;
            }
            let w = (std::f64::consts::FRAC_PI_2 * offset / settings.delay_s)
                .cos()
                .powi(2);
            total += w;
            for (s, &j) in sum.iter_mut().zip(&h.joints) {
                *s += j * w;
            }
        }
        Some(SmoothedPose {
            t: middle.t,
            joints: sum.into_iter().map(|s| s / total).collect(),
            confidence: middle.confidence,
        })
    }

    /// Forgets the past (the next pose passes through, or the delay starts again).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(settings: &OneEuro, signal: impl Fn(f64) -> f64, frames: usize) -> Vec<f64> {
        let mut s = PoseSmoother::default();
        let settings = Smoothing::OneEuro(*settings);
        (0..frames)
            .map(|k| {
                let t = k as f64 / 30.0;
                one(&mut s, &settings, t, &[DVec3::new(signal(t), 0.0, 0.0)]).joints[0].x
            })
            .collect()
    }

    fn one(s: &mut PoseSmoother, settings: &Smoothing, t: f64, raw: &[DVec3]) -> SmoothedPose {
        s.filter(settings, t, raw, 1.0)
            .expect("One-Euro always gives a pose")
    }

    #[test]
    fn the_first_pose_passes_and_a_constant_stays_put() {
        let out = run(&OneEuro::default(), |_| 1.25, 20);
        assert!(out.iter().all(|&x| (x - 1.25).abs() < 1e-12), "{out:?}");
    }

    #[test]
    fn jitter_at_rest_is_cut_and_a_fast_move_is_followed() {
        let settings = OneEuro::default();
        // Alternating ±1 cm at rest: the output's swing is a small part of the input's.
        let jitter = run(
            &settings,
            |t| {
                if (t * 30.0).round() as i64 % 2 == 0 {
                    0.01
                } else {
                    -0.01
                }
            },
            120,
        );
        let swing = jitter[60..].iter().cloned().fold(f64::MIN, f64::max)
            - jitter[60..].iter().cloned().fold(f64::MAX, f64::min);
        assert!(swing < 0.15 * 0.02, "swing {swing}");
        // A steady 2 m/s move: the speed raises the cut-off, so the lag stays a few frames' travel, far
        // below what the cut-off at rest alone would give (1 / (2π · 1 Hz) = 0.16 s, i.e. 32 cm).
        let ramp = run(&settings, |t| 2.0 * t, 90);
        let lag = 2.0 * (89.0 / 30.0) - ramp[89];
        assert!(lag > 0.0 && lag < 0.1, "lag {lag}");
        let slow = OneEuro {
            beta: 0.0,
            ..settings
        };
        let slow_lag = 2.0 * (89.0 / 30.0) - run(&slow, |t| 2.0 * t, 90)[89];
        assert!(slow_lag > 2.0 * lag, "beta 0 lag {slow_lag}, default {lag}");
    }

    #[test]
    fn repeated_timestamps_and_resets_are_safe() {
        let settings = Smoothing::default();
        let mut s = PoseSmoother::default();
        one(&mut s, &settings, 1.0, &[DVec3::ZERO]);
        let out = one(&mut s, &settings, 1.0, &[DVec3::X]).joints;
        assert!(out[0].is_finite() && out[0].x >= 0.0 && out[0].x <= 1.0);
        s.reset();
        assert_eq!(
            one(&mut s, &settings, 2.0, &[DVec3::Y]).joints,
            vec![DVec3::Y]
        );
        // A different joint count starts afresh rather than mixing joints.
        assert_eq!(
            one(&mut s, &settings, 2.1, &[DVec3::Z, DVec3::X]).joints,
            vec![DVec3::Z, DVec3::X]
        );
    }

    #[test]
    fn settings_parse_from_text() {
        assert_eq!(Smoothing::parse("off").unwrap(), None);
        let euro = |m, b, d| {
            Some(Smoothing::OneEuro(OneEuro {
                min_cutoff_hz: m,
                beta: b,
                derivative_cutoff_hz: d,
            }))
        };
        assert_eq!(Smoothing::parse("0.8, 2").unwrap(), euro(0.8, 2.0, 1.0));
        assert_eq!(Smoothing::parse("1,0,3").unwrap(), euro(1.0, 0.0, 3.0));
        let lag = |delay_s| Some(Smoothing::FixedLag(FixedLag { delay_s }));
        assert_eq!(Smoothing::parse("fixed-lag").unwrap(), lag(0.2));
        assert_eq!(Smoothing::parse(" Fixed-Lag:0.3 ").unwrap(), lag(0.3));
        for bad in [
            "",
            "1",
            "1,2,3,4",
            "a,1",
            "-1,1",
            "1,-2",
            "fixed-lag:",
            "fixed-lag:0",
            "fixed-lag:5",
            "fixed-lag0.2",
            "fixed-lag:x",
        ] {
            let e = Smoothing::parse(bad).unwrap_err();
            assert!(
                e.to_string().contains(&format!("`{}`", bad.trim())),
                "{bad}: {e}"
            );
        }
    }

    /// Runs the fixed-lag smoother over `signal` sampled at 30 fps; returns (shown time, x) per pose and
    /// the poses drained at the end.
    fn run_lag(delay_s: f64, signal: impl Fn(f64) -> f64, frames: usize) -> Vec<(f64, f64)> {
        let settings = Smoothing::FixedLag(FixedLag { delay_s });
        let mut s = PoseSmoother::default();
        let mut out: Vec<(f64, f64)> = (0..frames)
            .filter_map(|k| {
                let t = k as f64 / 30.0;
                s.filter(&settings, t, &[DVec3::new(signal(t), 0.0, 0.0)], 1.0)
            })
            .map(|p| (p.t, p.joints[0].x))
            .collect();
        out.extend(s.drain(&settings).into_iter().map(|p| (p.t, p.joints[0].x)));
        out
    }

    #[test]
    fn fixed_lag_shows_every_frame_once_late_and_without_lag_on_a_steady_move() {
        // 0.2 s at 30 fps: the first pose comes with the 7th frame and shows the 1st.
        let settings = Smoothing::FixedLag(FixedLag { delay_s: 0.2 });
        let mut s = PoseSmoother::default();
        for k in 0..6 {
            assert!(
                s.filter(&settings, k as f64 / 30.0, &[DVec3::X], 1.0)
                    .is_none()
            );
        }
        let first = s.filter(&settings, 6.0 / 30.0, &[DVec3::X], 0.5).unwrap();
        assert!(
            first.t.abs() < 1e-12 && first.confidence == 1.0,
            "{first:?}"
        );
        // A steady 2 m/s move: every frame is shown once, in order, and (away from the ends, where the
        // window is one-sided) exactly where it was: the window is symmetric.
        let ramp = run_lag(0.2, |t| 2.0 * t, 90);
        assert_eq!(ramp.len(), 90);
        for (k, &(t, x)) in ramp.iter().enumerate() {
            assert!((t - k as f64 / 30.0).abs() < 1e-9, "frame {k} shown at {t}");
            if (6..84).contains(&k) {
                assert!((x - 2.0 * t).abs() < 1e-9, "frame {k}: {x} vs {}", 2.0 * t);
            }
        }
    }

    #[test]
    fn fixed_lag_cuts_jitter_more_than_one_euro() {
        let jitter = |t: f64| {
            if (t * 30.0).round() as i64 % 2 == 0 {
                0.01
            } else {
                -0.01
            }
        };
        let swing = |xs: &[f64]| {
            xs.iter().cloned().fold(f64::MIN, f64::max)
                - xs.iter().cloned().fold(f64::MAX, f64::min)
        };
        let lagged: Vec<f64> = run_lag(0.2, jitter, 120)[30..90]
            .iter()
            .map(|p| p.1)
            .collect();
        let euro = run(&OneEuro::default(), jitter, 120);
        assert!(
            swing(&lagged) < 0.01 * 0.02,
            "fixed-lag swing {}",
            swing(&lagged)
        );
        assert!(
            swing(&lagged) < 0.1 * swing(&euro[60..]),
            "{} vs {}",
            swing(&lagged),
            swing(&euro[60..])
        );
    }

    #[test]
    fn fixed_lag_restarts_when_time_goes_back_or_the_joints_change() {
        let settings = Smoothing::FixedLag(FixedLag { delay_s: 0.1 });
        let mut s = PoseSmoother::default();
        for k in 0..10 {
            s.filter(&settings, k as f64 / 30.0, &[DVec3::X], 1.0);
        }
        // Time jumps back: the delay starts again rather than mixing two streams.
        assert!(s.filter(&settings, 0.0, &[DVec3::Y], 1.0).is_none());
        // A different joint count: the same.
        assert!(
            s.filter(&settings, 0.1, &[DVec3::Y, DVec3::Z], 1.0)
                .is_none()
        );
        let drained = s.drain(&settings);
        assert_eq!(drained.len(), 1);
        assert_eq!(drained[0].joints, vec![DVec3::Y, DVec3::Z]);
        assert!(s.drain(&settings).is_empty());
        assert!(s.drain(&Smoothing::default()).is_empty());
    }

    #[test]
    fn bad_settings_are_refused_with_the_value() {
        assert!(OneEuro::default().validate().is_ok());
        let e = OneEuro {
            min_cutoff_hz: 0.0,
            ..OneEuro::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("min 0"), "{e}");
        let e = OneEuro {
            beta: f64::NAN,
            ..OneEuro::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("beta"), "{e}");
        let e = Smoothing::FixedLag(FixedLag {
            delay_s: f64::INFINITY,
        })
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("inf"), "{e}");
    }
}
