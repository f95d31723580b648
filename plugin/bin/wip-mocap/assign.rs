//! `wip-mocap assign`: which tag sits on which body site, from a few seconds of ordinary movement, written
//! into a capture setup; or, with `--simulate`, how often that is right on motion capture.

use crate::args::{
    ConversionArgs, SetupArgs, animal_clip, bar, clip_options, demo_clip, or_skip, setup,
    setup_for_layout,
};
use crate::read_source::read_for;
use clap::Args;
use std::borrow::Cow;
use std::path::PathBuf;
use wip_mocap::calibrate::assign::{Assignment, PROMPT, RAISED_HAND_S, RAISED_MIN_M, TagAssigner};
use wip_mocap::device;
use wip_mocap::device::setup_file::{SetupCheck, SetupFile};
use wip_mocap::motion::dataset::find_bvh_files;
use wip_mocap::motion::{Clip, load_clip};
use wip_mocap::pipeline::calibrate::evaluate_assignment;
use wip_mocap::skeleton::LayoutRegistry;

/// Flags of `wip-mocap assign`.
#[derive(Args)]
pub(crate) struct AssignArgs {
    /// Source URI of the subject's tags ranging the anchors.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    source: Option<String>,
    /// The capture setup: its anchors (positions measured, or surveyed with `wip-mocap survey`) and the
    /// `[[subject]]` whose `sites` this fills in; the rest of the file is kept as written.
    #[arg(
        long,
        required_unless_present = "simulate",
        conflicts_with = "simulate"
    )]
    out: Option<PathBuf>,
    /// The subject's `name` in the setup (the first `[[subject]]` when absent).
    #[arg(long)]
    subject: Option<String>,
    /// Seconds of movement to decide from (walk a few steps: that is what tells left from right).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Print the assignment without writing `--out`.
    #[arg(long)]
    dry_run: bool,
    /// An assignment less sure than this is not written (it is printed, with what to do).
    #[arg(long, default_value_t = 0.9)]
    min_confidence: f64,
    /// Instead of a source, simulate every take under `--motion` with shuffled tag ids and report how
    /// often the assignment is right, and how sure the wrong ones were.
    #[arg(long)]
    simulate: bool,
    /// With `--simulate`: leave out the prompt (by default a take whose pelvis or sides are in doubt goes
    /// on, as a real one would, with the hands raised and the right knee lifted for 3 s).
    #[arg(long)]
    no_prompt: bool,
    /// With `--simulate`: every successive `--seconds` of each clip is a take of its own (a shorter rest
    /// is left out), not only the clip's first `--seconds`.
    #[arg(long)]
    every_window: bool,
    /// With `--simulate --layout quadruped`: the animal `SCALE` times as large (lengths ×SCALE, durations
    /// ×√SCALE: a dog's clip as a donkey's at 2.5); space the anchors to match.
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// With `--simulate`: a BVH file or a directory of them; the built-in demo walk when absent.
    #[arg(long)]
    motion: Option<PathBuf>,
    #[command(flatten)]
    setup: SetupArgs,
    #[command(flatten)]
    conv: ConversionArgs,
}

pub(crate) fn run_assign(a: AssignArgs) -> Result<(), String> {
    if !(a.seconds > 0.0 && a.seconds.is_finite()) {
        return Err(format!("--seconds must be positive, got {}", a.seconds));
    }
    if !(0.0..=1.0).contains(&a.min_confidence) {
        return Err(format!(
            "--min-confidence must be within 0..1, got {}",
            a.min_confidence
        ));
    }
    if a.simulate {
        return run_simulated(&a);
    }
    let (Some(uri), Some(out)) = (a.source.as_deref(), a.out.as_deref()) else {
        return Err("assign needs --source and --out (or --simulate)".into());
    };
    let mut file = SetupFile::read(out).map_err(|e| e.to_string())?;
    let (anchors, anchor_ids) = file.anchors().map_err(|e| e.to_string())?;
    let (_, layout_name) = file
        .subject(a.subject.as_deref())
        .map_err(|e| e.to_string())?;
    let layout = LayoutRegistry::default().get(&layout_name)?.clone();

    let source = device::open_source(uri, device::DEFAULT_CAPACITY)?;
    eprintln!(
        "move naturally and walk a few steps forwards: reading {} s of {uri}",
        a.seconds
    );
    let mut assigner = TagAssigner::new(anchors.clone(), anchor_ids.clone());
    read_for(&source, a.seconds, |s| {
        assigner.add(s.t, &s.a, &s.b, s.distance_m)
    });
    let mut result = assigner
        .assign(&layout)
        .map_err(|e| format!("{uri}: {e}"))?;
    print_assignment(&result);
    // The pelvis, left and right or the pairing in doubt: the hands settle the pelvis (the tag that stays
    // low) and the wrists (the higher is the right), a lifted right knee the feet.
    if result.needs_prompt(a.min_confidence) {
        eprintln!(
            "the pelvis or the sides are in doubt: {PROMPT}; hold them there for {RAISED_HAND_S} s, now"
        );
        let mut raised = TagAssigner::new(anchors, anchor_ids);
        read_for(&source, RAISED_HAND_S, |s| {
            raised.add(s.t, &s.a, &s.b, s.distance_m)
        });
        match result.clone().settle_by_raised_hand(&raised) {
            Ok((settled, margin)) => {
                let pelvis = settled.tag_of("pelvis").unwrap_or("?");
                if margin < RAISED_MIN_M {
                    eprintln!(
                        "the pelvis's tag is {pelvis}; the hands stood only {margin:.2} m apart in height, so left and right are as unsure as before"
                    );
                } else {
                    eprintln!(
                        "the pelvis's tag is {pelvis}; the right hand's is {}, {margin:.2} m above the left",
                        settled.tag_of("r_wrist").unwrap_or("?")
                    );
                }
                result = settled;
                print_assignment(&result);
            }
            Err(e) => eprintln!("{e}"),
        }
    }
    if result.confidence < a.min_confidence {
        return Err(format!(
            "the assignment's confidence {:.2} is below --min-confidence {}: {} was left as it was; walk a few steps forwards in a straight line and run it again",
            result.confidence,
            a.min_confidence,
            out.display()
        ));
    }
    if a.dry_run {
        return Ok(());
    }
    file.set_subject_sites(a.subject.as_deref(), &result)
        .and_then(|()| file.save("assigned", SetupCheck::Setup))
        .map_err(|e| e.to_string())?;
    eprintln!("wrote the subject's sites to {}", out.display());
    Ok(())
}

fn print_assignment(a: &Assignment) {
    println!("site       tag");
    for s in &a.sites {
        println!("{:<10} {}", s.site, s.tag);
    }
    for d in &a.decisions {
        println!("  {:.2}  {}", d.confidence, d.what);
    }
    println!(
        "confidence {:.2} from {} moments of {} s, {} of them walking",
        a.confidence,
        a.bins,
        wip_mocap::calibrate::assign::BIN_S,
        a.walking_bins
    );
}

/// `--simulate`: every take under `--motion` (or the demo walk), its tags shuffled. With `--layout
/// quadruped` the takes are quadruped clips, each tagged on its own skeleton.
fn run_simulated(a: &AssignArgs) -> Result<(), String> {
    let opts = clip_options(&a.conv)?;
    let quadruped = a.setup.layout.starts_with("quadruped");
    let cfg = if quadruped {
        setup_for_layout(
            &a.setup,
            wip_mocap::skeleton::SensorLayout::quadruped_sites(),
        )?
    } else {
        setup(&a.setup)?
    };
    let clips: Vec<(String, Result<Clip, String>)> = match &a.motion {
        None if quadruped => {
            return Err(
                "--simulate --layout quadruped needs --motion (quadruped BVH files)".into(),
            );
        }
        None => vec![("demo walk".into(), Ok(demo_clip(&opts)))],
        Some(path) => find_bvh_files(path)
            .map_err(|e| e.to_string())?
            .into_iter()
            .map(|f| {
                let clip = if quadruped {
                    animal_clip(&f, &a.conv).and_then(|c| match a.scale {
                        1.0 => Ok(c),
                        s => c.scaled(s).map_err(|e| format!("--scale: {e}")),
                    })
                } else {
                    load_clip(&f, &opts).map_err(|e| e.to_string())
                };
                (f.display().to_string(), clip)
            })
            .collect(),
    };
    let mut prompted = 0;
    // Every take, and those as long as asked for (a clip shorter than `--seconds` is a shorter take).
    let (mut all, mut full) = (Tally::default(), Tally::default());
    let mut notes = Vec::new();
    let pb = bar(clips.len(), "takes");
    for (k, (name, clip)) in clips.iter().enumerate() {
        pb.inc(1);
        let Some(whole) = or_skip(&pb, clip.as_ref()) else {
            continue;
        };
        let takes: Vec<(f64, Cow<Clip>)> = match a.every_window {
            true => windows(whole, a.seconds)
                .into_iter()
                .map(|(t, c)| (t, Cow::Owned(c)))
                .collect(),
            false => vec![(0.0, Cow::Borrowed(whole))],
        };
        for (w, (start_s, clip)) in takes.iter().enumerate() {
            let name = match a.every_window {
                true => format!("{name} from {start_s:.0} s"),
                false => name.clone(),
            };
            let mut c = if quadruped {
                let setup = wip_mocap::animal::QuadrupedSetup::for_clip(clip, &a.setup.layout)?;
                setup_for_layout(&a.setup, setup.layout)?
            } else {
                cfg.clone()
            };
            // Each take its own noise and shuffle; a clip's first take keeps the seed it has without windows.
            c.seed = cfg.seed.wrapping_add(k as u64 + ((w as u64) << 32));
            let prompt = (!a.no_prompt).then_some(a.min_confidence);
            let o = evaluate_assignment(clip, &c, a.seconds, c.seed, prompt);
            prompted += usize::from(o.prompted);
            let sure = o.confidence >= a.min_confidence;
            all.add(o.right, sure);
            if o.seconds >= a.seconds {
                full.add(o.right, sure);
            }
            match o.right {
                Some(true) => {}
                Some(false) => {
                    notes.push(format!(
                        "wrong, confidence {:.2}, walking {:.0} %: {name}: {}",
                        o.confidence,
                        o.walking_share * 100.0,
                        o.note
                    ));
                }
                None => {
                    notes.push(format!("not assigned: {name}: {}", o.note));
                }
            }
        }
    }
    pb.finish_and_clear();
    for n in &notes {
        println!("{n}");
    }
    if all.takes() == 0 {
        return Err(format!(
            "none of the {} motion files could be read",
            clips.len()
        ));
    }
    println!(
        "{} takes of {} s ({} noise, seed {}): {}; {prompted} asked for the prompt (hands raised, right knee lifted)",
        all.takes(),
        a.seconds,
        cfg.noise.describe(),
        cfg.seed,
        all.describe(a.min_confidence)
    );
    println!(
        "of them {} takes a full {} s long: {}",
        full.takes(),
        a.seconds,
        full.describe(a.min_confidence)
    );
    Ok(())
}

/// `clip` cut into successive windows of `seconds` (a shorter rest left out), each with its start time.
fn windows(clip: &Clip, seconds: f64) -> Vec<(f64, Clip)> {
    let frames = ((seconds * clip.fps).round() as usize).max(1);
    let n = clip.skeleton.len();
    (0..clip.frame_count() / frames)
        .map(|w| {
            let window = Clip {
                name: clip.name.clone(),
                source: clip.source.clone(),
                fps: clip.fps,
                skeleton: clip.skeleton.clone(),
                joints: clip.joints[w * frames * n..(w + 1) * frames * n].to_vec(),
                notes: clip.notes.clone(),
            };
            ((w * frames) as f64 / clip.fps, window)
        })
        .collect()
}

/// Counts of assigned takes: right or wrong (and how many of each were sure), or not assigned.
#[derive(Default)]
struct Tally {
    right: usize,
    right_sure: usize,
    wrong: usize,
    wrong_sure: usize,
    none: usize,
}

impl Tally {
    fn add(&mut self, right: Option<bool>, sure: bool) {
        match right {
            Some(true) => {
                self.right += 1;
                self.right_sure += usize::from(sure);
            }
            Some(false) => {
                self.wrong += 1;
                self.wrong_sure += usize::from(sure);
            }
            None => self.none += 1,
        }
    }

    /// "R right (x %), S of them at confidence ≥ C; W wrong, …; N not assigned".
    fn describe(&self, min_confidence: f64) -> String {
        format!(
            "{} right ({:.1} %), {} of them at confidence ≥ {min_confidence}; {} wrong, {} of them at confidence ≥ {min_confidence}; {} not assigned",
            self.right,
            100.0 * self.right as f64 / self.takes().max(1) as f64,
            self.right_sure,
            self.wrong,
            self.wrong_sure,
            self.none
        )
    }

    fn takes(&self) -> usize {
        self.right + self.wrong + self.none
    }
}
