//! Frame assembly: asynchronous range samples → synchronous [`PwdFrame`]s at a fixed rate
//! ([`FrameClock`], 30 Hz by default).
//!
//! Each pair keeps its latest sample. A frame at time `t` takes, for every pair, the latest sample with a
//! time stamp in `(t − timeout, t]`; older or missing pairs are masked. Samples that cannot be right
//! (unknown node, NaN, infinite or negative distance, longer than the pair can span: [`RangeBounds`]) are
//! rejected and counted, never stored; so are samples beyond a pair's rate limit
//! ([`RangeBounds::max_link_rate_hz`]), so that a flood on one link cannot drown the real samples of it.

use crate::pwd::PwdFrame;
use crate::sim::RangeSample;
use crate::skeleton::Anchors;

/// Why a sample was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// A node index outside the subject's node table, or a node ranged against itself.
    #[error("sample at t={t}: pair ({a}, {b}) is not a valid pair of the {nodes} nodes")]
    BadPair {
        /// Time stamp of the sample.
        t: f64,
        /// First node.
        a: u16,
        /// Second node.
        b: u16,
        /// Number of nodes.
        nodes: usize,
    },
    /// A distance longer than any this pair can have ([`RangeBounds`]): a corrupt or forged range.
    #[error(
        "sample at t={t} for pair ({a}, {b}): {d} m is longer than the {bound} m this pair can span"
    )]
    Implausible {
        /// Time stamp of the sample.
        t: f64,
        /// First node.
        a: u16,
        /// Second node.
        b: u16,
        /// The distance.
        d: f64,
        /// The pair's bound, metres.
        bound: f64,
    },
    /// More samples for this pair than its rate limit lets through ([`RangeBounds::max_link_rate_hz`]).
    #[error(
        "sample at t={t} for pair ({a}, {b}): over the pair's limit of {limit_hz} samples per second"
    )]
    RateLimited {
        /// Time stamp of the sample.
        t: f64,
        /// First node.
        a: u16,
        /// Second node.
        b: u16,
        /// The pair's limit, samples per second.
        limit_hz: f64,
    },
    /// A distance that is NaN, infinite or negative, or a non-finite time stamp.
    #[error("sample at t={t} for pair ({a}, {b}): invalid distance {d}")]
    BadValue {
        /// Time stamp of the sample.
        t: f64,
        /// First node.
        a: u16,
        /// Second node.
        b: u16,
        /// The distance.
        d: f64,
    },
}

/// The longest ranges a subject's samples can carry; longer ones are rejected and counted before they
/// reach a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeBounds {
    /// Between two sites of one body, metres (the body's span: 5 m by default, beyond any person or dog).
    pub max_body_m: f64,
    /// Between a site and an anchor, metres (the space's span; [`crate::pwd::MAX_RANGE_M`] by default).
    pub max_range_m: f64,
    /// The most samples per second one pair may deliver, on the samples' own time stamps, with bursts
    /// of up to [`LINK_BURST`] samples (1,000 Hz by default: ten times the fastest UWB ranging rate).
    pub max_link_rate_hz: f64,
}

/// How many samples a pair may deliver at once before its rate limit applies.
pub const LINK_BURST: f64 = 32.0;

impl Default for RangeBounds {
    fn default() -> Self {
        Self {
            max_body_m: 5.0,
            max_range_m: crate::pwd::MAX_RANGE_M,
            max_link_rate_hz: 1000.0,
        }
    }
}

/// Builds fixed-rate PWD frames from samples.
#[derive(Clone, Debug)]
pub struct FrameAssembler {
    sites: usize,
    anchors: Anchors,
    bounds: RangeBounds,
    timeout: f64,
    latest: Vec<Option<(f64, f64, f32)>>,
    received: Vec<u64>,
    // Exponential moving average of each pair's sample interval, seconds.
    interval: Vec<Option<f64>>,
    // Each pair's rate-limit bucket: samples it may still deliver, and the time stamp it was filled at.
    bucket: Vec<(f64, f64)>,
    rejected: u64,
    rate_limited: u64,
}

/// Rate and age of one pair at a given time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairStats {
    /// First node.
    pub a: usize,
    /// Second node.
    pub b: usize,
    /// Samples received so far.
    pub received: u64,
    /// Recent sample rate, Hz (`None` before two samples).
    pub rate_hz: Option<f64>,
    /// Age of the latest sample, seconds (`None` before the first).
    pub age_s: Option<f64>,
}

impl FrameAssembler {
    /// An assembler for `sites` body sites plus the anchors; pairs older than `timeout` seconds are masked.
    pub fn new(sites: usize, anchors: Anchors, timeout: f64) -> Self {
        let n = sites + anchors.len();
        Self {
            sites,
            anchors,
            bounds: RangeBounds::default(),
            timeout,
            latest: vec![None; n * n],
            received: vec![0; n * n],
            interval: vec![None; n * n],
            bucket: vec![(LINK_BURST, f64::NEG_INFINITY); n * n],
            rejected: 0,
            rate_limited: 0,
        }
    }

    /// The same assembler with other range bounds (a capture setup's, [`crate::device::setup::CaptureSetup::bounds`]).
    pub fn with_bounds(mut self, bounds: RangeBounds) -> Self {
        self.bounds = bounds;
        self
    }

    /// Takes one sample (keeps it if it is newer than what the pair has).
    pub fn push(&mut self, s: &RangeSample) -> Result<(), SampleError> {
        let n = self.sites + self.anchors.len();
        let (a, b) = (s.node_a as usize, s.node_b as usize);
        if a >= n || b >= n || a == b {
            self.rejected += 1;
            return Err(SampleError::BadPair {
                t: s.t,
                a: s.node_a,
                b: s.node_b,
                nodes: n,
            });
        }
        if !s.distance_m.is_finite() || s.distance_m < 0.0 || !s.t.is_finite() {
            self.rejected += 1;
            return Err(SampleError::BadValue {
                t: s.t,
                a: s.node_a,
                b: s.node_b,
                d: s.distance_m,
            });
        }
        let bound = if a < self.sites && b < self.sites {
            self.bounds.max_body_m
        } else {
            self.bounds.max_range_m
        };
        if s.distance_m > bound {
            self.rejected += 1;
            return Err(SampleError::Implausible {
                t: s.t,
                a: s.node_a,
                b: s.node_b,
                d: s.distance_m,
                bound,
            });
        }
        let k = a.min(b) * n + a.max(b);
        let (tokens, filled) = &mut self.bucket[k];
        if s.t > *filled {
            let refill = if filled.is_finite() {
                (s.t - *filled) * self.bounds.max_link_rate_hz
            } else {
                LINK_BURST
            };
            *tokens = (*tokens + refill).min(LINK_BURST);
            *filled = s.t;
        }
        if *tokens < 1.0 {
            self.rejected += 1;
            self.rate_limited += 1;
            return Err(SampleError::RateLimited {
                t: s.t,
                a: s.node_a,
                b: s.node_b,
                limit_hz: self.bounds.max_link_rate_hz,
            });
        }
        *tokens -= 1.0;
        self.received[k] += 1;
        if let Some((last, _, _)) = self.latest[k]
            && s.t > last
        {
            let dt = s.t - last;
            self.interval[k] = Some(self.interval[k].map_or(dt, |e| 0.9 * e + 0.1 * dt));
        }
        if self.latest[k].is_none_or(|(t, _, _)| s.t >= t) {
            self.latest[k] = Some((s.t, s.distance_m, s.quality));
        }
        Ok(())
    }

    /// The frame at time `t`.
    pub fn frame_at(&self, t: f64) -> PwdFrame {
        let n = self.sites + self.anchors.len();
        let mut f = PwdFrame::new(t, self.sites, &self.anchors);
        for i in 0..self.sites {
            for j in i + 1..n {
                if let Some((ts, d, q)) = self.latest[i * n + j]
                    && ts <= t
                    && t - ts < self.timeout
                {
                    f.set(i, j, d);
                    f.set_quality(i, j, q);
                }
            }
        }
        f
    }

    /// Rate and age of every measured pair (site–site and site–anchor) at time `now`.
    pub fn pair_stats(&self, now: f64) -> Vec<PairStats> {
        let n = self.sites + self.anchors.len();
        let mut v = Vec::new();
        for a in 0..self.sites {
            for b in a + 1..n {
                let k = a * n + b;
                v.push(PairStats {
                    a,
                    b,
                    received: self.received[k],
                    rate_hz: self.interval[k].filter(|i| *i > 0.0).map(|i| 1.0 / i),
                    age_s: self.latest[k].map(|(t, _, _)| (now - t).max(0.0)),
                });
            }
        }
        v
    }

    /// Samples rejected so far, for any reason (rate-limited ones included).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Samples rejected so far because their pair was over its rate limit.
    pub fn rate_limited(&self) -> u64 {
        self.rate_limited
    }

    /// Samples accepted so far for pair `(i, j)`.
    pub fn received(&self, i: usize, j: usize) -> u64 {
        let n = self.sites + self.anchors.len();
        self.received[i.min(j) * n + i.max(j)]
    }
}

/// The fixed frame rate of assembly: which frame times are due by a given time.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameClock {
    rate_hz: f64,
    start: Option<f64>,
    next: u64,
}

impl Default for FrameClock {
    /// 30 Hz, the rate the models are trained at.
    fn default() -> Self {
        Self::new(30.0)
    }
}

impl FrameClock {
    /// A clock at `rate_hz` (clamped to at least 1 Hz); the first call to [`FrameClock::due`] sets frame 0.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz: if rate_hz.is_finite() {
                rate_hz.max(1.0)
            } else {
                30.0
            },
            start: None,
            next: 0,
        }
    }

    /// The frame rate.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Frame times that have come due by `now` and were not returned before (oldest first). A caller that
    /// falls far behind gets at most `max_frames` of the newest; the skipped ones are counted in the return.
    pub fn due(&mut self, now: f64, max_frames: usize) -> (Vec<f64>, u64) {
        let start = *self.start.get_or_insert(now);
        let last = ((now - start) * self.rate_hz + 1e-9).floor();
        if last < self.next as f64 {
            return (vec![], 0);
        }
        let last = last as u64;
        let count = last - self.next + 1;
        let skipped = count.saturating_sub(max_frames as u64);
        let first = self.next + skipped;
        self.next = last + 1;
        (
            (first..=last)
                .map(|k| start + k as f64 / self.rate_hz)
                .collect(),
            skipped,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: f64, a: u16, b: u16, d: f64) -> RangeSample {
        RangeSample {
            t,
            node_a: a,
            node_b: b,
            distance_m: d,
            quality: 1.0,
        }
    }

    #[test]
    fn each_pair_keeps_the_quality_of_its_latest_sample() {
        let mut fa = FrameAssembler::new(2, Anchors::square(3.0), 0.2);
        fa.push(&RangeSample {
            quality: 0.4,
            ..s(0.0, 0, 2, 1.0)
        })
        .unwrap();
        fa.push(&s(0.01, 0, 3, 1.0)).unwrap();
        let f = fa.frame_at(0.05);
        assert_eq!((f.quality(0, 2), f.quality(0, 3)), (0.4, 1.0));
        fa.push(&s(0.06, 0, 2, 1.1)).unwrap();
        assert_eq!(fa.frame_at(0.07).quality(0, 2), 1.0, "the newer sample's");
    }

    #[test]
    fn a_flooded_link_is_rate_limited_and_the_others_are_not() {
        let mut fa = FrameAssembler::new(2, Anchors::square(3.0), 0.1);
        // 10,000 samples in 1 s on pair (0, 1): the burst, then 1,000 per second.
        let mut ok = 0;
        for k in 0..10_000 {
            ok += u64::from(fa.push(&s(k as f64 * 1e-4, 0, 1, 0.5)).is_ok());
        }
        assert!((1000..=1000 + LINK_BURST as u64 + 1).contains(&ok), "{ok}");
        assert_eq!(fa.rate_limited(), 10_000 - ok);
        assert!(matches!(
            fa.push(&s(0.99995, 0, 1, 0.5)),
            Err(SampleError::RateLimited { a: 0, b: 1, .. })
        ));
        // A pair at 100 Hz on the same time line loses nothing.
        for k in 0..100 {
            fa.push(&s(k as f64 * 0.01, 0, 2, 1.0)).unwrap();
        }
        assert_eq!(fa.received(0, 2), 100);
    }

    #[test]
    fn latest_fresh_sample_wins_and_stale_pairs_are_masked() {
        let mut fa = FrameAssembler::new(2, Anchors::square(3.0), 0.1);
        fa.push(&s(0.00, 0, 1, 1.0)).unwrap();
        fa.push(&s(0.02, 1, 0, 1.1)).unwrap();
        fa.push(&s(0.01, 0, 2, 2.0)).unwrap();
        let f = fa.frame_at(0.05);
        assert_eq!(f.get(0, 1), Some(1.1));
        assert_eq!(f.get(0, 2), Some(2.0));
        assert_eq!(f.get(1, 2), None);
        assert_eq!(f.get(2, 3), Some(3.0), "anchor–anchor comes from the rig");
        assert_eq!(fa.frame_at(0.2).get(0, 1), None, "stale after the timeout");
        assert_eq!(
            fa.frame_at(0.015).get(0, 1),
            None,
            "a frame never uses samples from its future"
        );
        assert_eq!(fa.received(1, 0), 2);
        let st = fa.pair_stats(0.05);
        let p01 = st.iter().find(|p| (p.a, p.b) == (0, 1)).unwrap();
        assert!(
            (p01.rate_hz.unwrap() - 50.0).abs() < 1e-9 && (p01.age_s.unwrap() - 0.03).abs() < 1e-12
        );
        assert_eq!(
            st.iter().find(|p| (p.a, p.b) == (1, 2)).unwrap().age_s,
            None
        );
    }

    #[test]
    fn the_frame_clock_ticks_at_its_rate_and_skips_when_far_behind() {
        let mut c = FrameClock::default();
        assert_eq!(c.due(10.0, 8), (vec![10.0], 0));
        assert_eq!(c.due(10.01, 8), (vec![], 0));
        let (t, skipped) = c.due(10.1, 8);
        assert_eq!(skipped, 0);
        assert_eq!(t.len(), 3);
        assert!((t[2] - 10.1).abs() < 1e-9);
        let (t, skipped) = c.due(20.1, 8);
        assert_eq!((t.len(), skipped), (8, 292));
        assert!((t[7] - 20.1).abs() < 1e-9);
    }

    #[test]
    fn bad_samples_are_rejected_and_counted() {
        let mut fa = FrameAssembler::new(2, Anchors::square(3.0), 0.1);
        assert!(
            fa.push(&s(0.0, 0, 9, 1.0))
                .unwrap_err()
                .to_string()
                .contains("(0, 9)")
        );
        assert!(fa.push(&s(0.0, 1, 1, 1.0)).is_err());
        assert!(fa.push(&s(0.0, 0, 1, f64::NAN)).is_err());
        assert!(fa.push(&s(0.0, 0, 1, -0.5)).is_err());
        assert!(fa.push(&s(f64::INFINITY, 0, 1, 0.5)).is_err());
        assert_eq!(fa.rejected(), 5);
        assert_eq!(fa.frame_at(0.0).measured_pairs(), 0);
        // Longer than the body or the space can span: refused, naming the bound.
        let mut fa = FrameAssembler::new(2, Anchors::square(3.0), 0.5).with_bounds(RangeBounds {
            max_body_m: 2.5,
            max_range_m: 20.0,
            ..RangeBounds::default()
        });
        assert!(fa.push(&s(0.0, 0, 1, 2.5)).is_ok());
        assert!(fa.push(&s(0.0, 0, 2, 20.0)).is_ok());
        let e = fa.push(&s(0.1, 0, 1, 2.6)).unwrap_err().to_string();
        assert!(e.contains("2.6 m is longer than the 2.5 m"), "{e}");
        assert!(fa.push(&s(0.1, 1, 3, 4_294_967.0)).is_err());
        assert_eq!(fa.rejected(), 2);
        assert_eq!(
            fa.frame_at(0.1).get(0, 1),
            Some(2.5),
            "the bogus range never replaced it"
        );
    }
}
