//! Pose smoothing: a One-Euro filter per joint (Casiez, Roussel and Vogel, CHI 2012).
//!
//! A learned solver passes some of the radio's frame-to-frame noise into its poses. A fixed low-pass
//! filter removes it but lags in fast moves; the One-Euro filter lowers its cut-off when a joint is
//! slow (where jitter shows) and raises it with the joint's speed (where lag shows). It works on the
//! frames' own timestamps, so an irregular frame rate needs no tuning. The Python reference loop
//! (`training/wip_train/stream.py`) runs the same arithmetic, and the runtime parity test holds the two
//! together.

use glam::DVec3;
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
    /// Reads `off`, `MIN_CUTOFF_HZ,BETA` or `MIN_CUTOFF_HZ,BETA,DERIVATIVE_CUTOFF_HZ` (the CLI's
    /// `--smoothing`); `off` gives `None`. The derivative cut-off defaults to 1 Hz.
    pub fn parse(text: &str) -> Result<Option<Self>, String> {
        let text = text.trim();
        if text.eq_ignore_ascii_case("off") {
            return Ok(None);
        }
        let values = text
            .split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| format!("smoothing `{text}`: {e}; expected {SMOOTHING_FORMAT}"))?;
        let settings = match values[..] {
            [min_cutoff_hz, beta] => Self {
                min_cutoff_hz,
                beta,
                ..Self::default()
            },
            [min_cutoff_hz, beta, derivative_cutoff_hz] => Self {
                min_cutoff_hz,
                beta,
                derivative_cutoff_hz,
            },
            _ => return Err(format!("smoothing `{text}`: expected {SMOOTHING_FORMAT}")),
        };
        settings
            .validate()
            .map_err(|e| format!("smoothing `{text}`: {e}"))?;
        Ok(Some(settings))
    }

    /// Checks that every setting is finite and the cut-offs are above zero.
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.min_cutoff_hz) || !ok(self.derivative_cutoff_hz) {
            return Err(format!(
                "One-Euro cut-offs must be finite and above 0 Hz, got min {} and derivative {}",
                self.min_cutoff_hz, self.derivative_cutoff_hz
            ));
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(format!(
                "One-Euro beta must be finite and 0 or more, got {}",
                self.beta
            ));
        }
        Ok(())
    }
}

/// What `OneEuro::parse` accepts, for its error messages.
const SMOOTHING_FORMAT: &str = "off or MIN_CUTOFF_HZ,BETA[,DERIVATIVE_CUTOFF_HZ]";

/// Shortest step the filter accepts, seconds: frames with the same (or an earlier) timestamp are treated
/// as this far apart, so a repeated timestamp never divides by zero.
const MIN_STEP_S: f64 = 1e-4;

/// Smoothing factor of a first-order low-pass at `cutoff_hz` for a step of `dt` seconds.
fn alpha(cutoff_hz: f64, dt: f64) -> f64 {
    1.0 / (1.0 + 1.0 / (TAU * cutoff_hz * dt))
}

/// The filter's state for one subject: every joint's filtered position and speed.
#[derive(Clone, Debug, Default)]
pub struct PoseSmoother {
    last_t: f64,
    position: Vec<DVec3>,
    velocity: Vec<DVec3>,
}

impl PoseSmoother {
    /// Filters one pose taken at `t` (seconds) and returns the smoothed joints. The first pose (and the
    /// first after the joint count changes) passes through unchanged.
    pub fn filter(&mut self, settings: &OneEuro, t: f64, raw: &[DVec3]) -> Vec<DVec3> {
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

    /// Forgets the past (the next pose passes through).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(settings: &OneEuro, signal: impl Fn(f64) -> f64, frames: usize) -> Vec<f64> {
        let mut s = PoseSmoother::default();
        (0..frames)
            .map(|k| {
                let t = k as f64 / 30.0;
                s.filter(settings, t, &[DVec3::new(signal(t), 0.0, 0.0)])[0].x
            })
            .collect()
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
        let settings = OneEuro::default();
        let mut s = PoseSmoother::default();
        s.filter(&settings, 1.0, &[DVec3::ZERO]);
        let out = s.filter(&settings, 1.0, &[DVec3::X]);
        assert!(out[0].is_finite() && out[0].x >= 0.0 && out[0].x <= 1.0);
        s.reset();
        assert_eq!(s.filter(&settings, 2.0, &[DVec3::Y]), vec![DVec3::Y]);
        // A different joint count starts afresh rather than mixing joints.
        assert_eq!(
            s.filter(&settings, 2.1, &[DVec3::Z, DVec3::X]),
            vec![DVec3::Z, DVec3::X]
        );
    }

    #[test]
    fn settings_parse_from_text() {
        assert_eq!(OneEuro::parse("off").unwrap(), None);
        let s = OneEuro::parse("0.8, 2").unwrap().unwrap();
        assert_eq!(
            (s.min_cutoff_hz, s.beta, s.derivative_cutoff_hz),
            (0.8, 2.0, 1.0)
        );
        assert_eq!(
            OneEuro::parse("1,0,3")
                .unwrap()
                .unwrap()
                .derivative_cutoff_hz,
            3.0
        );
        for bad in ["", "1", "1,2,3,4", "a,1", "-1,1", "1,-2"] {
            let e = OneEuro::parse(bad).unwrap_err();
            assert!(e.contains(&format!("`{bad}`")), "{bad}: {e}");
        }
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
        assert!(e.contains("min 0"), "{e}");
        let e = OneEuro {
            beta: f64::NAN,
            ..OneEuro::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.contains("beta"), "{e}");
    }
}
