//! `wip-mocap simulate`: motion → a recording of simulated ranges.

use clap::Args;
use std::path::PathBuf;
use wip_mocap::motion::load_clip;
use wip_mocap::pwd::node_names;
use wip_mocap::recording::RecordingWriter;
use wip_mocap::sim::simulate;

use crate::args::{ConversionArgs, SetupArgs, bar, clip_options, demo_clip, setup};

#[derive(Args)]
pub(crate) struct SimulateArgs {
    /// A BVH file; the built-in demo walk when absent.
    #[arg(long)]
    pub(crate) motion: Option<PathBuf>,
    /// Output recording (CSV).
    #[arg(long)]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) conv: ConversionArgs,
    #[command(flatten)]
    pub(crate) setup: SetupArgs,
}

pub(crate) fn run_simulate(a: SimulateArgs) -> Result<(), String> {
    let opts = clip_options(&a.conv)?;
    let cfg = setup(&a.setup)?;
    let clip = match &a.motion {
        None => demo_clip(&opts),
        Some(p) => load_clip(p, &opts).map_err(|e| e.to_string())?,
    };
    // The same placement and simulator settings as `eval`'s (`--area` included).
    let clip = cfg.place(&clip);
    let samples = simulate(&clip, &cfg.sim_config());
    let nodes = node_names(&cfg.layout.site_names(), &cfg.anchors);
    let file = std::fs::File::create(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let meta = vec![
        (
            "source".to_string(),
            format!("wip-mocap simulate {}", clip.source),
        ),
        ("noise".to_string(), cfg.noise.name().to_string()),
        ("seed".to_string(), cfg.seed.to_string()),
        ("layout".to_string(), cfg.layout.name.clone()),
    ];
    let io = |e: std::io::Error| format!("{}: {e}", a.out.display());
    let mut w = RecordingWriter::new(
        std::io::BufWriter::new(file),
        nodes,
        cfg.layout.sites.len(),
        Some(&cfg.anchors),
        &meta,
    )
    .map_err(io)?;
    let pb = bar(samples.len(), "samples");
    for (k, s) in samples.iter().enumerate() {
        w.write(s).map_err(io)?;
        if k % 10_000 == 0 {
            pb.set_position(k as u64);
        }
    }
    w.finish().map_err(io)?;
    pb.finish_and_clear();
    eprintln!(
        "wrote {} samples ({:.1} s, {} noise) to {}",
        samples.len(),
        clip.seconds(),
        cfg.noise.name(),
        a.out.display()
    );
    Ok(())
}
