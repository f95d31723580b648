//! UWB simulator: joint trajectories in, timestamped pairwise ranges out.
//!
//! Nodes are the layout's sites (in layout order) followed by the anchors. Every pair of sites and
//! every site–anchor pair is ranged. Anchor–anchor distances are fixed by the rig and not part of a body's
//! ranges; [`simulate_anchor_ranges`] simulates them on their own, for the anchors' self-survey.
//!
//! Noise models ([`NoiseModel`]), all deterministic for a seed:
//! - `clean`: exact distances, one sample per pair at every frame time.
//! - `paper`: the paper's eq. 15 — N(0, σ²) per pair and frame, averaged over a centred window of `w` frames
//!   (σ = 0.15 m, w = 5), one sample per pair per frame.
//! - `realistic`: see [`RealisticNoise`] — per-pair antenna-delay offsets, line-of-sight σ growing with the
//!   share of the path inside the body, a positive NLoS bias (Gaussian-plus-exponential-tail) where the
//!   path passes through the body's capsules ([`body`]), gross outliers, independent and burst dropouts,
//!   per-pair TDMA slots with jitter, and host latency.

pub mod body;
pub mod rng;

use crate::motion::Clip;
use crate::skeleton::{Anchors, SensorLayout};
use glam::DVec3;
use rng::Rng;

/// One range measurement between two nodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeSample {
    /// Time stamp, seconds (the host's receive time for the realistic model).
    pub t: f64,
    /// First node (index into the node table: sites, then anchors).
    pub node_a: u16,
    /// Second node.
    pub node_b: u16,
    /// Measured distance, metres (never negative).
    pub distance_m: f64,
    /// Link quality in [0, 1] as a device would report it.
    pub quality: f32,
}

/// Parameters of the realistic noise model. Defaults follow `docs/noise.md`: LoS σ a few cm,
/// antenna-delay offsets of ±5–10 cm, NLoS bias of tens of cm, a 25 Hz per-pair rate, ~30 ms host latency.
#[derive(Clone, Debug, PartialEq)]
pub struct RealisticNoise {
    /// σ of the constant per-pair offset (clipped to ±2σ), metres.
    pub offset_sigma: f64,
    /// LoS σ when at least 90 % of the path is clear, metres.
    pub sigma_clear: f64,
    /// σ when the path is entirely blocked (linear in between), metres.
    pub sigma_blocked: f64,
    /// NLoS bias per metre of path inside the body.
    pub nlos_bias_per_m: f64,
    /// Mean of the exponential tail added to blocked paths, metres.
    pub nlos_tail_mean: f64,
    /// Probability that a sample is a gross outlier (positive error of 0.3–3 m).
    pub outlier_prob: f64,
    /// Probability that a sample is lost on its own.
    pub dropout_prob: f64,
    /// Per-sample probability that a pair enters a dropout burst.
    pub burst_enter_prob: f64,
    /// Per-sample probability that a burst ends (mean burst = 1 / this samples).
    pub burst_leave_prob: f64,
    /// Ranging rate of each pair, Hz (TDMA: the pairs take turns within each cycle).
    pub rate_hz: f64,
    /// σ of the jitter of a pair's TDMA slot, seconds.
    pub slot_jitter_s: f64,
    /// Mean latency from measurement to host time stamp, seconds.
    pub latency_s: f64,
    /// Extra uniform latency jitter, seconds.
    pub latency_jitter_s: f64,
}

impl Default for RealisticNoise {
    fn default() -> Self {
        Self {
            offset_sigma: 0.04,
            sigma_clear: 0.03,
            sigma_blocked: 0.25,
            nlos_bias_per_m: 0.6,
            nlos_tail_mean: 0.05,
            outlier_prob: 0.003,
            dropout_prob: 0.02,
            burst_enter_prob: 0.004,
            burst_leave_prob: 0.15,
            rate_hz: 25.0,
            slot_jitter_s: 0.0005,
            latency_s: 0.030,
            latency_jitter_s: 0.010,
        }
    }
}

impl RealisticNoise {
    /// Every parameter with its `KEY=VALUE` name (`realistic:KEY=VALUE,…`), in field order: the one list
    /// of the names.
    fn fields_mut(&mut self) -> [(&'static str, &mut f64); 13] {
        [
            ("offset", &mut self.offset_sigma),
            ("sigma_clear", &mut self.sigma_clear),
            ("sigma_blocked", &mut self.sigma_blocked),
            ("nlos_bias", &mut self.nlos_bias_per_m),
            ("nlos_tail", &mut self.nlos_tail_mean),
            ("outliers", &mut self.outlier_prob),
            ("dropout", &mut self.dropout_prob),
            ("burst_enter", &mut self.burst_enter_prob),
            ("burst_leave", &mut self.burst_leave_prob),
            ("rate", &mut self.rate_hz),
            ("slot_jitter", &mut self.slot_jitter_s),
            ("latency", &mut self.latency_s),
            ("latency_jitter", &mut self.latency_jitter_s),
        ]
    }

    /// Every parameter's value with its name, in field order.
    fn values(&self) -> [(&'static str, f64); 13] {
        self.clone().fields_mut().map(|(key, v)| (key, *v))
    }

    /// These parameters with `KEY=VALUE` overrides separated by commas (`--noise realistic:KEY=VALUE,…`),
    /// to measure what each part of the model costs or to match one's own radios: `offset`,
    /// `sigma_clear`, `sigma_blocked`, `nlos_tail`, `slot_jitter`, `latency`, `latency_jitter` (metres or
    /// seconds), `nlos_bias` (metres per metre of body), `outliers`, `dropout`, `burst_enter`,
    /// `burst_leave` (probabilities), `rate` (Hz).
    pub fn with_overrides(mut self, text: &str) -> Result<Self, crate::SettingError> {
        for (item, key, v) in crate::error::numeric_overrides(text, "realistic noise")? {
            let Some((_, slot)) = self.fields_mut().into_iter().find(|(k, _)| *k == key) else {
                let keys: Vec<&str> = self.values().iter().map(|(k, _)| *k).collect();
                return Err(format!(
                    "unknown realistic noise setting `{key}`: expected one of {}",
                    keys.join(", ")
                )
                .into());
            };
            *slot = v;
            self.validate()
                .map_err(|e| format!("realistic noise setting `{item}`: {e}"))?;
        }
        Ok(self)
    }

    /// Checks that every value is finite and at least 0, the probabilities at most 1, a burst ends
    /// (`burst_leave` above 0) and the rate is above 0 and at most 1 kHz.
    pub fn validate(&self) -> Result<(), crate::SettingError> {
        for (key, v) in self.values() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("`{key}` = {v} must be finite and 0 or more").into());
            }
        }
        for (key, p) in [
            ("outliers", self.outlier_prob),
            ("dropout", self.dropout_prob),
            ("burst_enter", self.burst_enter_prob),
            ("burst_leave", self.burst_leave_prob),
        ] {
            if p > 1.0 {
                return Err(format!("`{key}` = {p} is a probability, at most 1").into());
            }
        }
        if self.burst_leave_prob == 0.0 {
            return Err("`burst_leave` = 0 would never end a dropout burst".into());
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(format!(
                "`rate` = {} Hz must be above 0 and at most 1000",
                self.rate_hz
            )
            .into());
        }
        Ok(())
    }

    /// The overrides that make `self` from the defaults, as `KEY=VALUE` items (empty for the defaults).
    fn overrides(&self) -> String {
        self.values()
            .iter()
            .zip(Self::default().values())
            .filter(|((_, mine), (_, default))| mine != default)
            .map(|((key, v), _)| format!("{key}={v}"))
            .collect::<Vec<_>>()
            .join(",")
    }
}

/// How measured ranges differ from the truth.
#[derive(Clone, Debug, PartialEq)]
pub enum NoiseModel {
    /// Exact distances at every frame.
    Clean,
    /// The paper's eq. 15 (σ metres, centred window of `window` frames).
    Paper {
        /// Per-frame σ before averaging, metres.
        sigma: f64,
        /// Averaging window, frames (odd).
        window: usize,
    },
    /// The realistic model.
    Realistic(RealisticNoise),
}

impl NoiseModel {
    /// `clean`, `paper` (σ = 0.15 m, w = 5), `paper:SIGMA` (the paper's model with another σ in metres,
    /// for noise sweeps), `realistic` (defaults) or `realistic:KEY=VALUE,…` (some of its parameters
    /// changed: [`RealisticNoise::with_overrides`]).
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        if let Some(v) = s.strip_prefix("realistic:") {
            return Ok(Self::Realistic(
                RealisticNoise::default().with_overrides(v)?,
            ));
        }
        if let Some(v) = s.strip_prefix("paper:") {
            let sigma: f64 = v
                .parse()
                .map_err(|_| format!("noise `{s}`: `{v}` is not a σ in metres"))?;
            if !(sigma.is_finite() && sigma >= 0.0) {
                return Err(format!("noise `{s}`: σ must be 0 or more").into());
            }
            return Ok(Self::Paper { sigma, window: 5 });
        }
        match s {
            "clean" => Ok(Self::Clean),
            "paper" => Ok(Self::paper()),
            "realistic" => Ok(Self::Realistic(RealisticNoise::default())),
            _ => Err(format!(
                "unknown noise model `{s}`: expected clean, paper, paper:SIGMA, realistic or realistic:KEY=VALUE,…"
            )
            .into()),
        }
    }

    /// The paper's setting: σ = 0.15 m, w = 5.
    pub fn paper() -> Self {
        Self::Paper {
            sigma: 0.15,
            window: 5,
        }
    }

    /// Short name for reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Clean => "clean",
            Self::Paper { .. } => "paper",
            Self::Realistic(_) => "realistic",
        }
    }

    /// The model as [`NoiseModel::parse`] reads it back (`paper:SIGMA` for another σ, `realistic:…` with
    /// the parameters that differ from the defaults); the paper's window other than 5 is not expressible
    /// and reads `paper:SIGMA` too.
    pub fn describe(&self) -> String {
        match self {
            Self::Paper { sigma, .. } if *sigma != 0.15 => format!("paper:{sigma}"),
            Self::Realistic(p) => match p.overrides() {
                o if o.is_empty() => "realistic".into(),
                o => format!("realistic:{o}"),
            },
            other => other.name().into(),
        }
    }
}

/// A simulated capture setup.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Where the tags sit.
    pub layout: SensorLayout,
    /// The ground anchors.
    pub anchors: Anchors,
    /// The noise model.
    pub noise: NoiseModel,
    /// Seed of all random choices.
    pub seed: u64,
}

/// All measured pairs of `sites` sites and `anchors` anchors: site–site (i < j), then site–reference anchor,
/// then site–other anchor. (Each pair's noise is drawn from a stream of its own index, so adding anchors
/// leaves the noise of the reference setup's pairs as it was.)
pub fn measured_pairs(sites: usize, anchors: usize) -> Vec<(u16, u16)> {
    let mut v = Vec::new();
    for i in 0..sites {
        for j in i + 1..sites {
            v.push((i as u16, j as u16));
        }
    }
    for extra in [false, true] {
        for i in 0..sites {
            for a in 0..anchors {
                if (a >= 3) == extra {
                    v.push((i as u16, (sites + a) as u16));
                }
            }
        }
    }
    v
}

/// Simulates a whole clip. Samples come back sorted by time stamp. The clip's skeleton must be the layout's joint
/// set (site joint indices address the clip's joints).
pub fn simulate(clip: &Clip, cfg: &SimConfig) -> Vec<RangeSample> {
    let sites = cfg.layout.site_joints();
    let pairs = measured_pairs(sites.len(), cfg.anchors.len());
    let node_pos = |frame: &[DVec3], k: u16| -> DVec3 {
        let k = k as usize;
        if k < sites.len() {
            frame[sites[k]]
        } else {
            cfg.anchors.positions[k - sites.len()]
        }
    };
    let frames = clip.frame_count();
    let mut out = Vec::new();
    match &cfg.noise {
        NoiseModel::Clean | NoiseModel::Paper { .. } => {
            let (sigma, window) = match cfg.noise {
                NoiseModel::Paper { sigma, window } => (sigma, window.max(1)),
                _ => (0.0, 1),
            };
            // Per-pair noise sequences, then a centred moving average (clipped at the clip's ends).
            let half = window / 2;
            let noise: Vec<Vec<f64>> = pairs
                .iter()
                .enumerate()
                .map(|(k, _)| {
                    if sigma == 0.0 {
                        return vec![0.0; frames];
                    }
                    let mut rng = Rng::stream(cfg.seed, k as u64);
                    let raw: Vec<f64> = (0..frames).map(|_| rng.normal() * sigma).collect();
                    let mut prefix = vec![0.0; frames + 1];
                    for f in 0..frames {
                        prefix[f + 1] = prefix[f] + raw[f];
                    }
                    (0..frames)
                        .map(|f| {
                            let lo = f.saturating_sub(half);
                            let hi = (f + half + 1).min(frames);
                            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
                        })
                        .collect()
                })
                .collect();
            out.reserve(frames * pairs.len());
            for f in 0..frames {
                let fr = clip.frame(f);
                let t = f as f64 / clip.fps;
                for (&(a, b), pair_noise) in pairs.iter().zip(&noise) {
                    let d = (node_pos(fr, a) - node_pos(fr, b)).length();
                    out.push(RangeSample {
                        t,
                        node_a: a,
                        node_b: b,
                        distance_m: (d + pair_noise[f]).max(0.0),
                        quality: 1.0,
                    });
                }
            }
        }
        NoiseModel::Realistic(p) => {
            let duration = (frames - 1) as f64 / clip.fps;
            let cycle = 1.0 / p.rate_hz;
            let slot = cycle / pairs.len() as f64;
            let mut joints = vec![DVec3::ZERO; clip.skeleton.len()];
            let body = body::Body::new(&clip.skeleton, clip.frame(0));
            let mut rngs: Vec<Rng> = (0..pairs.len())
                .map(|k| Rng::stream(cfg.seed, 1000 + k as u64))
                .collect();
            let offsets: Vec<f64> = rngs
                .iter_mut()
                .map(|r| {
                    (r.normal() * p.offset_sigma).clamp(-2.0 * p.offset_sigma, 2.0 * p.offset_sigma)
                })
                .collect();
            let mut in_burst = vec![false; pairs.len()];
            let cycles = (duration / cycle).floor() as usize + 1;
            for c in 0..cycles {
                for (k, &(a, b)) in pairs.iter().enumerate() {
                    let rng = &mut rngs[k];
                    let t_meas =
                        (c as f64 * cycle + k as f64 * slot + rng.normal() * p.slot_jitter_s)
                            .max(0.0);
                    if t_meas > duration {
                        continue;
                    }
                    // Dropouts: a two-state burst process plus independent losses.
                    in_burst[k] = if in_burst[k] {
                        !rng.chance(p.burst_leave_prob)
                    } else {
                        rng.chance(p.burst_enter_prob)
                    };
                    let lost = in_burst[k] | rng.chance(p.dropout_prob);
                    clip.sample(t_meas, &mut joints);
                    let (pa, pb) = (node_pos(&joints, a), node_pos(&joints, b));
                    let d = (pa - pb).length();
                    let blocked = body.blocked_length(pa, pb, &joints);
                    let clear = if d > 0.0 { 1.0 - blocked / d } else { 1.0 };
                    let sigma = if clear >= 0.9 {
                        p.sigma_clear
                    } else {
                        p.sigma_clear + (p.sigma_blocked - p.sigma_clear) * (0.9 - clear) / 0.9
                    };
                    let mut err = offsets[k] + rng.normal() * sigma;
                    if blocked > 0.0 {
                        err += p.nlos_bias_per_m * blocked + rng.exponential(p.nlos_tail_mean);
                    }
                    if rng.chance(p.outlier_prob) {
                        err += rng.range(0.3, 3.0);
                    }
                    let quality =
                        (1.0 - 0.8 * (1.0 - clear) + rng.normal() * 0.05).clamp(0.0, 1.0) as f32;
                    let t = t_meas + p.latency_s + rng.uniform() * p.latency_jitter_s;
                    if !lost {
                        out.push(RangeSample {
                            t,
                            node_a: a,
                            node_b: b,
                            distance_m: (d + err).max(0.0),
                            quality,
                        });
                    }
                }
            }
            out.sort_by(|x, y| x.t.total_cmp(&y.t));
        }
    }
    out
}

/// Simulates the anchors ranging each other for `duration_s` seconds: every anchor pair, under the same noise
/// model as the body's ranges (clean and paper: one sample per pair at each of `frame_rate_hz` frames; realistic:
/// its per-pair offsets, line-of-sight σ, gross outliers, dropouts, TDMA rate and latency, with no body in the
/// way). Node indices are `first_node` + the anchor's index (the sites come first in a body's node table).
/// Each pair's noise has a stream of its own, apart from the body's pairs'.
pub fn simulate_anchor_ranges(
    anchors: &Anchors,
    noise: &NoiseModel,
    seed: u64,
    duration_s: f64,
    frame_rate_hz: f64,
    first_node: u16,
) -> Vec<RangeSample> {
    let n = anchors.len();
    let pairs: Vec<(usize, usize)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .collect();
    let node = |a: usize| first_node + a as u16;
    let true_d = |i: usize, j: usize| (anchors.positions[i] - anchors.positions[j]).length();
    let mut out = Vec::new();
    match noise {
        NoiseModel::Clean | NoiseModel::Paper { .. } => {
            let (sigma, window) = match *noise {
                NoiseModel::Paper { sigma, window } => (sigma, window.max(1)),
                _ => (0.0, 1),
            };
            let frames = (duration_s * frame_rate_hz).floor() as usize + 1;
            for (k, &(i, j)) in pairs.iter().enumerate() {
                let mut rng = Rng::stream(seed, 9000 + k as u64);
                let raw: Vec<f64> = (0..frames + window).map(|_| rng.normal() * sigma).collect();
                for f in 0..frames {
                    // The paper's centred mean over `window` draws.
                    let e = raw[f..f + window].iter().sum::<f64>() / window as f64;
                    out.push(RangeSample {
                        t: f as f64 / frame_rate_hz,
                        node_a: node(i),
                        node_b: node(j),
                        distance_m: (true_d(i, j) + e).max(0.0),
                        quality: 1.0,
                    });
                }
            }
        }
        NoiseModel::Realistic(p) => {
            let cycle = 1.0 / p.rate_hz;
            let slot = cycle / pairs.len().max(1) as f64;
            let cycles = (duration_s / cycle).floor() as usize + 1;
            for (k, &(i, j)) in pairs.iter().enumerate() {
                let mut rng = Rng::stream(seed, 9000 + k as u64);
                let offset = (rng.normal() * p.offset_sigma)
                    .clamp(-2.0 * p.offset_sigma, 2.0 * p.offset_sigma);
                let mut in_burst = false;
                for c in 0..cycles {
                    let t_meas =
                        (c as f64 * cycle + k as f64 * slot + rng.normal() * p.slot_jitter_s)
                            .max(0.0);
                    if t_meas > duration_s {
                        continue;
                    }
                    in_burst = if in_burst {
                        !rng.chance(p.burst_leave_prob)
                    } else {
                        rng.chance(p.burst_enter_prob)
                    };
                    let lost = in_burst | rng.chance(p.dropout_prob);
                    let mut err = offset + rng.normal() * p.sigma_clear;
                    if rng.chance(p.outlier_prob) {
                        err += rng.range(0.3, 3.0);
                    }
                    let quality = (1.0 + rng.normal() * 0.05).clamp(0.0, 1.0) as f32;
                    let t = t_meas + p.latency_s + rng.uniform() * p.latency_jitter_s;
                    if !lost {
                        out.push(RangeSample {
                            t,
                            node_a: node(i),
                            node_b: node(j),
                            distance_m: (true_d(i, j) + err).max(0.0),
                            quality,
                        });
                    }
                }
            }
        }
    }
    out.sort_by(|x, y| x.t.total_cmp(&y.t));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh};
    use crate::skeleton::smpl;

    fn demo_clip() -> Clip {
        let mut c =
            clip_from_bvh(&demo_bvh(12.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
        c.center_at(1.5, 1.5);
        c
    }

    fn cfg(noise: NoiseModel, seed: u64) -> SimConfig {
        SimConfig {
            layout: SensorLayout::feet(),
            anchors: Anchors::square(3.0),
            noise,
            seed,
        }
    }

    #[test]
    fn clean_ranges_are_exact() {
        let clip = demo_clip();
        let s = simulate(&clip, &cfg(NoiseModel::Clean, 0));
        assert_eq!(s.len(), clip.frame_count() * 33);
        let f = clip.frame(10);
        let x = s
            .iter()
            .find(|r| r.t == 10.0 / 30.0 && r.node_a == 0 && r.node_b == 1)
            .unwrap();
        assert!((x.distance_m - (f[0] - f[15]).length()).abs() < 1e-12);
    }

    #[test]
    fn paper_noise_has_the_averaged_spread_and_is_deterministic() {
        let clip = demo_clip();
        let clean = simulate(&clip, &cfg(NoiseModel::Clean, 0));
        let a = simulate(&clip, &cfg(NoiseModel::paper(), 3));
        let b = simulate(&clip, &cfg(NoiseModel::paper(), 3));
        let c = simulate(&clip, &cfg(NoiseModel::paper(), 4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let errs: Vec<f64> = a
            .iter()
            .zip(&clean)
            .map(|(x, y)| x.distance_m - y.distance_m)
            .collect();
        let sd = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        // Averaging five N(0, 0.15²) gives σ = 0.15 / √5 ≈ 0.067 m.
        assert!((0.06..0.075).contains(&sd), "sd {sd}");
        // Neighbouring frames are correlated by the window (lag-1 autocorrelation 4/5 in theory).
        let pair0: Vec<f64> = errs.iter().step_by(33).copied().collect();
        let r1 = pair0.windows(2).map(|w| w[0] * w[1]).sum::<f64>()
            / pair0.iter().map(|e| e * e).sum::<f64>();
        assert!(r1 > 0.65, "lag-1 autocorrelation {r1}");
    }

    #[test]
    fn realistic_noise_takes_overrides_reads_them_back_and_names_a_bad_one() {
        let n = NoiseModel::parse("realistic:nlos_bias=0, latency=0.01").unwrap();
        let NoiseModel::Realistic(p) = &n else {
            panic!("{n:?}")
        };
        assert_eq!((p.nlos_bias_per_m, p.latency_s), (0.0, 0.01));
        assert_eq!(p.offset_sigma, RealisticNoise::default().offset_sigma);
        assert_eq!(n.describe(), "realistic:nlos_bias=0,latency=0.01");
        assert_eq!(NoiseModel::parse(&n.describe()).unwrap(), n);
        assert_eq!(
            NoiseModel::parse("realistic").unwrap().describe(),
            "realistic"
        );
        assert_eq!(
            NoiseModel::parse("paper:0.05").unwrap().describe(),
            "paper:0.05"
        );
        assert_eq!(NoiseModel::paper().describe(), "paper");
        // Every name sets its own parameter.
        let mut q = RealisticNoise::default();
        for (k, (key, _)) in RealisticNoise::default().values().into_iter().enumerate() {
            q = q.with_overrides(&format!("{key}=0.5")).unwrap();
            assert_eq!(q.values()[k], (key, 0.5), "{key}");
        }
        assert_eq!(q.values().map(|(_, v)| v), [0.5; 13]);
        for (text, names) in [
            ("realistic:tail=0", "unknown realistic noise setting `tail`"),
            (
                "realistic:dropout=2",
                "`dropout=2`: `dropout` = 2 is a probability",
            ),
            ("realistic:offset=-1", "`offset=-1`"),
            ("realistic:rate=0", "`rate=0`"),
            ("realistic:burst_leave=0", "`burst_leave=0`"),
            ("realistic:offset", "expected KEY=VALUE"),
        ] {
            let e = NoiseModel::parse(text).unwrap_err().to_string();
            assert!(e.contains(names), "{text}: {e}");
        }
        // Without the body's bias and tail, a path through the torso reads no longer than a clear one.
        let clip = demo_clip();
        let mean = |noise: &str| {
            let s = simulate(&clip, &cfg(NoiseModel::parse(noise).unwrap(), 1));
            let mut joints = vec![DVec3::ZERO; 24];
            let errs: Vec<f64> = s
                .iter()
                .filter(|r| r.node_a == 0 && r.node_b == 1)
                .map(|r| {
                    clip.sample(r.t - 0.035, &mut joints);
                    r.distance_m - (joints[smpl::HEAD] - joints[smpl::PELVIS]).length()
                })
                .filter(|e| e.abs() < 0.25)
                .collect();
            errs.iter().sum::<f64>() / errs.len() as f64
        };
        let (biased, unbiased) = (
            mean("realistic:offset=0"),
            mean("realistic:offset=0,nlos_bias=0,nlos_tail=0"),
        );
        assert!(
            biased > 0.03 && unbiased.abs() < 0.01,
            "{biased} {unbiased}"
        );
    }

    #[test]
    fn realistic_noise_is_biased_positive_through_the_body_and_drops_samples() {
        let clip = demo_clip();
        let s = simulate(
            &clip,
            &cfg(NoiseModel::Realistic(RealisticNoise::default()), 1),
        );
        let expected = (clip.seconds() * 25.0) as usize * 33;
        assert!(
            s.len() < expected && s.len() > expected * 9 / 10,
            "{} of {expected}",
            s.len()
        );
        assert!(s.windows(2).all(|w| w[0].t <= w[1].t));
        // Pelvis–head (through the torso) errors are positive on average; wrist–wrist errors less so.
        let mut joints = vec![DVec3::ZERO; 24];
        let mut mean_err = |a: u16, b: u16, ja: usize, jb: usize| {
            let mut v = Vec::new();
            for r in s.iter().filter(|r| r.node_a == a && r.node_b == b) {
                clip.sample(r.t - 0.035, &mut joints);
                v.push(r.distance_m - (joints[ja] - joints[jb]).length());
            }
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let foot_foot = mean_err(4, 5, smpl::L_FOOT, smpl::R_FOOT);
        let pelvis_head = mean_err(0, 1, smpl::PELVIS, smpl::HEAD);
        assert!(
            pelvis_head > foot_foot,
            "pelvis–head median error {pelvis_head} vs feet {foot_foot}"
        );
        assert!(
            s.iter()
                .all(|r| r.distance_m >= 0.0 && (0.0..=1.0).contains(&r.quality))
        );
    }
}
