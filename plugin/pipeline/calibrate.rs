//! Measuring the setup calibration ([`crate::calibrate`]) on simulated takes: motion → simulated UWB with
//! shuffled tag ids → tag assignment → right or wrong, and how sure.

use super::eval::EvalConfig;
use crate::calibrate::assign::TagAssigner;
use crate::motion::Clip;
use crate::sim::{rng::Rng, simulate};

/// What one simulated take's assignment came to.
#[derive(Clone, Debug, PartialEq)]
pub struct AssignOutcome {
    /// Whether every site got its own tag (`None` where no assignment was made).
    pub right: Option<bool>,
    /// The assignment's confidence (0 where none was made).
    pub confidence: f64,
    /// Share of the take's moments with the pelvis walking.
    pub walking_share: f64,
    /// Why no assignment was made, or which decisions were least sure, in words.
    pub note: String,
}

/// Simulates the first `seconds` of `clip` (placed by `cfg`), gives the tags ids in an order shuffled by
/// `shuffle_seed`, assigns them and checks the result against the truth.
pub fn evaluate_assignment(
    clip: &Clip,
    cfg: &EvalConfig,
    seconds: f64,
    shuffle_seed: u64,
) -> AssignOutcome {
    let clip = cfg.place(clip);
    let sites = cfg.layout.sites.len();
    // Tag ids in a shuffled order: site k wears `tag-{order[k]}`.
    let mut order: Vec<usize> = (0..sites).collect();
    let mut rng = Rng::stream(shuffle_seed, 77);
    for k in (1..sites).rev() {
        order.swap(k, (rng.next_u64() % (k as u64 + 1)) as usize);
    }
    let ids: Vec<String> = (0..sites + cfg.anchors.len())
        .map(|k| match k {
            k if k < sites => format!("tag-{}", order[k]),
            k => format!("anchor-{}", k - sites),
        })
        .collect();
    let mut assigner = TagAssigner::new(cfg.anchors.clone(), ids[sites..].to_vec());
    for s in simulate(&clip, &cfg.sim_config())
        .into_iter()
        .take_while(|s| s.t < seconds)
    {
        assigner.add(
            s.t,
            &ids[s.node_a as usize],
            &ids[s.node_b as usize],
            s.distance_m,
        );
    }
    match assigner.assign(&cfg.layout) {
        Ok(a) => {
            let right = a.sites.iter().enumerate().all(|(k, s)| s.tag == ids[k]);
            let least = a
                .decisions
                .iter()
                .min_by(|x, y| x.confidence.total_cmp(&y.confidence))
                .map(|d| format!("{} (confidence {:.2})", d.what, d.confidence))
                .unwrap_or_default();
            AssignOutcome {
                right: Some(right),
                confidence: a.confidence,
                walking_share: a.walking_bins as f64 / a.bins.max(1) as f64,
                note: least,
            }
        }
        Err(e) => AssignOutcome {
            right: None,
            confidence: 0.0,
            walking_share: 0.0,
            note: e.to_string(),
        },
    }
}
