//! Pairwise-distance (PWD) frames: what every solver consumes.
//!
//! A [`PwdFrame`] holds the distances between a subject's sensor sites and the anchors at one instant,
//! with a mask that marks which entries were measured (or, for anchor–anchor pairs, known from the rig).
//! Missing data is a mask bit, never a silent zero or NaN.

use crate::skeleton::Anchors;
use glam::DVec3;

/// The longest range any UWB radio reports, metres; a longer one is corrupt.
pub const MAX_RANGE_M: f64 = 300.0;

/// Whether a distance could have come from a radio: finite, not negative, at most [`MAX_RANGE_M`].
pub fn plausible_range(d: f64) -> bool {
    d.is_finite() && (0.0..=MAX_RANGE_M).contains(&d)
}

/// One synchronous PWD matrix over `sites + anchors` nodes (sites first, then the anchors: the reference
/// `o, x, z`, then any others).
#[derive(Clone, Debug, PartialEq)]
pub struct PwdFrame {
    /// Time of the frame, seconds.
    pub t: f64,
    /// Number of body sites (the first `sites` nodes).
    pub sites: usize,
    /// Number of anchors (the last nodes; the first three of them are the reference anchors).
    pub anchors: usize,
    /// Row-major symmetric `n × n` distances in metres, zero diagonal; masked entries hold 0.
    pub distances: Vec<f64>,
    /// Row-major `n × n`; `true` where the distance is valid.
    pub mask: Vec<bool>,
    /// Row-major `n × n` link quality in [0, 1] as the radios reported it (a low value: the first path
    /// was weak, the range likely non-line-of-sight); empty when no sample carried one, which reads as 1
    /// everywhere ([`PwdFrame::quality`]).
    pub quality: Vec<f32>,
}

impl PwdFrame {
    /// An empty frame (everything masked except the diagonal and the anchor–anchor pairs, which the anchor
    /// geometry fixes).
    pub fn new(t: f64, sites: usize, anchors: &Anchors) -> Self {
        let n = sites + anchors.len();
        let mut f = Self {
            t,
            sites,
            anchors: anchors.len(),
            distances: vec![0.0; n * n],
            mask: vec![false; n * n],
            quality: Vec::new(),
        };
        for i in 0..n {
            f.mask[i * n + i] = true;
        }
        for a in 0..anchors.len() {
            for b in 0..anchors.len() {
                if a != b {
                    f.set(
                        sites + a,
                        sites + b,
                        (anchors.positions[a] - anchors.positions[b]).length(),
                    );
                }
            }
        }
        f
    }

    /// The exact frame for known node positions (sites then anchors).
    pub fn from_positions(t: f64, sites: &[DVec3], anchors: &Anchors) -> Self {
        let mut f = Self::new(t, sites.len(), anchors);
        let all: Vec<DVec3> = sites
            .iter()
            .copied()
            .chain(anchors.positions.iter().copied())
            .collect();
        for i in 0..all.len() {
            for j in i + 1..all.len() {
                f.set(i, j, (all[i] - all[j]).length());
            }
        }
        f
    }

    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.sites + self.anchors
    }

    /// The frame over the sites and the three reference anchors only (what WiP's input holds); the frame
    /// itself when it has no other anchors.
    pub fn reference_frame(&self) -> std::borrow::Cow<'_, PwdFrame> {
        if self.anchors <= 3 {
            return std::borrow::Cow::Borrowed(self);
        }
        let (n, m) = (self.nodes(), self.sites + 3);
        let mut f = PwdFrame {
            t: self.t,
            sites: self.sites,
            anchors: 3,
            distances: vec![0.0; m * m],
            mask: vec![false; m * m],
            quality: if self.quality.is_empty() {
                Vec::new()
            } else {
                vec![1.0; m * m]
            },
        };
        for i in 0..m {
            for j in 0..m {
                f.distances[i * m + j] = self.distances[i * n + j];
                f.mask[i * m + j] = self.mask[i * n + j];
                if !self.quality.is_empty() {
                    f.quality[i * m + j] = self.quality[i * n + j];
                }
            }
        }
        std::borrow::Cow::Owned(f)
    }

    /// Sets a valid distance on both triangles.
    pub fn set(&mut self, i: usize, j: usize, d: f64) {
        let n = self.nodes();
        self.distances[i * n + j] = d;
        self.distances[j * n + i] = d;
        self.mask[i * n + j] = true;
        self.mask[j * n + i] = true;
    }

    /// Sets a pair's link quality (clamped to [0, 1]) on both triangles.
    pub fn set_quality(&mut self, i: usize, j: usize, quality: f32) {
        let n = self.nodes();
        if self.quality.is_empty() {
            if quality >= 1.0 {
                return; // still "1 everywhere"
            }
            self.quality = vec![1.0; n * n];
        }
        let q = if quality.is_nan() {
            1.0
        } else {
            quality.clamp(0.0, 1.0)
        };
        self.quality[i * n + j] = q;
        self.quality[j * n + i] = q;
    }

    /// A pair's link quality (1 where none was reported).
    pub fn quality(&self, i: usize, j: usize) -> f32 {
        self.quality
            .get(i * self.nodes() + j)
            .copied()
            .unwrap_or(1.0)
    }

    /// Masks an entry on both triangles.
    pub fn clear(&mut self, i: usize, j: usize) {
        let n = self.nodes();
        self.distances[i * n + j] = 0.0;
        self.distances[j * n + i] = 0.0;
        self.mask[i * n + j] = false;
        self.mask[j * n + i] = false;
    }

    /// The distance between nodes `i` and `j`, if valid.
    pub fn get(&self, i: usize, j: usize) -> Option<f64> {
        let n = self.nodes();
        self.mask[i * n + j].then(|| self.distances[i * n + j])
    }

    /// Number of valid measured pairs (upper triangle, anchor–anchor pairs excluded).
    pub fn measured_pairs(&self) -> usize {
        let n = self.nodes();
        (0..self.sites)
            .map(|i| (i + 1..n).filter(|&j| self.mask[i * n + j]).count())
            .sum()
    }
}

/// Node names of a frame: the layout's sites, then the anchors.
pub fn node_names(sites: &[String], anchors: &Anchors) -> Vec<String> {
    sites
        .iter()
        .cloned()
        .chain(anchors.names.iter().cloned())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_quality_reads_one_until_set_and_follows_the_reference_frame() {
        let anchors = Anchors::square(3.0)
            .with_extra("wall", DVec3::new(3.0, 2.0, 3.0))
            .unwrap();
        let mut f = PwdFrame::new(0.0, 2, &anchors);
        assert!(f.quality.is_empty());
        f.set_quality(0, 1, 1.0);
        assert!(f.quality.is_empty(), "a clear link allocates nothing");
        f.set_quality(0, 2, 0.3);
        f.set_quality(1, 5, f32::NAN);
        assert_eq!((f.quality(0, 2), f.quality(2, 0)), (0.3, 0.3));
        assert_eq!((f.quality(0, 1), f.quality(1, 5)), (1.0, 1.0));
        let r = f.reference_frame();
        assert_eq!(r.quality(0, 2), 0.3);
        assert_eq!(r.quality.len(), 25);
    }

    #[test]
    fn frames_from_positions_are_symmetric_and_fully_valid() {
        let a = Anchors::square(2.0);
        let f = PwdFrame::from_positions(
            0.5,
            &[DVec3::new(1.0, 1.0, 1.0), DVec3::new(1.0, 0.0, 1.0)],
            &a,
        );
        assert_eq!(f.nodes(), 5);
        assert_eq!(f.get(0, 1), Some(1.0));
        assert_eq!(f.get(2, 3), Some(2.0));
        assert!((f.get(3, 4).unwrap() - 8f64.sqrt()).abs() < 1e-12);
        assert_eq!(f.measured_pairs(), 1 + 2 * 3);
        let mut g = f.clone();
        g.clear(1, 0);
        assert_eq!(g.get(0, 1), None);
        assert_eq!(g.measured_pairs(), 6);
    }

    #[test]
    fn the_reference_frame_drops_the_other_anchors_and_keeps_the_rest() {
        let a = Anchors::square(2.0)
            .with_extra("anchor_up", DVec3::new(1.0, 2.5, 1.0))
            .unwrap();
        let sites = [DVec3::new(1.0, 1.0, 1.0), DVec3::new(0.5, 0.0, 1.5)];
        let mut f = PwdFrame::from_positions(0.5, &sites, &a);
        assert_eq!((f.nodes(), f.anchors), (6, 4));
        // Site 1 to the lifted anchor: (0.5, 2.5, 0.5) away.
        assert!((f.get(1, 5).unwrap() - 6.75f64.sqrt()).abs() < 1e-12);
        assert_eq!(f.measured_pairs(), 1 + 2 * 4);
        f.clear(0, 2);
        let r = f.reference_frame();
        assert_eq!((r.nodes(), r.anchors, r.t), (5, 3, 0.5));
        assert_eq!(r.get(0, 2), None, "a masked entry stays masked");
        assert_eq!(r.get(1, 4), f.get(1, 4));
        assert_eq!(r.get(3, 4), Some(8f64.sqrt()));
        assert_eq!(r.measured_pairs(), 1 + 2 * 3 - 1);
        let plain = PwdFrame::from_positions(0.0, &sites, &Anchors::square(2.0));
        assert!(matches!(
            plain.reference_frame(),
            std::borrow::Cow::Borrowed(_)
        ));
    }
}
