//! Stance: when a foot stands still on the ground, from the site tracker's own velocity estimate.
//!
//! A zero-velocity detector as foot-mounted inertial navigation uses one, on the tracker's estimate instead of
//! an IMU: a foot whose tracked horizontal speed (the filter's, unconstrained: see
//! [`super::site_tracker::SiteTracker::with_feet`]) stays below [`StanceSettings::speed_on_m_s`] plants; a planted foot
//! lifts once that speed exceeds [`StanceSettings::speed_off_m_s`]. Hysteresis and minimum stance and swing
//! times keep range noise from flickering the state. While a foot is planted the tracker holds its velocity
//! at zero (a pseudo-measurement), so its position becomes the mean of every range since it landed rather
//! than of the last few, and the sites ranged against it gain from that. It also measures the planted
//! foot's height as [`StanceSettings::planted_height_m`] (level ground at the anchors' floor): near the
//! floor the anchors' ranges have no vertical gradient, and their noise only ever lifts a site there.
//! A person's planted foot also lifts where its unconstrained estimate slides away from where it is held
//! ([`StanceSettings::slide_m`], [`StanceSettings::for_person`]).
//!
//! Horizontal speed only: with the anchors on the floor a site's height is its least observed coordinate,
//! and its vertical velocity the noisiest.

/// σ of a planted foot's height pseudo-measurement as a share of the body's height (see
/// [`StanceSettings::for_height`]).
const PLANTED_HEIGHT_SIGMA_SHARE: f64 = 0.35;

/// Thresholds of the stance test. [`StanceSettings::for_height`] scales them to a body.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StanceSettings {
    /// A swinging foot plants once its tracked horizontal speed falls below this, m/s.
    pub speed_on_m_s: f64,
    /// A planted foot lifts once its unconstrained tracked horizontal speed exceeds this, m/s.
    pub speed_off_m_s: f64,
    /// A plant lasts at least this long, seconds.
    pub min_stance_s: f64,
    /// A swing lasts at least this long, seconds.
    pub min_swing_s: f64,
    /// σ of the zero-velocity pseudo-measurement of a planted foot, m/s (a foot rolls over its sole: it is
    /// not a point pinned to the floor).
    pub zero_velocity_sigma_m_s: f64,
    /// White-acceleration process noise of a planted foot, m/s² per √Hz.
    pub stance_accel_m_s2: f64,
    /// Where a planted foot's tag stands above the floor, metres: while a foot is planted its height is
    /// measured as this (floor anchors see least of a height near the floor, and their noise only ever
    /// lifts a site there, so a foot would otherwise hover).
    pub planted_height_m: f64,
    /// σ of that height pseudo-measurement, metres; 0 turns it off. It assumes level ground at the
    /// anchors' floor: a foot planted higher than the tracker's gate of σs (about twice a dog's withers
    /// height on a ledge) is left to its ranges, but one on a lower step or a slope is drawn towards the
    /// floor; turn it off there.
    pub planted_height_sigma_m: f64,
    /// A planted foot also lifts once its unconstrained twin stands more than this far from it
    /// horizontally, metres (a foot that pivots or shuffles slower than the lift speed); 0 turns it off.
    /// It then takes the twin's position too, not only its velocity.
    pub slide_m: f64,
    /// Whether the tracker's check that a site has not settled into a wrong solution (a site far from the
    /// frame's own multilateration is placed afresh from it) counts this foot's height, or only its place
    /// across the floor. Near the anchors' plane that multilateration's height is nearly singular: it
    /// grows as the square root of the range error (a paw on the floor 2 m beyond floor anchors 3 m apart
    /// is put 0.45 m up by a 2 cm error), so a paw checked on its height is re-placed in the air, where
    /// the floor's gate then takes it for a paw on a ledge. A person's feet, ranged from the pelvis and
    /// head above them, keep the full check.
    pub check_height: bool,
}

impl StanceSettings {
    /// Settings for a body whose hips (a human's) or withers (an animal's) stand `height` metres high:
    /// the minimum times scale with the square root of the height (a pendulum's period; dynamic
    /// similarity). The speeds do not: they separate a swing from what UWB range noise makes of a foot
    /// that stands, and that noise does not shrink or grow with the animal. A planted foot's tag stands at
    /// a tenth of the height (a lower leg's share: 4 cm on a dog, 8 cm on a person's ankle). What they
    /// give is measured by `wip-mocap eval` (figures in `docs/measurements.md`).
    pub fn for_height(height: f64) -> Self {
        let height = height.max(0.1);
        let scale = (height / 0.9).sqrt();
        Self {
            speed_on_m_s: 0.8,
            speed_off_m_s: 1.2,
            min_stance_s: 0.2 * scale,
            min_swing_s: 0.1 * scale,
            zero_velocity_sigma_m_s: 0.02,
            stance_accel_m_s2: 0.3,
            planted_height_m: 0.09 * height,
            planted_height_sigma_m: PLANTED_HEIGHT_SIGMA_SHARE * height,
            slide_m: 0.0,
            check_height: false,
        }
    }

    /// Settings for a person whose hips stand `hips_height` metres high ([`Self::for_height`] changed
    /// where people differ from animals, measured with `wip-mocap eval` on Bandai Namco dataset 1, figures
    /// in `docs/measurements.md`): a person's ankle tag rolls, pivots and shuffles on a planted foot (turns,
    /// dances), so a plant may end as soon as it began (a minimum stance of 0.05 s at 0.9 m), the foot's
    /// velocity is held near zero loosely (0.2 m/s), and a foot whose unconstrained estimate has moved 15 %
    /// of the hips' height from where it stands lifts whatever its speed. On the quadrupeds' paws, whose
    /// sites are noisier against their size, the slide test raised the site error.
    pub fn for_person(hips_height: f64) -> Self {
        let base = Self::for_height(hips_height);
        let scale = (hips_height.max(0.1) / 0.9).sqrt();
        Self {
            min_stance_s: 0.05 * scale,
            zero_velocity_sigma_m_s: 0.2,
            slide_m: 0.15 * hips_height.max(0.1),
            check_height: true,
            ..base
        }
    }

    /// These settings with `KEY=VALUE` overrides separated by commas (the CLI's `--stance`): `on`, `off`
    /// (m/s), `min_stance`, `min_swing` (s), `zero_sigma` (m/s), `accel` (m/s²), `floor`, `floor_sigma`
    /// (m; `floor_sigma=0` turns the planted height off), `slide` (m; 0 turns the slide test off),
    /// `check_height` (1 or 0: [`Self::check_height`]).
    pub fn with_overrides(self, text: &str) -> Result<Self, crate::SettingError> {
        let mut s = self;
        for (_, key, v) in crate::error::numeric_overrides(text, "stance")? {
            let slot = match key {
                "on" => &mut s.speed_on_m_s,
                "off" => &mut s.speed_off_m_s,
                "min_stance" => &mut s.min_stance_s,
                "min_swing" => &mut s.min_swing_s,
                "zero_sigma" => &mut s.zero_velocity_sigma_m_s,
                "accel" => &mut s.stance_accel_m_s2,
                "floor" => &mut s.planted_height_m,
                "floor_sigma" => &mut s.planted_height_sigma_m,
                "slide" => &mut s.slide_m,
                "check_height" => {
                    s.check_height = if v == 0.0 {
                        false
                    } else if v == 1.0 {
                        true
                    } else {
                        return Err(
                            format!("stance setting `check_height` is 1 or 0, got {v}").into()
                        );
                    };
                    continue;
                }
                other => {
                    return Err(format!(
                        "unknown stance setting `{other}`: expected on, off, min_stance, min_swing, zero_sigma, accel, floor, floor_sigma, slide or check_height"
                    ).into());
                }
            };
            *slot = v;
        }
        s.validate()?;
        Ok(s)
    }

    /// Checks that every value is finite and positive (the minimum times may be zero) and that a foot
    /// lifts at a higher speed than it plants.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        let positive = [
            ("speed_on_m_s", self.speed_on_m_s),
            ("speed_off_m_s", self.speed_off_m_s),
            ("zero_velocity_sigma_m_s", self.zero_velocity_sigma_m_s),
            ("stance_accel_m_s2", self.stance_accel_m_s2),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("stance setting `{name}` = {v} must be finite and above 0").into());
        }
        for (name, v, max, unit) in [
            ("min_stance_s", self.min_stance_s, 10.0, "s"),
            ("min_swing_s", self.min_swing_s, 10.0, "s"),
            ("planted_height_m", self.planted_height_m, 2.0, "m"),
            (
                "planted_height_sigma_m",
                self.planted_height_sigma_m,
                2.0,
                "m",
            ),
            ("slide_m", self.slide_m, 2.0, "m"),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(format!(
                    "stance setting `{name}` = {v} must be between 0 and {max} {unit}"
                )
                .into());
            }
        }
        if self.speed_off_m_s < self.speed_on_m_s {
            return Err(format!(
                "stance setting `off` = {} must not be below `on` = {}",
                self.speed_off_m_s, self.speed_on_m_s
            )
            .into());
        }
        Ok(())
    }
}

/// A person's stance test as the CLI and the Bevy plugin run it by default: the layout's sites on the feet
/// or ankles ([`SensorLayout::person_foot_sites`]) with [`StanceSettings::for_person`] for hips 0.9 m
/// high. None where the poses are smoothed fixed-lag (`fixed_lag`): a smoother that sees the frames after
/// each one places a person's feet better without the test (measured with `wip-mocap eval`, figures in
/// `docs/measurements.md`), nor where the layout has no feet.
pub fn person_stance(
    layout: &crate::skeleton::SensorLayout,
    fixed_lag: bool,
) -> Option<(Vec<usize>, StanceSettings)> {
    let feet = layout.person_foot_sites();
    (!fixed_lag && !feet.is_empty()).then(|| (feet, StanceSettings::for_person(0.9)))
}

/// A foot's stance at one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stance {
    /// Whether the foot is planted (the hysteresis' state: what the tracker constrains and what foot
    /// locking should follow).
    pub planted: bool,
    /// The probability that the foot's true horizontal speed is below the current threshold (`on` while
    /// it swings, `off` while it stands), given the tracked speed and its σ: how sure the state is.
    pub probability: f32,
}

/// One foot's stance state.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StanceDetector {
    planted: bool,
    /// Time the current state began.
    since: f64,
}

impl StanceDetector {
    /// A detector that starts in swing.
    pub(crate) fn new(t: f64) -> Self {
        Self {
            planted: false,
            since: t,
        }
    }

    pub(crate) fn planted(&self) -> bool {
        self.planted
    }

    /// Feeds one frame: the foot's unconstrained horizontal speed and its σ (m/s), and whether its
    /// unconstrained estimate has slid farther than [`StanceSettings::slide_m`] from where a planted foot
    /// is held. Returns the new stance.
    pub(crate) fn update(
        &mut self,
        t: f64,
        speed: f64,
        speed_sigma: f64,
        slid: bool,
        s: &StanceSettings,
    ) -> Stance {
        let held = t - self.since;
        let threshold = if self.planted {
            s.speed_off_m_s
        } else {
            s.speed_on_m_s
        };
        let switch = if self.planted {
            (speed > threshold || slid) && held >= s.min_stance_s
        } else {
            speed < threshold && held >= s.min_swing_s
        };
        if switch {
            self.planted = !self.planted;
            self.since = t;
        }
        // Φ(z) by its logistic approximation (within 0.01 everywhere).
        let z = (threshold - speed) / speed_sigma.max(1e-3);
        let probability = (1.0 / (1.0 + (-1.702 * z).exp())) as f32;
        Stance {
            planted: self.planted,
            probability,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feet_plant_when_slow_lift_when_fast_and_keep_each_state_its_minimum_time() {
        let s = StanceSettings::for_height(0.9);
        let mut d = StanceDetector::new(0.0);
        let dt = 1.0 / 30.0;
        let mut t = 0.0;
        // Fast: swing. Slow: planted after the minimum swing time.
        for _ in 0..5 {
            t += dt;
            assert!(!d.update(t, 2.0, 0.1, false, &s).planted);
        }
        t += dt;
        let st = d.update(t, 0.05, 0.1, false, &s);
        assert!(st.planted && st.probability > 0.9, "{st:?}");
        // A burst of speed right after landing does not lift it before the minimum stance time...
        t += dt;
        assert!(d.update(t, 2.0, 0.1, false, &s).planted);
        // ...and a speed between the thresholds keeps it planted (hysteresis).
        for _ in 0..10 {
            t += dt;
            assert!(
                d.update(t, 0.5 * (s.speed_on_m_s + s.speed_off_m_s), 0.05, false, &s)
                    .planted
            );
        }
        t += dt;
        let st = d.update(t, 2.0, 0.1, false, &s);
        assert!(!st.planted && st.probability < 0.1, "{st:?}");
    }

    #[test]
    fn a_planted_foot_that_slid_lifts_after_its_minimum_stance_whatever_its_speed() {
        let s = StanceSettings::for_person(0.9);
        let dt = 1.0 / 30.0;
        let mut d = StanceDetector::new(0.0);
        let mut t = 0.0;
        for _ in 0..10 {
            t += dt;
            d.update(t, 0.05, 0.05, false, &s);
        }
        assert!(d.planted());
        // Slower than either speed threshold: planted until the twin is said to have slid.
        for _ in 0..10 {
            t += dt;
            assert!(d.update(t, 0.3, 0.05, false, &s).planted);
        }
        t += dt;
        assert!(!d.update(t, 0.3, 0.05, true, &s).planted);
        // It plants again after its minimum swing, and a slide right away waits out the minimum stance.
        t += s.min_swing_s + dt;
        assert!(d.update(t, 0.3, 0.05, false, &s).planted);
        if s.min_stance_s > 0.0 {
            assert!(
                d.update(t + 0.5 * s.min_stance_s, 0.3, 0.05, true, &s)
                    .planted
            );
        }
    }

    #[test]
    fn a_persons_feet_are_tested_live_only_and_only_where_the_layout_has_feet() {
        use crate::skeleton::SensorLayout;
        let (feet, stance) = person_stance(&SensorLayout::feet(), false).expect("live");
        assert_eq!(feet, vec![4, 5]);
        assert_eq!(stance, StanceSettings::for_person(0.9));
        assert!(person_stance(&SensorLayout::feet(), true).is_none());
        assert!(person_stance(&SensorLayout::knees(), false).is_none());
        assert!(person_stance(&SensorLayout::quadruped_sites(), false).is_none());
    }

    #[test]
    fn settings_scale_with_the_body_and_are_checked() {
        let human = StanceSettings::for_height(0.9);
        let camel = StanceSettings::for_height(0.9 * 4.0);
        assert!((camel.min_stance_s / human.min_stance_s - 2.0).abs() < 1e-9);
        assert_eq!(camel.speed_on_m_s, human.speed_on_m_s);
        // A planted foot's height and its σ grow with the body.
        assert!((camel.planted_height_m / human.planted_height_m - 4.0).abs() < 1e-9);
        assert!((camel.planted_height_sigma_m / human.planted_height_sigma_m - 4.0).abs() < 1e-9);
        let floor = human.with_overrides("floor=0.05,floor_sigma=0").unwrap();
        assert_eq!(
            (floor.planted_height_m, floor.planted_height_sigma_m),
            (0.05, 0.0)
        );
        // A person's feet are checked in height against the frame's multilateration, an animal's paws
        // across the floor only, unless told otherwise.
        assert!(StanceSettings::for_person(0.9).check_height && !human.check_height);
        assert!(human.with_overrides("check_height=1").unwrap().check_height);
        assert!(
            human
                .with_overrides("check_height=2")
                .unwrap_err()
                .to_string()
                .contains("1 or 0")
        );
        assert!(
            human
                .with_overrides("floor=-0.1")
                .unwrap_err()
                .to_string()
                .contains("planted_height_m")
        );
        let o = human
            .with_overrides("on=0.2, off=0.5,min_stance=0")
            .unwrap();
        assert_eq!(
            (o.speed_on_m_s, o.speed_off_m_s, o.min_stance_s),
            (0.2, 0.5, 0.0)
        );
        assert!(
            human
                .with_overrides("on=0.9,off=0.5")
                .unwrap_err()
                .to_string()
                .contains("`off`")
        );
        assert!(
            human
                .with_overrides("zero_sigma=-1")
                .unwrap_err()
                .to_string()
                .contains("zero_velocity")
        );
        assert!(
            human
                .with_overrides("speed=1")
                .unwrap_err()
                .to_string()
                .contains("unknown")
        );
        assert!(
            human
                .with_overrides("on")
                .unwrap_err()
                .to_string()
                .contains("KEY=VALUE")
        );
    }
}
