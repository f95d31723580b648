//! Measured-site fusion: pulling a learned solver's sensor sites towards where their own ranges put them.
//!
//! A learned model trained on one lab's motion shrinks what it sees towards the poses it knows: with exact
//! ranges the shipped WiP-H still puts its end-effectors ~5 cm from where the ranges say they are, and on a
//! second lab's motion its sites are further off than geometry alone places them (the model card gives
//! the measurements). Each site's measurement is a position with an information matrix ([`MeasuredSite`]):
//! by default the site tracker's estimate and its inverse covariance
//! ([`super::site_tracker::SiteEstimate::as_measurement`]); otherwise each frame's own least-squares
//! placement ([`super::multilateration`]) with the information [`measure_sites`] gives it (the range
//! directions, scaled by the frame's range residual). [`SiteFusion::fuse`] combines each site of the
//! model's pose with its measurement as two Gaussian estimates — the model's with the covariance that
//! [`NetworkError`] estimates from how far, and in which directions, the model's sites have lately been
//! from the measurements (or a fixed isotropic σ) — so firm measurements win, noisy ones move a site only
//! along the directions they constrain well, a model that keeps missing its measurements loses to them
//! (along the directions it misses), and an unmeasured site keeps the model's place. The root site's
//! correction moves the whole body; every other site's spreads along its limb (see [`SiteLimb`]).
//!
//! Per-frame placements fuse with each raw pose, before smoothing (the smoother then removes the
//! measurement noise the fused sites carry); the tracker's estimates, smooth already, fuse with the
//! smoothed pose.

use super::multilateration::{Placement, outer};
use crate::skeleton::SensorLayout;
use glam::{DMat3, DVec3};

/// The range residual is never taken below this (metres), so exact ranges give a large but finite
/// information.
const MIN_RESIDUAL_M: f64 = 1e-3;

/// Measured-site fusion settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SiteFusion {
    /// The model's site uncertainty, metres (one standard deviation per axis): smaller trusts the model
    /// more against the ranges. With `adapt_s` it is the floor under the running estimate.
    pub network_sigma_m: f64,
    /// Time constant, seconds, of a running estimate of how far, and in which directions, the model's
    /// sites actually lie from the measurements, per site and subject ([`NetworkError`]): on motion the
    /// model knows it stays near the floor and the model's place wins; on motion unlike its training data
    /// it grows, along the directions the model misses, and there the measurements win. `None` keeps
    /// `network_sigma_m` fixed, the same on every axis.
    pub adapt_s: Option<f64>,
    /// Weigh each site by the model's own σ for it, frame by frame, when the model outputs one (a
    /// `sigma` output, contract version 3): it raises the floor under that site's fixed or running
    /// uncertainty (`network_sigma_m`) for the frame. A model without it is weighed as if this were off.
    /// Off by default: on the training lab's held-out motion the model's σ costs more than it gains on
    /// other labs' (see the model card).
    pub model_sigma: bool,
}

impl Default for SiteFusion {
    /// Adaptive, over 1 s, from a floor of 2.5 cm (the fixed uncertainty that gave the lowest
    /// end-effector error on simulated training-split motion under the paper's noise).
    fn default() -> Self {
        Self {
            network_sigma_m: 0.025,
            adapt_s: Some(1.0),
            model_sigma: false,
        }
    }
}

/// A subject's running estimate of the model's site error against the measurements (see
/// [`SiteFusion::adapt_s`]).
///
/// The error is kept as a covariance, not one number: where the model is off along one direction only (a
/// site placed too high under range bias, the direction floor anchors observe worst), it loses to the
/// measurement along that direction and keeps its place along the others.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NetworkError {
    /// Per site: running mean of (model − measurement)(model − measurement)ᵀ, m².
    second_moment: Vec<DMat3>,
    /// Per site: running mean of the measurement's own covariance, m².
    measured_cov: Vec<DMat3>,
    last_t: Option<f64>,
}

impl NetworkError {
    /// The model's current σ per site, metres, never below `floor`: the root mean of its covariance's
    /// three axes.
    pub fn sigmas(&self, floor: f64) -> Vec<f64> {
        self.covariances(&vec![floor; self.second_moment.len()])
            .iter()
            .map(|c| ((c.x_axis.x + c.y_axis.y + c.z_axis.z) / 3.0).sqrt())
            .collect()
    }

    /// The model's current error covariance per site, m²: the measured disagreement less the
    /// measurement's own covariance (the share of it that clear links carry,
    /// [`MeasuredSite::clear_share`]), each principal variance at least `floors[k]`² for site `k` (a site
    /// never seen measured gets its floor² on every axis).
    pub fn covariances(&self, floors: &[f64]) -> Vec<DMat3> {
        self.second_moment
            .iter()
            .zip(&self.measured_cov)
            .zip(floors)
            .map(|((s, c), &floor)| {
                if !s.is_finite() {
                    return DMat3::from_diagonal(DVec3::splat(floor * floor));
                }
                let d = *s - *c;
                let flat = [
                    d.x_axis.x, d.y_axis.x, d.z_axis.x, d.x_axis.y, d.y_axis.y, d.z_axis.y,
                    d.x_axis.z, d.y_axis.z, d.z_axis.z,
                ];
                let (values, vectors) = crate::linalg::symmetric_eigen(&flat, 3);
                values
                    .iter()
                    .zip(&vectors)
                    .map(|(&l, v)| {
                        let v = DVec3::new(v[0], v[1], v[2]);
                        outer(v, v) * l.max(floor * floor)
                    })
                    .fold(DMat3::ZERO, |a, b| a + b)
            })
            .collect()
    }

    /// Adds one frame at time `t`: `model[k]` is site `k`'s place in the model's pose, `measured[k]` its
    /// measurement.
    fn update(&mut self, t: f64, tau: f64, model: &[DVec3], measured: &[Option<MeasuredSite>]) {
        if self.second_moment.len() != model.len() {
            self.second_moment = vec![DMat3::NAN; model.len()];
            self.measured_cov = vec![DMat3::ZERO; model.len()];
        }
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        let alpha = 1.0 - (-dt / tau).exp();
        for (k, (p, m)) in model.iter().zip(measured).enumerate() {
            let Some(m) = m else { continue };
            // Only the share of the measurement's uncertainty that clear links carry explains the
            // disagreement: a weak link's range misled the network as much as it would the measurement,
            // which weighed it down, so there the disagreement is the network's own.
            let cov = m.information.inverse() * m.clear_share;
            let d = *p - m.position;
            let sq = outer(d, d);
            if !(cov.is_finite() && sq.is_finite()) {
                continue;
            }
            if self.second_moment[k].is_nan() {
                self.second_moment[k] = sq;
                self.measured_cov[k] = cov;
            } else {
                let (s, c) = (self.second_moment[k], self.measured_cov[k]);
                self.second_moment[k] = s + (sq - s) * alpha;
                self.measured_cov[k] = c + (cov - c) * alpha;
            }
        }
    }
}

impl SiteFusion {
    /// Reads `off` (no fusion), `adaptive` (a running estimate over a 2.5 cm floor), `adaptive:FLOOR_M`,
    /// or a fixed model site uncertainty in metres, e.g. `0.025`; any of these but `off` may end in
    /// `+model` to weigh each site by the model's own σ as well ([`Self::model_sigma`]), e.g.
    /// `adaptive+model` or `0.005+model`.
    pub fn parse(text: &str) -> Result<Option<Self>, crate::SettingError> {
        let text = text.trim();
        if text.eq_ignore_ascii_case("off") {
            return Ok(None);
        }
        let (base, model_sigma) = match text.strip_suffix("+model") {
            Some(base) => (base, true),
            None => (text, false),
        };
        let (number, adapt_s) = if base == "adaptive" {
            (None, Self::default().adapt_s)
        } else {
            match base.strip_prefix("adaptive:") {
                Some(floor) => (Some(floor), Self::default().adapt_s),
                None => (Some(base), None),
            }
        };
        let network_sigma_m = match number {
            None => Self::default().network_sigma_m,
            Some(number) => number.parse::<f64>().map_err(|e| {
                format!("site fusion `{text}`: {e}; expected `off`, `adaptive`, `adaptive:FLOOR_M` or the model's site uncertainty in metres, e.g. 0.025, each optionally followed by `+model`")
            })?,
        };
        let fusion = Self {
            network_sigma_m,
            adapt_s,
            model_sigma,
        };
        fusion
            .validate()
            .map_err(|e| format!("site fusion `{text}`: {e}"))?;
        Ok(Some(fusion))
    }

    /// Checks that the uncertainty (and the time constant) is finite and above zero.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        if let Some(tau) = self.adapt_s.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(format!(
                "the model's error estimate needs a time constant above 0 s, got {tau}"
            )
            .into());
        }
        if self.network_sigma_m.is_finite() && self.network_sigma_m > 0.0 {
            Ok(())
        } else {
            Err(format!(
                "the model's site uncertainty must be finite and above 0 m, got {}",
                self.network_sigma_m
            )
            .into())
        }
    }

    /// Fuses a pose in place (anchor frame, metres). `nodes` are the solver's output nodes, of which the
    /// first `body` are the body (anchors after them are left alone); `site_nodes[k]` is the node of measured
    /// site `k` (site 0 the root) and `measured[k]` its measurement; `limbs[k]` how site `k`'s correction
    /// spreads (empty for a solver that outputs the sites only).
    ///
    /// Every site is fused from the network's own place for it (its estimate in the anchor frame), so a site
    /// that its ranges fix only loosely stays near that place rather than following the root's correction;
    /// a site without a measurement moves with the body.
    ///
    /// With [`Self::adapt_s`], `error` (the subject's running estimate, updated here with this frame at
    /// time `t`) sets each site's uncertainty; without, `network_sigma_m` does. With
    /// [`Self::model_sigma`], `model_sigmas[k]` (the model's own σ for site `k` in this frame, metres)
    /// raises it.
    #[allow(clippy::too_many_arguments)]
    pub fn fuse(
        &self,
        nodes: &mut [DVec3],
        body: usize,
        site_nodes: &[usize],
        measured: &[Option<MeasuredSite>],
        limbs: &[SiteLimb],
        error: &mut NetworkError,
        t: f64,
        model_sigmas: Option<&[f64]>,
    ) {
        // The model's own σ (with `model_sigma`) only ever raises a site's floor: a model that says it
        // does not know lets the measurements win, but it cannot claim more certainty than its track
        // record.
        let floors: Vec<f64> = (0..site_nodes.len())
            .map(|k| {
                let own = model_sigmas
                    .filter(|_| self.model_sigma)
                    .and_then(|o| o.get(k).copied());
                own.map_or(self.network_sigma_m, |o| o.max(self.network_sigma_m))
            })
            .collect();
        let covs: Vec<DMat3> = match self.adapt_s {
            Some(tau) => {
                let model: Vec<DVec3> = site_nodes.iter().map(|&n| nodes[n]).collect();
                error.update(t, tau, &model, measured);
                error.covariances(&floors)
            }
            None => floors
                .iter()
                .map(|f| DMat3::from_diagonal(DVec3::splat(f * f)))
                .collect(),
        };
        let fused: Vec<Option<DVec3>> = site_nodes
            .iter()
            .zip(measured)
            .zip(&covs)
            .map(|((&node, m), cov)| {
                let prior_info = cov.inverse();
                m.as_ref().and_then(|m| {
                    let a = m.information + prior_info;
                    let b = m.information * m.position + prior_info * nodes[node];
                    let x = a.inverse() * b;
                    x.is_finite().then_some(x)
                })
            })
            .collect();
        for (k, (&node, target)) in site_nodes.iter().zip(&fused).enumerate() {
            let Some(target) = *target else { continue };
            let delta = target - nodes[node];
            if k == 0 {
                // The root site carries the body.
                nodes[..body].iter_mut().for_each(|p| *p += delta);
                continue;
            }
            match limbs.get(k) {
                Some(limb) if !limb.chain.is_empty() => limb.apply(nodes, delta),
                _ => nodes[node] = target,
            }
        }
    }
}

/// The joints a site's correction moves, for a solver that outputs the whole body: the site's limb up to
/// (not including) the first joint whose parent branches, or another site; and the joints below the site
/// (a hand below a wrist site), which move with it rigidly. Along the limb the correction falls linearly
/// with the length from the limb's first joint, which stays: an elbow moves by the share of the arm's length
/// that lies between it and the collar.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SiteLimb {
    /// The site's joint, then its ancestors up to the limb's fixed first joint (last).
    pub chain: Vec<usize>,
    /// The joints below the site, down to the next site.
    pub below: Vec<usize>,
}

impl SiteLimb {
    /// The limbs of every site of `layout` (site 0, the root, moves the body and has none).
    pub fn of_layout(layout: &SensorLayout) -> Vec<Self> {
        let parents = &layout.joints.parents;
        let sites = layout.site_joints();
        let children = |j: usize| (0..parents.len()).filter(move |&c| parents[c] == Some(j));
        sites
            .iter()
            .enumerate()
            .map(|(k, &site)| {
                if k == 0 {
                    return Self::default();
                }
                let mut chain = vec![site];
                let mut j = site;
                while let Some(p) = parents[j] {
                    chain.push(p);
                    // `p` is the limb's fixed first joint when it branches, is a site, is the root, or
                    // hangs from a branching joint (a collar from the chest, a hip from the pelvis).
                    let first = children(p).count() > 1
                        || sites.contains(&p)
                        || parents[p].is_none_or(|g| children(g).count() > 1);
                    if first {
                        break;
                    }
                    j = p;
                }
                let mut below = Vec::new();
                let mut stack: Vec<usize> = children(site).collect();
                while let Some(c) = stack.pop() {
                    if sites.contains(&c) {
                        continue;
                    }
                    below.push(c);
                    stack.extend(children(c));
                }
                Self { chain, below }
            })
            .collect()
    }

    /// Moves the limb by a site correction `delta`, weighted by the pose's own bone lengths.
    fn apply(&self, nodes: &mut [DVec3], delta: DVec3) {
        let bones: Vec<f64> = self
            .chain
            .windows(2)
            .map(|w| (nodes[w[0]] - nodes[w[1]]).length())
            .collect();
        let total: f64 = bones.iter().sum();
        let mut from_root = total;
        for (i, &joint) in self.chain.iter().enumerate() {
            if i + 1 == self.chain.len() {
                break; // the limb's first joint stays
            }
            let w = if total > 1e-9 { from_root / total } else { 1.0 };
            nodes[joint] += delta * w;
            from_root -= bones[i];
        }
        for &joint in &self.below {
            nodes[joint] += delta;
        }
    }
}

/// A site placed from its own ranges, and how firmly they place it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredSite {
    /// Least-squares position, anchor frame, metres.
    pub position: DVec3,
    /// Inverse covariance of `position`, 1/m²: the site's weighted range directions Σ w·u·uᵀ divided by
    /// the frame's mean squared range residual.
    pub information: DMat3,
    /// The share, in [0, 1], of the site's ranges that the radios reported clear (link quality at least
    /// [`super::site_tracker::QUALITY_CLEAR`]), for a measurement that weighs weak links down (the site
    /// tracker's); 1 for one that does not, or where no quality was reported. [`NetworkError`] counts
    /// only this share of the measurement's covariance as the measurement's own error.
    pub clear_share: f64,
}

/// The fusion's measurement of every site from one frame's placement ([`place_sites`] with
/// [`Multilateration::default`]'s settings, which leave a site without all three anchor ranges unplaced):
/// its position in metres and its information. `scale` is the metres per normalised unit the placement
/// was made in (the solver's head–pelvis scale). An unplaced site is `None`; with no used range at all,
/// every site is.
///
/// [`place_sites`]: super::multilateration::place_sites
/// [`Multilateration::default`]: super::multilateration::Multilateration::default
pub fn measure_sites(placement: &Placement, scale: f64) -> Vec<Option<MeasuredSite>> {
    let sites = placement.sites.len();
    // How well the ranges agree with the solution, over every used range.
    let (mut sq, mut total) = (0.0, 0.0);
    for (i, pairs) in placement.pairs.iter().enumerate() {
        if !placement.placed[i] {
            continue;
        }
        for &(j, r, w) in pairs {
            let e = (placement.sites[i] - placement.node(j)).length() - r;
            sq += w * e * e;
            total += w;
        }
    }
    if total <= 0.0 {
        return vec![None; sites];
    }
    let residual = ((sq / total).sqrt() * scale).max(MIN_RESIDUAL_M);
    (0..sites)
        .map(|i| {
            if !placement.placed[i] {
                return None;
            }
            let p = placement.sites[i];
            let mut info = DMat3::ZERO;
            for &(j, _, w) in &placement.pairs[i] {
                let u = (p - placement.node(j)).normalize_or_zero();
                info += outer(u, u) * w;
            }
            Some(MeasuredSite {
                position: p * scale,
                information: info * (1.0 / (residual * residual)),
                clear_share: 1.0,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::Anchors;
    use crate::solve::multilateration::test_util::{body_sites, exact_ranges};
    use crate::solve::multilateration::{Multilateration, place_sites};

    fn square_anchors() -> Anchors {
        Anchors::square(3.0)
    }

    /// `measure_sites` on ranges in metres, placed in units of `scale` metres as the solver does.
    fn measure(d: &[f64], ok: &[bool], scale: f64) -> Vec<Option<MeasuredSite>> {
        let a = square_anchors().positions;
        let anchors = Anchors::new(a[1].x / scale, a[2] / scale);
        let dn: Vec<f64> = d.iter().map(|v| v / scale).collect();
        let placement = place_sites(&dn, ok, 6, &anchors, &Multilateration::default());
        measure_sites(&placement, scale)
    }

    /// The exact M × M distances among the sites and the 3 m square's anchors, all valid.
    fn ranges(sites: &[DVec3]) -> (Vec<f64>, Vec<bool>) {
        exact_ranges(sites, &square_anchors())
    }

    #[test]
    fn exact_ranges_place_every_site_with_a_large_information() {
        let sites = body_sites();
        let (d, ok) = ranges(&sites);
        let measured = measure(&d, &ok, 0.65);
        for (m, p) in measured.iter().zip(&sites) {
            let m = m.expect("fully ranged");
            assert!((m.position - *p).length() < 1e-4, "{m:?} vs {p}");
            // Residual floored at 1 mm: at least 1e5 per m² along every axis for six well spread ranges.
            assert!(m.information.determinant() > 1e12, "{m:?}");
        }
    }

    #[test]
    fn noisy_ranges_give_a_smaller_information_and_a_site_without_anchor_ranges_is_unplaced() {
        let sites = body_sites();
        let (mut d, mut ok) = ranges(&sites);
        let m = 9;
        for (k, v) in d.iter_mut().enumerate() {
            let (i, j) = (k / m, k % m);
            if i != j && (i < 6 || j < 6) {
                *v += 0.05 * (((i * 7 + j * 3) % 5) as f64 - 2.0) / 2.0;
            }
        }
        ok[2 * m + 7] = false; // left wrist – anchor x dropped
        ok[7 * m + 2] = false;
        let measured = measure(&d, &ok, 0.65);
        assert!(measured[2].is_none());
        let clean = measure(&ranges(&sites).0, &[true; 81], 0.65);
        for k in [0, 1, 3, 4, 5] {
            let (noisy, exact) = (measured[k].unwrap(), clean[k].unwrap());
            assert!(
                (noisy.position - sites[k]).length() < 0.15,
                "site {k}: {noisy:?}"
            );
            assert!(noisy.information.determinant() < exact.information.determinant() * 1e-3);
        }
    }

    #[test]
    fn fusion_with_exact_ranges_puts_the_sites_on_their_measurement_and_moves_the_limbs() {
        let layout = SensorLayout::feet();
        let limbs = SiteLimb::of_layout(&layout);
        let wrist = layout.site_joints()[2];
        let elbow = layout.joints.parents[wrist].unwrap();
        let hand = (0..24)
            .find(|&j| layout.joints.parents[j] == Some(wrist))
            .unwrap();
        assert_eq!(limbs[2].chain[..2], [wrist, elbow]);
        assert_eq!(limbs[2].below, vec![hand]);
        assert!(limbs[0].chain.is_empty());

        // A straight arm along +X and a pose whose every site is off by a known amount.
        let mut nodes: Vec<DVec3> = (0..27)
            .map(|j| DVec3::new(j as f64 * 0.01, 1.0, 0.0))
            .collect();
        for (k, &j) in limbs[2].chain.iter().enumerate() {
            nodes[j] = DVec3::new(1.0 - 0.25 * k as f64, 1.2, 1.0);
        }
        nodes[hand] = DVec3::new(1.1, 1.2, 1.0);
        let truth_wrist = nodes[wrist] + DVec3::new(0.0, 0.0, 0.08);
        let root_shift = DVec3::new(0.02, 0.0, 0.0);
        let sites = layout.site_joints();
        let measured: Vec<Option<MeasuredSite>> = sites
            .iter()
            .map(|&j| {
                let target = if j == wrist { truth_wrist } else { nodes[j] } + root_shift;
                Some(MeasuredSite {
                    position: target,
                    information: DMat3::from_diagonal(DVec3::splat(1e12)),
                    clear_share: 1.0,
                })
            })
            .collect();
        let before = nodes.clone();
        SiteFusion::default().fuse(
            &mut nodes,
            24,
            &sites,
            &measured,
            &limbs,
            &mut NetworkError::default(),
            0.0,
            None,
        );
        // Every site lands on its measurement (a 3 cm model prior against a 1 µm measurement).
        for (k, &j) in sites.iter().enumerate() {
            let m = measured[k].unwrap().position;
            assert!(
                (nodes[j] - m).length() < 2e-3,
                "site {k}: {} vs {m}",
                nodes[j]
            );
        }
        // The anchors do not move; the whole body moved with the root; the hand with the wrist.
        assert_eq!(nodes[24..], before[24..]);
        let moved = |j: usize| nodes[j] - before[j] - root_shift;
        assert!((moved(hand) - moved(wrist)).length() < 1e-9);
        // Along the arm the correction falls with the length from the limb's fixed first joint.
        let first = *limbs[2].chain.last().unwrap();
        assert!(moved(first).length() < 1e-9);
        let (w, e) = (moved(wrist).z, moved(elbow).z);
        assert!(
            w > 0.07 && e > 0.3 * w && e < 0.9 * w,
            "wrist {w} elbow {e}"
        );
    }

    #[test]
    fn an_uninformative_measurement_leaves_the_model_and_noisy_ranges_move_a_site_partly() {
        let sites = vec![0, 1];
        let mut nodes = vec![DVec3::ZERO, DVec3::new(1.0, 1.0, 1.0)];
        let none = [None, None];
        SiteFusion::default().fuse(
            &mut nodes,
            2,
            &sites,
            &none,
            &[],
            &mut NetworkError::default(),
            0.0,
            None,
        );
        assert_eq!(nodes[1], DVec3::new(1.0, 1.0, 1.0));
        // A measurement 10 cm away with a 3 cm standard deviation along X only, nothing across.
        let m = MeasuredSite {
            position: DVec3::new(1.1, 1.1, 1.0),
            information: DMat3::from_diagonal(DVec3::new(1.0 / (0.03 * 0.03), 0.0, 0.0)),
            clear_share: 1.0,
        };
        let fusion = SiteFusion {
            network_sigma_m: 0.03,
            adapt_s: None,
            model_sigma: false,
        };
        fusion.fuse(
            &mut nodes,
            2,
            &sites,
            &[None, Some(m)],
            &[],
            &mut NetworkError::default(),
            0.0,
            None,
        );
        assert!((nodes[1].x - 1.05).abs() < 1e-9, "{}", nodes[1]);
        assert_eq!(nodes[1].y, 1.0);
    }

    #[test]
    fn parse_reads_off_and_an_uncertainty_and_rejects_the_rest() {
        assert_eq!(SiteFusion::parse("off").unwrap(), None);
        assert_eq!(
            SiteFusion::parse(" 0.05 ").unwrap(),
            Some(SiteFusion {
                network_sigma_m: 0.05,
                adapt_s: None,
                model_sigma: false,
            })
        );
        assert_eq!(
            SiteFusion::parse("adaptive").unwrap(),
            Some(SiteFusion::default())
        );
        assert_eq!(
            SiteFusion::parse("adaptive+model").unwrap(),
            Some(SiteFusion {
                model_sigma: true,
                ..SiteFusion::default()
            })
        );
        let adaptive = SiteFusion::parse("adaptive").unwrap().unwrap();
        assert!(!adaptive.model_sigma && adaptive.adapt_s.is_some());
        let own = SiteFusion::parse("0.005+model").unwrap().unwrap();
        assert!(own.model_sigma && own.adapt_s.is_none() && own.network_sigma_m == 0.005);
        assert_eq!(
            SiteFusion::parse("adaptive:0.04")
                .unwrap()
                .unwrap()
                .network_sigma_m,
            0.04
        );
        assert!(
            SiteFusion::parse("adaptive:x")
                .unwrap_err()
                .to_string()
                .contains("adaptive")
        );
        for bad in ["0", "-0.1", "nan", "inf", "on", "", "+model", "off+model"] {
            let err = SiteFusion::parse(bad).unwrap_err();
            assert!(err.to_string().contains("site fusion"), "{bad}: {err}");
        }
    }

    /// One frame at frame number `f` (30 fps) of a two-site body whose root is unmeasured: the model puts
    /// site 1 at `model`, measured as `m`. Returns where fusion put site 1.
    fn fuse_site(
        fusion: &SiteFusion,
        error: &mut NetworkError,
        f: usize,
        model: DVec3,
        m: MeasuredSite,
    ) -> DVec3 {
        let mut nodes = vec![DVec3::ZERO, model];
        fusion.fuse(
            &mut nodes,
            2,
            &[0, 1],
            &[None, Some(m)],
            &[],
            error,
            f as f64 / 30.0,
            None,
        );
        nodes[1]
    }

    #[test]
    fn a_model_that_keeps_missing_its_measurements_loses_to_them() {
        // The model puts site 1 20 cm from where firm (5 cm) measurements place it, frame after frame.
        let truth = DVec3::new(1.0, 1.0, 1.0);
        let m = MeasuredSite {
            position: truth,
            information: DMat3::from_diagonal(DVec3::splat(1.0 / (0.05 * 0.05))),
            clear_share: 1.0,
        };
        let run = |fusion: SiteFusion| {
            let mut error = NetworkError::default();
            let mut last = DVec3::ZERO;
            for f in 0..90 {
                last = fuse_site(&fusion, &mut error, f, truth + DVec3::new(0.2, 0.0, 0.0), m);
            }
            let sigma = error.sigmas(fusion.network_sigma_m).get(1).copied();
            ((last - truth).length(), sigma)
        };
        let (fixed, _) = run(SiteFusion {
            adapt_s: None,
            ..SiteFusion::default()
        });
        let (adaptive, sigma) = run(SiteFusion::default());
        // Fixed at 2.5 cm, the model keeps most of its error; adaptive, it learns it is ~20 cm off.
        assert!(fixed > 0.15, "{fixed}");
        // 20 cm × 5² / (5² + 11.5²) ≈ 3.2 cm: the measurement wins.
        assert!(adaptive < 0.04 && adaptive < fixed / 4.0, "{adaptive}");
        let sigma = sigma.expect("the adaptive fusion keeps an estimate");
        assert!((sigma - 0.2 / 3f64.sqrt()).abs() < 0.03, "{sigma}");
    }

    #[test]
    fn a_model_off_along_one_axis_loses_along_it_and_keeps_its_place_along_the_others() {
        // The model puts site 1 20 cm too high, frame after frame, but exactly right across the floor;
        // the measurement is right in height and jitters ±5 cm along x (its information says 5 cm on
        // every axis).
        let truth = DVec3::new(1.0, 1.0, 1.0);
        let fusion = SiteFusion::default();
        let mut error = NetworkError::default();
        let (mut height, mut across, mut jitter) = (0.0, 0.0, 0.0);
        for f in 0..90 {
            let sign = if f % 2 == 0 { 1.0 } else { -1.0 };
            let noise = DVec3::new(0.05 * sign, 0.0, 0.0);
            let m = MeasuredSite {
                position: truth + noise,
                information: DMat3::from_diagonal(DVec3::splat(1.0 / (0.05 * 0.05))),
                clear_share: 1.0,
            };
            let fused = fuse_site(&fusion, &mut error, f, truth + DVec3::new(0.0, 0.2, 0.0), m);
            if f >= 60 {
                let off = fused - truth;
                height += off.y.abs() / 30.0;
                across += DVec3::new(off.x, 0.0, off.z).length() / 30.0;
                jitter += noise.length() / 30.0;
            }
        }
        // In height the model's 20 cm lose to the measurement; across the floor, where it agrees with
        // the measurement's mean, it keeps most of its place (one isotropic σ of ~11 cm would have let
        // the jitter through at 84 %).
        assert!(height < 0.03, "height {height} m");
        assert!(
            across < 0.3 * jitter,
            "across {across} m of jitter {jitter} m"
        );
        let cov = error.covariances(&[0.025, 0.025])[1];
        assert!(cov.y_axis.y > 20.0 * cov.x_axis.x, "{cov:?}");
    }

    #[test]
    fn a_disagreement_over_weak_links_is_counted_as_the_models_own() {
        // The model sits 10 cm from a measurement that claims 10 cm of uncertainty per axis. Over clear
        // links that claim explains the disagreement and the model keeps its place; over weak links
        // (clear share 0) the tracker's claim is its down-weighting, not an error the model could not
        // share, so the model loses half its offset.
        let truth = DVec3::new(1.0, 1.0, 1.0);
        let run = |clear_share: f64| {
            let m = MeasuredSite {
                position: truth,
                information: DMat3::from_diagonal(DVec3::splat(1.0 / 0.01)),
                clear_share,
            };
            let mut error = NetworkError::default();
            let mut last = DVec3::ZERO;
            for f in 0..90 {
                let model = truth + DVec3::new(0.1, 0.0, 0.0);
                last = fuse_site(&SiteFusion::default(), &mut error, f, model, m);
            }
            (last - truth).length()
        };
        let (clear, weak) = (run(1.0), run(0.0));
        assert!(clear > 0.09, "clear links: {clear} m from the measurement");
        assert!((weak - 0.05).abs() < 0.01, "weak links: {weak} m");
    }
}
