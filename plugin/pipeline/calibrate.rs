//! Measuring the setup calibration ([`crate::calibrate`]) on simulated takes: motion → simulated UWB with
//! shuffled tag ids → tag assignment → right or wrong, and how sure ([`evaluate_assignment`]); a standing
//! body with a fault → the placement check → flagged and named or not ([`evaluate_placement`]).

use super::eval::EvalConfig;
use crate::calibrate::assign::TagAssigner;
use crate::motion::Clip;
use crate::sim::{RangeSample, rng::Rng, simulate};
use crate::skeleton::smpl;
use glam::DVec3;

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
    /// Whether the sides were in doubt and a simulated raised right hand and lifted knee settled them (see
    /// [`evaluate_assignment`]'s `prompt`).
    pub prompted: bool,
    /// How long the take was, seconds: the asked-for `seconds`, or the whole clip where it is shorter.
    pub seconds: f64,
}

/// Simulates the first `seconds` of `clip` (placed by `cfg`), gives the tags ids in an order shuffled by
/// `shuffle_seed`, assigns them and checks the result against the truth. With `prompt` = `Some(c)`, an
/// assignment whose pelvis, sides or pairing are less sure than `c`
/// ([`crate::calibrate::assign::Assignment::needs_prompt`]) goes on as `wip-mocap assign` does: the
/// performer then stands, the upper body as at the take's end, with the right hand above the head, the
/// left at the shoulder and the right knee lifted, for [`crate::calibrate::assign::RAISED_HAND_S`], and
/// that settles them.
pub fn evaluate_assignment(
    clip: &Clip,
    cfg: &EvalConfig,
    seconds: f64,
    shuffle_seed: u64,
    prompt: Option<f64>,
) -> AssignOutcome {
    let clip = cfg.place(clip);
    let take_s = seconds.min(clip.seconds());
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
    let samples = simulate(&clip, &cfg.sim_config());
    add_simulated(
        &mut assigner,
        samples.iter().take_while(|s| s.t < seconds),
        &ids,
    );
    let assigned =
        assigner
            .assign(&cfg.layout)
            .map(|a| match prompt.filter(|&c| a.needs_prompt(c)) {
                Some(_) => {
                    let raised = raised_hand_take(&clip, cfg, seconds, &ids);
                    match a.clone().settle_by_raised_hand(&raised) {
                        Ok((settled, _)) => (settled, true),
                        Err(_) => (a, true),
                    }
                }
                None => (a, false),
            });
    match assigned {
        Ok((a, prompted)) => {
            let right = a.sites.iter().enumerate().all(|(k, s)| s.tag == ids[k]);
            let mut least = a
                .decisions
                .iter()
                .min_by(|x, y| x.confidence.total_cmp(&y.confidence))
                .map(|d| format!("{} (confidence {:.2})", d.what, d.confidence))
                .unwrap_or_default();
            // Which sites got another's tag.
            let names = cfg.layout.site_names();
            let swaps: Vec<String> = a
                .sites
                .iter()
                .enumerate()
                .filter(|(k, s)| s.tag != ids[*k])
                .filter_map(|(k, s)| {
                    let owner = ids.iter().position(|id| *id == s.tag)?;
                    Some(format!("{} took {}'s tag", names[k], names.get(owner)?))
                })
                .collect();
            if !swaps.is_empty() {
                least = format!("{}; least sure: {least}", swaps.join(", "));
            }
            AssignOutcome {
                right: Some(right),
                confidence: a.confidence,
                walking_share: a.walking_bins as f64 / a.bins.max(1) as f64,
                note: least,
                prompted,
                seconds: take_s,
            }
        }
        Err(e) => AssignOutcome {
            right: None,
            confidence: 0.0,
            walking_share: 0.0,
            note: e.to_string(),
            prompted: false,
            seconds: take_s,
        },
    }
}

/// How far the prompt's lifted right knee raises the foot's tag above its floor, metres (a thigh lifted
/// to 60°).
const LIFTED_KNEE_M: f64 = 0.3;

/// The ranges of the body standing, its upper body as at `seconds` into `clip`, with the right wrist
/// 20 cm above the head (over the right shoulder), the left at the left shoulder and the right knee
/// lifted ([`LIFTED_KNEE_M`]), for the prompt's seconds, under the tags' `ids`.
fn raised_hand_take(clip: &Clip, cfg: &EvalConfig, seconds: f64, ids: &[String]) -> TagAssigner {
    let sites = cfg.layout.sites.len();
    let f = ((seconds * clip.fps) as usize).min(clip.frame_count().saturating_sub(1));
    let mut pose = clip.frame(f).to_vec();
    // The upper body as at that moment, the legs as asked: standing on the left, the right thigh
    // lifted 60° forwards (whatever the take's legs were doing then: a kick, a crouch).
    let (l_hip, r_hip) = (pose[smpl::L_HIP], pose[smpl::R_HIP]);
    let left = DVec3::new(l_hip.x - r_hip.x, 0.0, l_hip.z - r_hip.z).normalize_or(DVec3::X);
    let forward = left.cross(DVec3::Y);
    let floor = |joint: usize| {
        (0..clip.frame_count())
            .map(|g| clip.frame(g)[joint].y)
            .fold(f64::INFINITY, f64::min)
    };
    let below = |hip: DVec3, y: f64| DVec3::new(hip.x, y, hip.z);
    let placed = [
        (
            "r_wrist",
            DVec3::new(
                pose[smpl::R_SHOULDER].x,
                pose[smpl::HEAD].y + 0.2,
                pose[smpl::R_SHOULDER].z,
            ),
        ),
        ("l_wrist", pose[smpl::L_SHOULDER] + forward * 0.08),
        ("l_foot", below(l_hip, floor(smpl::L_FOOT)) + forward * 0.1),
        (
            "r_foot",
            below(r_hip, floor(smpl::R_FOOT) + LIFTED_KNEE_M) + forward * 0.25,
        ),
        (
            "l_knee",
            l_hip + DVec3::new(0.0, -0.45, 0.0) + forward * 0.05,
        ),
        ("r_knee", r_hip + forward * 0.39 - DVec3::Y * 0.225),
    ];
    for (site, at) in placed {
        if let Some(k) = cfg.layout.site_names().iter().position(|n| n == site) {
            pose[cfg.layout.sites[k].joint] = at;
        }
    }
    let frames = ((crate::calibrate::assign::RAISED_HAND_S + 0.5) * clip.fps).ceil() as usize;
    let still = Clip {
        joints: pose.repeat(frames),
        ..clip.clone()
    };
    let mut raised = TagAssigner::new(cfg.anchors.clone(), ids[sites..].to_vec());
    let mut sim = cfg.sim_config();
    sim.seed = sim.seed.wrapping_add(1);
    add_simulated(&mut raised, &simulate(&still, &sim), ids);
    raised
}

/// Feeds simulated range samples to `assigner`, each node named by its entry in `ids`.
fn add_simulated<'a>(
    assigner: &mut TagAssigner,
    samples: impl IntoIterator<Item = &'a RangeSample>,
    ids: &[String],
) {
    for s in samples {
        assigner.add(
            s.t,
            &ids[s.node_a as usize],
            &ids[s.node_b as usize],
            s.distance_m,
        );
    }
}

/// What is wrong with a simulated standing check ([`evaluate_placement`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlacementFault {
    /// Nothing: the tags sit where the setup says.
    None,
    /// Two tags' ids are exchanged in the setup (a pair drawn at random).
    Swapped,
    /// One wrist or foot tag sits 15 cm up its limb (towards the elbow or the knee).
    Moved,
    /// One tag hangs loose: it swings about its place by up to 8 cm at 0.5–1 Hz.
    Loose,
    /// One tag–anchor pair never ranges.
    DeadLink,
}

impl PlacementFault {
    /// Parses `none`, `swapped`, `moved`, `loose` or `dead-link`.
    pub fn parse(s: &str) -> Result<Self, crate::SettingError> {
        Ok(match s {
            "none" => Self::None,
            "swapped" => Self::Swapped,
            "moved" => Self::Moved,
            "loose" => Self::Loose,
            "dead-link" => Self::DeadLink,
            other => {
                return Err(format!(
                    "unknown fault `{other}`: expected none, swapped, moved, loose or dead-link"
                )
                .into());
            }
        })
    }
}

/// A person standing still for `seconds` at `fps`, as a standing check asks: upright, arms hanging at the
/// sides, feet about hip-width apart, facing anywhere. Drawn from `rng`: the body's size (0.85–1.15 of a
/// 1.75 m body), each arm's abduction (3–15°), forward swing (−5–10°) and elbow bend (0–20°), each foot's
/// width (8–15 cm from the middle) and toe-out, a slow sway of the body (0.5–1.5 cm) and breathing.
pub fn standing_clip(seconds: f64, fps: f64, rng: &mut Rng) -> Clip {
    use crate::skeleton::{JointSet, smpl};
    let s = rng.range(0.85, 1.15);
    let yaw = rng.range(0.0, std::f64::consts::TAU);
    let turn = glam::DQuat::from_rotation_y(yaw);
    let hip_h = 0.95 * s;
    // Body frame: x to the left, y up, z forward.
    let mut rest = [DVec3::ZERO; 24];
    rest[smpl::PELVIS] = DVec3::new(0.0, hip_h, 0.0);
    let spine = [0.11, 0.13, 0.06, 0.21, 0.10];
    let chain = [
        smpl::SPINE1,
        smpl::SPINE2,
        smpl::SPINE3,
        smpl::NECK,
        smpl::HEAD,
    ];
    let mut y = hip_h;
    for (len, j) in spine.iter().zip(chain) {
        y += len * s;
        rest[j] = DVec3::new(0.0, y, 0.0);
    }
    let (upper_arm, forearm, hand) = (0.27 * s, 0.25 * s, 0.08 * s);
    for (side, hip, knee, ankle, foot, collar, shoulder, elbow, wrist, hand_j) in [
        (
            1.0,
            smpl::L_HIP,
            smpl::L_KNEE,
            smpl::L_ANKLE,
            smpl::L_FOOT,
            smpl::L_COLLAR,
            smpl::L_SHOULDER,
            smpl::L_ELBOW,
            smpl::L_WRIST,
            smpl::L_HAND,
        ),
        (
            -1.0,
            smpl::R_HIP,
            smpl::R_KNEE,
            smpl::R_ANKLE,
            smpl::R_FOOT,
            smpl::R_COLLAR,
            smpl::R_SHOULDER,
            smpl::R_ELBOW,
            smpl::R_WRIST,
            smpl::R_HAND,
        ),
    ] {
        let width = rng.range(0.08, 0.15) * s;
        let toe_out = rng.range(0.0, 0.25) * side;
        rest[hip] = DVec3::new(side * 0.09 * s, hip_h - 0.08 * s, 0.0);
        let ankle_p = DVec3::new(side * width, 0.09 * s, -0.02 * s);
        rest[ankle] = ankle_p;
        rest[knee] = rest[hip].lerp(ankle_p, 0.49);
        rest[foot] =
            ankle_p + glam::DQuat::from_rotation_y(toe_out) * DVec3::new(0.0, -0.05 * s, 0.13 * s);
        rest[collar] = DVec3::new(side * 0.07 * s, rest[smpl::SPINE3].y + 0.12 * s, -0.01 * s);
        rest[shoulder] = rest[collar] + DVec3::new(side * 0.11 * s, 0.02 * s, 0.0);
        let abduct = rng.range(3f64, 15.0).to_radians();
        let swing = rng.range(-5f64, 10.0).to_radians();
        let bend = rng.range(0f64, 20.0).to_radians();
        let arm =
            glam::DQuat::from_rotation_x(-swing) * glam::DQuat::from_rotation_z(side * abduct);
        rest[elbow] = rest[shoulder] + arm * DVec3::new(0.0, -upper_arm, 0.0);
        let lower = arm * glam::DQuat::from_rotation_x(-bend);
        rest[wrist] = rest[elbow] + lower * DVec3::new(0.0, -forearm, 0.0);
        rest[hand_j] = rest[wrist] + lower * DVec3::new(0.0, -hand, 0.0);
    }
    let frames = (seconds * fps).round().max(2.0) as usize;
    let (sway_hz, sway_m) = (rng.range(0.15, 0.4), rng.range(0.005, 0.015));
    let (phase_x, phase_z) = (rng.range(0.0, 6.3), rng.range(0.0, 6.3));
    let breath_hz = rng.range(0.2, 0.35);
    let mut joints = Vec::with_capacity(frames * 24);
    for f in 0..frames {
        let t = f as f64 / fps;
        let w = std::f64::consts::TAU * sway_hz * t;
        // Sway pivots at the ankles: everything moves in proportion to its height.
        let lean = DVec3::new(
            sway_m * (w + phase_x).sin(),
            0.0,
            sway_m * (0.7 * w + phase_z).sin(),
        );
        let breath = 0.004 * (std::f64::consts::TAU * breath_hz * t).sin();
        for (j, p) in rest.iter().enumerate() {
            let mut q = *p + lean * (p.y / hip_h);
            if p.y > hip_h {
                q.y += breath * (p.y - hip_h);
            }
            let _ = j;
            joints.push(turn * q);
        }
    }
    Clip {
        name: "standing".into(),
        source: "<standing>".into(),
        fps,
        skeleton: JointSet::smpl24(),
        joints,
        notes: Vec::new(),
    }
}

/// What one simulated standing check came to.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacementOutcome {
    /// Whether the check flagged anything.
    pub flagged: bool,
    /// Whether what it flagged names the fault (for [`PlacementFault::None`]: nothing flagged).
    pub named: bool,
    /// The findings, in words (or why the check could not be made).
    pub note: String,
}

/// Simulates a standing check of `seconds` for a body drawn with `seed` ([`standing_clip`]) under `cfg`
/// (layout `feet` or `knees`; its seed and `seed` give the noise), with `fault`, and checks it.
pub fn evaluate_placement(
    cfg: &EvalConfig,
    seconds: f64,
    fault: PlacementFault,
    seed: u64,
) -> PlacementOutcome {
    use crate::calibrate::placement::{Finding, PlacementCheck, PlacementOptions};
    use crate::skeleton::smpl;
    let mut rng = Rng::stream(seed, 91);
    let mut clip = cfg.place(&standing_clip(seconds, 30.0, &mut rng));
    let sites = cfg.layout.sites.len();
    let names = cfg.layout.site_names();
    let mut ids: Vec<String> = names.iter().map(|n| format!("tag-{n}")).collect();
    let anchor_ids: Vec<String> = cfg.anchors.names.clone();
    let site_joints = cfg.layout.site_joints();
    // The fault, and the sites a right answer names.
    let mut expect: Vec<String> = Vec::new();
    let mut dead: Option<(usize, usize)> = None;
    match fault {
        PlacementFault::None => {}
        PlacementFault::Swapped => {
            let a = (rng.next_u64() % sites as u64) as usize;
            let b = (a + 1 + (rng.next_u64() % (sites as u64 - 1)) as usize) % sites;
            ids.swap(a, b);
            expect = vec![names[a].clone(), names[b].clone()];
        }
        PlacementFault::Moved | PlacementFault::Loose => {
            // A wrist or a lower tag (Moved); any tag (Loose).
            let k = match fault {
                PlacementFault::Moved => 2 + (rng.next_u64() % 4) as usize,
                _ => (rng.next_u64() % sites as u64) as usize,
            };
            let j = site_joints[k];
            // Up the limb: towards the elbow from a wrist, the knee from a foot, the hip from a knee.
            let up = match j {
                smpl::L_WRIST => smpl::L_ELBOW,
                smpl::R_WRIST => smpl::R_ELBOW,
                smpl::L_FOOT | smpl::L_ANKLE => smpl::L_KNEE,
                smpl::R_FOOT | smpl::R_ANKLE => smpl::R_KNEE,
                smpl::L_KNEE => smpl::L_HIP,
                smpl::R_KNEE => smpl::R_HIP,
                _ => smpl::SPINE1,
            };
            let (hz, phase) = (rng.range(0.5, 1.0), rng.range(0.0, 6.3));
            let dir = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let n = clip.skeleton.len();
            for f in 0..clip.frame_count() {
                let t = f as f64 / clip.fps;
                let (p, q) = (clip.joints[f * n + j], clip.joints[f * n + up]);
                clip.joints[f * n + j] = match fault {
                    PlacementFault::Moved => p + (q - p).normalize() * 0.15,
                    _ => p + dir * 0.08 * (std::f64::consts::TAU * hz * t + phase).sin(),
                };
            }
            expect = vec![names[k].clone()];
        }
        PlacementFault::DeadLink => {
            let k = (rng.next_u64() % sites as u64) as usize;
            let a = (rng.next_u64() % cfg.anchors.len() as u64) as usize;
            dead = Some((k, sites + a));
            expect = vec![ids[k].clone(), anchor_ids[a].clone()];
        }
    }
    let mut check = match PlacementCheck::new(&cfg.layout, &ids, cfg.anchors.clone(), &anchor_ids) {
        Ok(c) => c,
        Err(e) => {
            return PlacementOutcome {
                flagged: false,
                named: false,
                note: e.to_string(),
            };
        }
    };
    // Samples carry the true site's node; the setup's ids say which tag the check thinks it is.
    let true_ids: Vec<String> = names
        .iter()
        .map(|n| format!("tag-{n}"))
        .chain(anchor_ids.iter().cloned())
        .collect();
    // Each check its own noise, too.
    let mut sim = cfg.sim_config();
    sim.seed = cfg.seed.wrapping_mul(1_000_003).wrapping_add(seed);
    for s in simulate(&clip, &sim) {
        let (a, b) = (s.node_a as usize, s.node_b as usize);
        if dead.is_some_and(|(x, y)| (a, b) == (x, y) || (b, a) == (x, y)) {
            continue;
        }
        check.add(s.t, &true_ids[a], &true_ids[b], s.distance_m, s.quality);
    }
    match check.check(&PlacementOptions::default()) {
        Ok(report) => {
            let flagged = !report.findings.is_empty();
            let names_it = |f: &Finding| {
                let text = f.to_string();
                !expect.is_empty() && expect.iter().all(|e| text.contains(e.as_str()))
            };
            let named = match fault {
                PlacementFault::None => !flagged,
                PlacementFault::Moved => report.findings.iter().any(
                    |f| matches!(f, Finding::OffPlace { pair, .. } if pair.contains(&expect[0])),
                ),
                PlacementFault::Swapped => report.findings.iter().any(|f| match f {
                    Finding::SidesCrossed { pairs } => pairs
                        .iter()
                        .any(|p| expect.iter().all(|e| p.contains(e.as_str()))),
                    other => names_it(other),
                }),
                PlacementFault::Loose => report
                    .findings
                    .iter()
                    .any(|f| matches!(f, Finding::Loose { site, .. } if *site == expect[0])),
                PlacementFault::DeadLink => report
                    .findings
                    .iter()
                    .any(|f| matches!(f, Finding::DeadLink { .. }) && names_it(f)),
            };
            PlacementOutcome {
                flagged,
                named,
                note: report
                    .findings
                    .iter()
                    .map(|f| f.to_string())
                    .collect::<Vec<_>>()
                    .join("; "),
            }
        }
        Err(e) => PlacementOutcome {
            flagged: false,
            named: false,
            note: e.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::eval::Placement;
    use crate::sim::NoiseModel;
    use crate::skeleton::{Anchors, SensorLayout};

    fn cfg(layout: SensorLayout) -> EvalConfig {
        EvalConfig {
            layout,
            anchors: Anchors::square(3.0),
            placement: Placement::Centred,
            noise: NoiseModel::parse("paper").unwrap(),
            seed: 3,
            pair_timeout_s: 0.2,
        }
    }

    /// A trot on the project's camel, 10 m squares of anchors.
    fn camel_trot() -> (Clip, EvalConfig) {
        use crate::animal::procedural::{ProceduralGait, procedural_clip};
        use crate::animal::{QuadrupedSetup, retarget::QuadrupedRetargeter};
        let rt = QuadrupedRetargeter::new(crate::rig::generate::camel().skeleton()).unwrap();
        let clip = procedural_clip(&rt, ProceduralGait::Trot, 12.0, 30.0);
        let layout = QuadrupedSetup::for_clip(&clip, "quadruped").unwrap().layout;
        let mut c = cfg(layout);
        c.anchors = Anchors::square(10.0);
        (clip, c)
    }

    #[test]
    fn a_trotting_animals_tags_are_assigned_and_a_head_on_the_ground_leaves_it_undecided() {
        let (clip, c) = camel_trot();
        for seed in 0..3 {
            let o = evaluate_assignment(&clip, &c, 10.0, seed, Some(0.9));
            assert_eq!(o.right, Some(true), "seed {seed}: {}", o.note);
            assert!(o.confidence > 0.9, "seed {seed}: {o:?}");
        }
        // The head grazing at the feet's height: which four tags are the feet is not known.
        let mut grazing = clip.clone();
        let head = c.layout.sites[1].joint;
        let n = grazing.skeleton.len();
        for f in 0..grazing.frame_count() {
            let foot = grazing.joints[f * n + c.layout.sites[2].joint];
            grazing.joints[f * n + head].y = foot.y;
        }
        let o = evaluate_assignment(&grazing, &c, 10.0, 0, Some(0.9));
        assert!(o.confidence < 0.5, "{o:?}");
    }

    #[test]
    fn a_standing_body_is_upright_and_still() {
        let clip = standing_clip(5.0, 30.0, &mut Rng::new(4));
        use crate::skeleton::smpl;
        let f0 = clip.frame(0);
        assert!(f0[smpl::HEAD].y > 1.3 && f0[smpl::L_FOOT].y < 0.1);
        // The wrists hang near the pelvis's height.
        assert!((f0[smpl::L_WRIST].y - f0[smpl::PELVIS].y).abs() < 0.25);
        let last = clip.frame(clip.frame_count() - 1);
        for j in 0..24 {
            assert!((last[j] - f0[j]).length() < 0.05, "joint {j} moved");
        }
    }

    #[test]
    fn each_fault_is_flagged_and_named_and_a_clean_check_is_quiet() {
        for layout in [SensorLayout::feet(), SensorLayout::knees()] {
            let cfg = cfg(layout);
            for fault in [
                PlacementFault::None,
                PlacementFault::Swapped,
                PlacementFault::Moved,
                PlacementFault::DeadLink,
            ] {
                for seed in 0..6 {
                    let o = evaluate_placement(&cfg, 5.0, fault, seed);
                    eprintln!("{} {fault:?} {seed}: {o:?}", cfg.layout.name);
                    assert!(
                        o.named,
                        "{} {fault:?} seed {seed}: {}",
                        cfg.layout.name, o.note
                    );
                    assert_eq!(o.flagged, fault != PlacementFault::None, "{o:?}");
                }
            }
        }
    }

    #[test]
    fn realistic_ranges_raise_few_false_alarms_and_swapped_pairs_are_still_named() {
        // The realistic model's constant per-pair offsets and the excess length of lines through the body
        // make a symmetric body look a little asymmetric; the check's margins allow for them.
        let mut c = cfg(SensorLayout::feet());
        c.noise = NoiseModel::parse("realistic").unwrap();
        let checks = 40;
        let false_alarms = (0..checks)
            .filter(|&seed| evaluate_placement(&c, 5.0, PlacementFault::None, seed).flagged)
            .count();
        assert!(false_alarms <= 8, "{false_alarms} false alarms in {checks}");
        let swapped = (0..checks)
            .filter(|&seed| evaluate_placement(&c, 5.0, PlacementFault::Swapped, seed).named)
            .count();
        assert!(swapped >= 38, "{swapped} of {checks} swapped pairs named");
    }

    #[test]
    fn a_swinging_tag_is_found_where_the_noise_allows() {
        // Ranging noise of 5 cm (the paper's model at a third of its σ): a tag swinging by 8 cm stands out.
        let mut c = cfg(SensorLayout::feet());
        c.noise = NoiseModel::parse("paper:0.05").unwrap();
        let mut found = 0;
        for seed in 0..8 {
            let o = evaluate_placement(&c, 5.0, PlacementFault::Loose, seed);
            eprintln!("loose {seed}: {o:?}");
            found += usize::from(o.named);
            let clean = evaluate_placement(&c, 5.0, PlacementFault::None, seed);
            assert!(!clean.flagged, "{clean:?}");
        }
        assert!(found >= 6, "{found} of 8 swinging tags found");
    }
}
