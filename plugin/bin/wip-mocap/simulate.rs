//! `wip-mocap simulate`: motion → a recording of simulated ranges.

use clap::Args;
use std::path::PathBuf;
use wip_mocap::motion::load_clip;
use wip_mocap::recording::write_simulated;

use crate::args::{ConversionArgs, SetupArgs, clip_options, demo_clip, setup};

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
    let meta = vec![
        (
            "source".to_string(),
            format!("wip-mocap simulate {}", clip.source),
        ),
        ("noise".to_string(), cfg.noise.describe()),
        ("seed".to_string(), cfg.seed.to_string()),
        ("layout".to_string(), cfg.layout.name.clone()),
    ];
    let samples = write_simulated(&a.out, &clip, &cfg.sim_config(), &meta)?;
    eprintln!(
        "wrote {} samples ({:.1} s, {} noise) to {}",
        samples,
        clip.seconds(),
        cfg.noise.describe(),
        a.out.display()
    );
    Ok(())
}
