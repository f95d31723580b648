//! `wip-mocap dataset build`: a BVH tree → one `.npz` for training.

use std::path::Path;
use wip_mocap::motion::dataset::build_dataset;

use crate::args::{ConversionArgs, bar, clip_options, parse_split};

pub(crate) fn run_dataset(
    motion: &Path,
    out: &Path,
    conv: &ConversionArgs,
    split: &str,
    seed: u64,
) -> Result<(), String> {
    let opts = clip_options(conv)?;
    let val = parse_split(split)?;
    let pb = bar(0, "files");
    let summary = build_dataset(motion, out, &opts, val, seed, |k, n| {
        pb.set_length(n as u64);
        pb.set_position(k as u64);
    })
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
