//! `wip-mocap dataset build`: a BVH tree → one `.npz` for training.

use std::path::Path;
use wip_mocap::animal::{QuadrupedExtras, QuadrupedSetup};
use wip_mocap::motion::MotionError;
use wip_mocap::motion::dataset::{DatasetClip, DatasetNodes, build_dataset, build_dataset_of};

use crate::args::{ConversionArgs, animal_clip, bar, clip_options, parse_split};

pub(crate) fn run_dataset(
    motion: &Path,
    out: &Path,
    conv: &ConversionArgs,
    split: &str,
    seed: u64,
    layout: Option<&str>,
) -> Result<(), String> {
    let val = parse_split(split)?;
    let pb = bar(0, "files");
    let progress = |k: usize, n: usize| {
        pb.set_length(n as u64);
        pb.set_position(k as u64);
    };
    let summary = match layout {
        None => build_dataset(motion, out, &clip_options(conv)?, val, seed, progress),
        Some(layout) => {
            let roles = QuadrupedExtras::parse(layout)
                .map_err(|e| {
                    format!("--layout: {e}; people are converted to SMPL-24 without --layout")
                })?
                .site_roles();
            // Each file's sites, found on its own skeleton, in the layout's order.
            let convert = |f: &Path| -> Result<DatasetClip, MotionError> {
                let invalid = |m: String| MotionError::Invalid(format!("{}: {m}", f.display()));
                let clip = animal_clip(f, conv).map_err(invalid)?;
                let setup =
                    QuadrupedSetup::for_clip(&clip, layout).map_err(|e| invalid(e.to_string()))?;
                let sites = setup.layout.site_joints();
                let positions = (0..clip.frame_count())
                    .flat_map(|t| sites.iter().map(|&j| clip.frame(t)[j]).collect::<Vec<_>>())
                    .collect();
                Ok(DatasetClip {
                    name: clip.name.clone(),
                    family: String::new(),
                    positions,
                })
            };
            let nodes = DatasetNodes::sites(layout, roles);
            build_dataset_of(motion, out, &nodes, conv.fps, val, seed, convert, progress)
        }
    }
    .map_err(|e| e.to_string())?;
    pb.finish_and_clear();
    for s in &summary.skipped {
        eprintln!("warning: skipped {s}");
    }
    if !summary.skipped.is_empty() {
        eprintln!("skipped {} files", summary.skipped.len());
    }
    eprintln!(
        "wrote {}: {} clips ({} val), {} frames ({:.1} min at {} fps)",
        out.display(),
        summary.clips,
        summary.val_clips,
        summary.frames,
        summary.frames as f64 / conv.fps / 60.0,
        conv.fps
    );
    Ok(())
}
