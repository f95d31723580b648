//! Least-squares multilateration: where one frame's ranges put the sensor sites.
//!
//! Each site with all three anchor ranges is trilaterated ([`super::trilateration`]), then a few damped
//! Gauss-Newton steps move every site towards the positions that best fit *all* its ranges — to the anchors
//! and, weighted less, to the other sites. Trilateration alone ignores the sites' own ranges and places a
//! site near the floor badly (the anchors lie on it); the steps fix both.
//!
//! Two consumers: the WiP models' *measured prior* (contract versions 2 and 3 take it as the graph inputs
//! `meas_pos` / `meas_avail`, computed here once per frame instead of inside the graph for the whole window
//! at every step), and measured-site fusion ([`super::site_fusion::measure_sites`]). The arithmetic is
//! `training/wip_train/model.py`'s `measured_prior` step for step, in normalised units (head–pelvis
//! distance 1), where the damping constants are defined.

use crate::skeleton::Anchors;
use glam::{DMat3, DVec3};

/// The multilateration's settings: a WiP model's `measured_prior` metadata, or the fusion's fixed ones.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Multilateration {
    /// Gauss-Newton steps after trilateration (0: trilateration only).
    pub steps: usize,
    /// Weight of a site–site range against a site–anchor range (site–site ranges pass near or through the
    /// body, so they are noisier in practice).
    pub site_weight: f64,
    /// Constant damping added to each site's 3 × 3 normal matrix.
    pub damping: f64,
    /// Levenberg damping: this share of a third of the site's summed range weights, on top of `damping`;
    /// without it a site left with a few nearly collinear ranges by dropped pairs can be thrown metres away.
    pub levenberg: f64,
    /// Trilateration's lowest height above the floor (noise can make the height's square negative).
    pub min_height: f64,
    /// Weight of the root site (site 0) in the base point where unranged sites start.
    pub root_weight: f64,
    /// Whether a site lacking an anchor range is placed from the ranges it has (from the base point). When
    /// not, it stays at the base point, unplaced, and its ranges to the other sites are not used.
    pub partial_sites: bool,
}

impl Default for Multilateration {
    /// The shipped WiP-H prior's settings, which site fusion also uses: 4 steps, site–site weight 0.5,
    /// damping 0.01 + 0.1 × a third of the summed weights, heights from 0.001, root weight 100, unranged
    /// sites not placed.
    fn default() -> Self {
        Self {
            steps: 4,
            site_weight: 0.5,
            damping: 1e-2,
            levenberg: 0.1,
            min_height: 1e-3,
            root_weight: 100.0,
            partial_sites: false,
        }
    }
}

impl Multilateration {
    /// Checks that every setting is finite and not negative, and the steps at most 100.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        let values = [
            ("site_weight", self.site_weight),
            ("damping", self.damping),
            ("levenberg", self.levenberg),
            ("min_height", self.min_height),
            ("root_weight", self.root_weight),
        ];
        if let Some((name, v)) = values.iter().find(|(_, v)| !(v.is_finite() && *v >= 0.0)) {
            return Err(format!("`{name}` = {v} must be finite and not negative").into());
        }
        if self.steps > 100 {
            return Err(format!("`refine_steps` = {} is above 100", self.steps).into());
        }
        Ok(())
    }

    /// Whether these settings place every ranged site exactly as `other` does, for a frame where some
    /// site lacks an anchor range (`any_unranged`) or none does. Conservative: with an unranged site, both
    /// must leave it unplaced (where it is placed, where it starts moves the others).
    pub fn places_ranged_sites_like(&self, other: &Self, any_unranged: bool) -> bool {
        let core = |m: &Self| (m.steps, m.site_weight, m.damping, m.levenberg, m.min_height);
        core(self) == core(other) && (!any_unranged || !(self.partial_sites || other.partial_sites))
    }
}

/// One frame's sites as its ranges place them, in normalised units.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    /// Every site's position in the anchors' frame (an unplaced site sits at the base point).
    pub sites: Vec<DVec3>,
    /// Whether each site has all three anchor ranges.
    pub ranged: Vec<bool>,
    /// Whether each site was placed from its ranges (ranged, or any site under `partial_sites`).
    pub placed: Vec<bool>,
    /// The anchors, `o`, `x`, `z`, then the others.
    pub anchors: Vec<DVec3>,
    /// The ranges each site used: (other measured node, range, weight), anchors numbered after the sites.
    pub pairs: Vec<Vec<(usize, f64, f64)>>,
}

impl Placement {
    /// Position of measured node `j` (a site, or an anchor after the sites).
    pub fn node(&self, j: usize) -> DVec3 {
        let n = self.sites.len();
        if j < n {
            self.sites[j]
        } else {
            self.anchors[j - n]
        }
    }
}

/// Places the `sites` sites of one measurement. `d` is the M × M distance matrix in normalised units
/// (sites first, then the anchors `o`, `x`, `z` and any others; M = `sites` + anchors), `ok` says which
/// entries are valid, and `anchors` are the anchors in their own frame, in the same units. Sites start from
/// the reference anchors' trilateration; the refinement ranges against every anchor.
pub fn place_sites(
    d: &[f64],
    ok: &[bool],
    sites: usize,
    anchors: &Anchors,
    settings: &Multilateration,
) -> Placement {
    let m = sites + anchors.len();
    let range = |i: usize, j: usize| ok[i * m + j].then(|| d[i * m + j]);
    let trilaterated: Vec<Option<DVec3>> = (0..sites)
        .map(|i| {
            let [o, x, z] = [range(i, sites)?, range(i, sites + 1)?, range(i, sites + 2)?];
            let mut p = super::trilateration::trilaterate(anchors, o, x, z)?;
            p.y = p.y.max(settings.min_height);
            Some(p)
        })
        .collect();
    let ranged: Vec<bool> = trilaterated.iter().map(Option::is_some).collect();
    // The base point: the ranged sites' weighted mean, where the unranged ones start.
    let (mut sum, mut weight) = (DVec3::ZERO, 0.0);
    for (i, p) in trilaterated.iter().enumerate() {
        if let Some(p) = p {
            let w = if i == 0 { settings.root_weight } else { 1.0 };
            sum += *p * w;
            weight += w;
        }
    }
    let base = sum / (weight + 1e-6);
    let mut pos: Vec<DVec3> = trilaterated.iter().map(|p| p.unwrap_or(base)).collect();
    let placed: Vec<bool> = if settings.partial_sites && settings.steps > 0 {
        vec![true; sites]
    } else {
        ranged.clone()
    };
    let pairs: Vec<Vec<(usize, f64, f64)>> = (0..sites)
        .map(|i| {
            if !settings.partial_sites && !ranged[i] {
                return Vec::new();
            }
            (0..m)
                .filter(|&j| j != i && (j >= sites || settings.partial_sites || ranged[j]))
                .filter_map(|j| {
                    let w = if j < sites { settings.site_weight } else { 1.0 };
                    range(i, j).map(|r| (j, r, w))
                })
                .collect()
        })
        .collect();
    let anchors = anchors.positions.clone();
    let node = |pos: &[DVec3], j: usize| {
        if j < sites {
            pos[j]
        } else {
            anchors[j - sites]
        }
    };
    for _ in 0..settings.steps {
        // Block Jacobi: every site moves against the others' previous positions.
        let previous = pos.clone();
        for i in 0..sites {
            let p = previous[i];
            let (mut grad, mut normal, mut weights) = (DVec3::ZERO, DMat3::ZERO, 0.0);
            for &(j, r, w) in &pairs[i] {
                let diff = p - node(&previous, j);
                let dist = (diff.length_squared() + 1e-9).sqrt();
                let u = diff / dist;
                grad += u * (w * (dist - r));
                normal += outer(u, u) * w;
                weights += w;
            }
            let reg = settings.damping + settings.levenberg / 3.0 * weights;
            normal += DMat3::from_diagonal(DVec3::splat(reg));
            let mut q = p - normal.inverse() * grad;
            q.y = q.y.max(0.0); // tags are worn above the floor
            if q.is_finite() {
                pos[i] = q;
            }
        }
    }
    Placement {
        sites: pos,
        ranged,
        placed,
        anchors,
        pairs,
    }
}

/// Per-frame multilateration as a [`Solver`] of the sensor sites: each frame's fully ranged sites placed by
/// [`place_sites`] in metres, with nothing carried from frame to frame. The geometric reference the site
/// tracker ([`super::site_tracker`]) is measured against; a site without all three anchor ranges keeps its
/// previous place, and is invalid until it has one.
#[derive(Clone, Debug)]
pub struct MultilaterationSolver {
    layout: crate::skeleton::SensorLayout,
    anchors: Anchors,
    settings: Multilateration,
    previous: std::collections::HashMap<super::SubjectId, Vec<Option<DVec3>>>,
}

impl MultilaterationSolver {
    /// A solver for subjects wearing `layout` in the frame of `anchors`, with `steps` Gauss-Newton steps
    /// after trilateration (the other settings are [`Multilateration::default`]'s).
    pub fn new(layout: crate::skeleton::SensorLayout, anchors: Anchors, steps: usize) -> Self {
        Self {
            layout,
            anchors,
            settings: Multilateration {
                steps,
                ..Multilateration::default()
            },
            previous: Default::default(),
        }
    }
}

impl super::Solver for MultilaterationSolver {
    fn name(&self) -> String {
        "multilateration".into()
    }

    fn reconstructs(&self) -> super::Reconstructs {
        super::Reconstructs::SitesOnly
    }

    fn reset(&mut self, subject: super::SubjectId) {
        self.previous.remove(&subject);
    }

    fn step(
        &mut self,
        subject: super::SubjectId,
        frame: &crate::pwd::PwdFrame,
    ) -> Result<super::Pose, super::SolveError> {
        let ns = self.layout.sites.len();
        super::SolveError::check_sites(ns, frame)?;
        let ok: Vec<bool> = frame
            .mask
            .iter()
            .zip(&frame.distances)
            .map(|(&m, &d)| m && crate::pwd::plausible_range(d))
            .collect();
        let placed = place_sites(&frame.distances, &ok, ns, &self.anchors, &self.settings);
        let previous = self
            .previous
            .entry(subject)
            .or_insert_with(|| vec![None; ns]);
        for ((slot, &ok), &p) in previous.iter_mut().zip(&placed.placed).zip(&placed.sites) {
            if ok && p.is_finite() {
                *slot = Some(p);
            }
        }
        let fresh = placed.placed.iter().filter(|&&p| p).count();
        let confidence = fresh as f32 / ns as f32;
        super::Pose::of_sites(frame.t, &self.layout, previous, confidence, true).ok_or(
            super::SolveError::NotEnoughData {
                subject,
                measured: frame.measured_pairs(),
                t: frame.t,
            },
        )
    }
}

/// The outer product a·bᵀ.
pub(crate) fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// Test scenes shared by the multilateration and site-fusion tests.
#[cfg(test)]
pub(crate) mod test_util {
    use crate::pwd::PwdFrame;
    use crate::skeleton::Anchors;
    use glam::DVec3;

    /// Six `feet`-layout sites of a standing body inside the 3 m anchor square, metres: pelvis, head,
    /// wrists, feet (the feet 5 cm above the floor, where trilateration's height is worst).
    pub fn body_sites() -> Vec<DVec3> {
        vec![
            DVec3::new(1.5, 0.95, 1.4),
            DVec3::new(1.5, 1.6, 1.45),
            DVec3::new(1.2, 0.9, 1.3),
            DVec3::new(1.8, 1.0, 1.5),
            DVec3::new(1.4, 0.05, 1.35),
            DVec3::new(1.6, 0.05, 1.5),
        ]
    }

    /// The exact M × M distances among `sites` and `anchors`, all valid.
    pub fn exact_ranges(sites: &[DVec3], anchors: &Anchors) -> (Vec<f64>, Vec<bool>) {
        let f = PwdFrame::from_positions(0.0, sites, anchors);
        (f.distances, f.mask)
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::{body_sites, exact_ranges};
    use super::*;

    #[test]
    fn exact_ranges_place_every_site_and_noise_is_reduced_by_the_steps() {
        let anchors = Anchors::square(3.0);
        let sites = body_sites();
        let (d, ok) = exact_ranges(&sites, &anchors);
        let p = place_sites(&d, &ok, 6, &anchors, &Multilateration::default());
        for (got, want) in p.sites.iter().zip(&sites) {
            assert!((*got - *want).length() < 1e-3, "{got:?} vs {want:?}");
        }
        assert!(p.ranged.iter().all(|&r| r) && p.placed.iter().all(|&r| r));
        // A feet-high site: noisy ranges put trilateration's height far off; the steps bring it back.
        let mut noisy = d.clone();
        let m = 9;
        for (k, v) in noisy.iter_mut().enumerate() {
            let (i, j) = (k / m, k % m);
            if i != j && !(i >= 6 && j >= 6) {
                *v += 0.03 * (((i * 7 + j * 13) % 5) as f64 - 2.0);
            }
        }
        // Keep the matrix symmetric.
        for i in 0..m {
            for j in 0..i {
                noisy[i * m + j] = noisy[j * m + i];
            }
        }
        let tri = place_sites(
            &noisy,
            &ok,
            6,
            &anchors,
            &Multilateration {
                steps: 0,
                ..Multilateration::default()
            },
        );
        let ls = place_sites(&noisy, &ok, 6, &anchors, &Multilateration::default());
        let err = |p: &Placement| -> f64 {
            p.sites
                .iter()
                .zip(&sites)
                .map(|(a, b)| (*a - *b).length())
                .sum::<f64>()
        };
        assert!(err(&ls) < err(&tri), "{} vs {}", err(&ls), err(&tri));
    }

    #[test]
    fn an_unranged_site_starts_at_the_base_point_and_only_partial_sites_place_it() {
        let anchors = Anchors::square(3.0);
        let sites = body_sites();
        let (d, mut ok) = exact_ranges(&sites, &anchors);
        let m = 9;
        // Site 3 loses its range to anchor x.
        ok[3 * m + 7] = false;
        ok[7 * m + 3] = false;
        let strict = place_sites(&d, &ok, 6, &anchors, &Multilateration::default());
        assert!(!strict.ranged[3] && !strict.placed[3] && strict.pairs[3].is_empty());
        assert!(strict.pairs[0].iter().all(|&(j, _, _)| j != 3));
        // The base point is dominated by the root (weight 100 against 1 for each other ranged site).
        assert!(
            (strict.sites[3] - sites[0]).length() < 0.05,
            "{:?}",
            strict.sites[3]
        );
        let partial = Multilateration {
            partial_sites: true,
            ..Multilateration::default()
        };
        let loose = place_sites(&d, &ok, 6, &anchors, &partial);
        assert!(!loose.ranged[3] && loose.placed[3]);
        assert!(
            (loose.sites[3] - sites[3]).length() < (strict.sites[3] - sites[3]).length(),
            "{:?}",
            loose.sites[3]
        );
        assert!(partial.validate().is_ok());
        assert!(
            Multilateration {
                damping: f64::NAN,
                ..partial
            }
            .validate()
            .unwrap_err()
            .to_string()
            .contains("damping")
        );
    }

    #[test]
    fn placements_are_shared_only_where_they_agree() {
        let fusion = Multilateration::default();
        let si = Multilateration {
            partial_sites: true,
            root_weight: 1.0,
            ..fusion
        };
        // With every site ranged the partial-site rule and the root weight change nothing.
        assert!(si.places_ranged_sites_like(&fusion, false));
        assert!(!si.places_ranged_sites_like(&fusion, true));
        assert!(fusion.places_ranged_sites_like(&fusion, true));
        let trilateration_only = Multilateration { steps: 0, ..fusion };
        assert!(!trilateration_only.places_ranged_sites_like(&fusion, false));
    }
}
