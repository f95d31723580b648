//! `wip-mocap assign`: which tag sits on which body site, from a few seconds of ordinary movement, written
//! into a capture setup; or, with `--simulate`, how often that is right on motion capture.

use crate::args::{
    ConversionArgs, SetupArgs, animal_clip, bar, clip_options, demo_clip, or_skip, setup,
    setup_for_layout,
};
use crate::read_source::read_for;
use clap::Args;
use std::path::PathBuf;
use wip_mocap::calibrate::assign::{Assignment, RAISED_HAND_S, TagAssigner};
use wip_mocap::device;
use wip_mocap::device::setup_file::{SetupCheck, SetupFile};
use wip_mocap::motion::dataset::find_bvh_files;
use wip_mocap::motion::load_clip;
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
    /// With `--simulate`: leave out the prompt (by default a take whose sides are in doubt goes on, as a
    /// real one would, with the right hand raised and the right knee lifted for 3 s).
    #[arg(long)]
    no_prompt: bool,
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
    // Left and right in doubt: a raised right hand settles the wrists, a lifted right knee the feet.
    if result.sides_in_doubt(a.min_confidence) {
        eprintln!(
            "left and right are in doubt: raise your right hand above your head, lift your right knee, and hold both there for {RAISED_HAND_S} s, now"
        );
        let mut raised = TagAssigner::new(anchors, anchor_ids);
        read_for(&source, RAISED_HAND_S, |s| {
            raised.add(s.t, &s.a, &s.b, s.distance_m)
        });
        match result.clone().settle_by_raised_hand(&raised) {
            Ok((settled, margin)) => {
                eprintln!(
                    "the raised hand's tag is {}, {margin:.2} m above the other",
                    settled.tag_of("r_wrist").unwrap_or("?")
                );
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
    let clips: Vec<(String, Result<wip_mocap::motion::Clip, String>)> = match &a.motion {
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
    let (mut right, mut right_sure, mut wrong, mut wrong_sure, mut none) = (0, 0, 0, 0, 0);
    let mut prompted = 0;
    let mut notes = Vec::new();
    let pb = bar(clips.len(), "takes");
    for (k, (name, clip)) in clips.iter().enumerate() {
        pb.inc(1);
        let Some(clip) = or_skip(&pb, clip.as_ref()) else {
            continue;
        };
        let mut c = if quadruped {
            let setup = wip_mocap::animal::QuadrupedSetup::for_clip(clip, &a.setup.layout)?;
            setup_for_layout(&a.setup, setup.layout)?
        } else {
            cfg.clone()
        };
        c.seed = cfg.seed.wrapping_add(k as u64);
        let prompt = (!a.no_prompt).then_some(a.min_confidence);
        let o = evaluate_assignment(clip, &c, a.seconds, c.seed, prompt);
        prompted += usize::from(o.prompted);
        let sure = o.confidence >= a.min_confidence;
        match o.right {
            Some(true) => {
                right += 1;
                right_sure += usize::from(sure);
            }
            Some(false) => {
                wrong += 1;
                wrong_sure += usize::from(sure);
                notes.push(format!(
                    "wrong, confidence {:.2}, walking {:.0} %: {name}: {}",
                    o.confidence,
                    o.walking_share * 100.0,
                    o.note
                ));
            }
            None => {
                none += 1;
                notes.push(format!("not assigned: {name}: {}", o.note));
            }
        }
    }
    pb.finish_and_clear();
    for n in &notes {
        println!("{n}");
    }
    let takes = right + wrong + none;
    if takes == 0 {
        return Err(format!(
            "none of the {} motion files could be read",
            clips.len()
        ));
    }
    println!(
        "{takes} takes of {} s ({} noise, seed {}): {right} right ({:.1} %), {right_sure} of them at confidence ≥ {}; {wrong} wrong, {wrong_sure} of them at confidence ≥ {}; {none} not assigned; {prompted} asked to raise the right hand and knee",
        a.seconds,
        cfg.noise.describe(),
        cfg.seed,
        100.0 * right as f64 / takes.max(1) as f64,
        a.min_confidence,
        a.min_confidence
    );
    Ok(())
}
