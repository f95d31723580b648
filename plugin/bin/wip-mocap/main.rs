//! `wip-mocap`: the command-line tool over the engine-agnostic core.
//!
//! - `eval`: motion → simulated UWB → solver → metrics (table, and JSON with `--json`).
//! - `simulate`: motion → a recording of simulated ranges.
//! - `dataset build`: a BVH tree → one `.npz` for training.
//! - `demo`: writes the built-in demo motion as BVH.
//! - `record`: any source URI to a recording; `devices`: what UWB hardware answers.
//! - `rigs`: writes the project's own glTF rigs (humanoid, camel, donkey).
//! - `drive`: motion → simulated UWB → solver → retargeting + IK on a glTF rig → an animated `.glb`.
//! - `survey`: the anchors' positions from their ranges to each other, into a capture setup.
//! - `assign`: which tag sits on which body site, from a few seconds of movement, into a capture setup.
//! - `stream`: a live source → a solver → VMC and VRChat OSC trackers over UDP.
//! - `check`: a standing check that the tags sit where the capture setup says.
//! - `bench`: WiP runtime latency and throughput per backend (median, p99, batched subject-frames/s).
//!
//! Without `--motion`, `eval` and `simulate` use the built-in demo walk, so the tool works with no set-up.

mod args;
mod assign;
mod bench;
mod check;
mod dataset;
mod devices;
mod drive;
mod eval;
mod read_source;
mod record;
mod rigs;
mod simulate;
mod stream;
mod survey;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use wip_mocap::motion::demo::demo_bvh;

use crate::args::ConversionArgs;
use crate::assign::{AssignArgs, run_assign};
use crate::bench::{BenchArgs, run_bench};
use crate::check::{CheckArgs, run_check};
use crate::dataset::run_dataset;
use crate::devices::run_devices;
use crate::drive::{DriveArgs, run_drive};
use crate::eval::{EvalArgs, run_eval};
use crate::record::run_record;
use crate::rigs::run_rigs;
use crate::simulate::{SimulateArgs, run_simulate};
use crate::stream::{StreamArgs, run_stream};
use crate::survey::{SurveyArgs, run_survey};

#[derive(Parser)]
#[command(
    name = "wip-mocap",
    version,
    about = "Motion capture from UWB pairwise distances"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate UWB ranges for motion, reconstruct it with a solver and report the metrics.
    Eval(EvalArgs),
    /// Simulate UWB ranges for a motion and write them as a recording (CSV).
    Simulate(SimulateArgs),
    /// Build training datasets.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Record a UWB source (cdp://, nlink://, serial://, replay://, sim://) to a recording (CSV).
    Record {
        /// Source URI, e.g. `cdp://239.255.76.67:7667?iface=192.168.1.10` or `sim://demo?noise=realistic`.
        #[arg(long)]
        source: String,
        /// Capture setup (TOML, see `assets/config/setup.example.toml`) mapping device ids to sites and
        /// anchors; without it raw device ids are recorded.
        #[arg(long)]
        setup: Option<PathBuf>,
        /// Output recording.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        /// Stop after this many samples.
        #[arg(long)]
        samples: Option<u64>,
        /// Replace `--out` if it exists (without it an existing recording is never overwritten).
        #[arg(long)]
        force: bool,
    },
    /// List serial ports and what answers on them, and listen for CDP on the default multicast group.
    Devices {
        /// Seconds to listen on each port and baud rate.
        #[arg(long, default_value_t = 0.5)]
        listen: f64,
    },
    /// Benchmark the WiP runtime: step latency (median, p99) for one subject and batched throughput.
    Bench(BenchArgs),
    /// Drive a humanoid glTF rig with a motion: simulated UWB → solver → retargeting with limb IK; writes
    /// the rig with the result as a glTF animation and a report.
    Drive(DriveArgs),
    /// Check, from a few seconds of standing still, that the tags sit where the capture setup says (a
    /// swapped pair, a tag off its place, a loose tag, a dead link); or, with `--simulate`, measure it.
    Check(CheckArgs),
    /// Stream a live source's poses out as VMC (VTuber tools, engines) and VRChat OSC trackers, printing
    /// the send rate and the source's health while it runs.
    Stream(StreamArgs),
    /// Survey the anchors from the ranges they measure to each other and write their positions into a
    /// capture setup (or, with `--simulate`, measure how well that works).
    Survey(SurveyArgs),
    /// Decide which tag sits on which body site from a few seconds of movement and write it into a
    /// capture setup (or, with `--simulate`, measure how often that is right).
    Assign(AssignArgs),
    /// Write the project's own skinned glTF rigs (humanoid, camel, donkey) as .glb files.
    Rigs {
        /// Output directory.
        #[arg(long, default_value = "assets/rigs")]
        out: PathBuf,
        /// Also write the humanoid named as other tools name their rigs (Mixamo with a namespace, Rigify,
        /// Unreal Mannequin, VRM 0.x and 1.0), to check a pipeline's bone mapping.
        #[arg(long)]
        conventions: bool,
    },
    /// Write the built-in demo motion (a procedural walk) as a BVH file.
    Demo {
        /// Output BVH file.
        #[arg(long)]
        out: PathBuf,
        /// Duration in seconds.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
    },
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Convert a tree of BVH files into one .npz: SMPL-24 joint positions of people, or the sensor sites of
    /// an animal (`--layout quadruped`).
    Build {
        /// A BVH file or a directory searched recursively.
        #[arg(long)]
        motion: PathBuf,
        /// Output .npz file.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        conv: ConversionArgs,
        /// Validation share, as `val=0.1`.
        #[arg(long, default_value = "val=0.1")]
        split: String,
        /// Seed of the split.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Animal clips: keep the sites of this quadruped layout (`quadruped`: withers, head, four feet),
        /// found on each file's own skeleton, instead of mapping a person onto SMPL-24.
        #[arg(long)]
        layout: Option<String>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Eval(a) => run_eval(a),
        Command::Simulate(a) => run_simulate(a),
        Command::Dataset {
            command:
                DatasetCommand::Build {
                    motion,
                    out,
                    conv,
                    split,
                    seed,
                    layout,
                },
        } => run_dataset(&motion, &out, &conv, &split, seed, layout.as_deref()),
        Command::Record {
            source,
            setup,
            out,
            seconds,
            samples,
            force,
        } => run_record(&source, setup.as_deref(), &out, seconds, samples, force),
        Command::Devices { listen } => run_devices(listen),
        Command::Bench(a) => run_bench(a),
        Command::Rigs { out, conventions } => run_rigs(&out, conventions),
        Command::Survey(a) => run_survey(a),
        Command::Stream(a) => run_stream(a),
        Command::Check(a) => run_check(a),
        Command::Assign(a) => run_assign(a),
        Command::Drive(a) => run_drive(a),
        Command::Demo { out, seconds } => {
            if !(seconds > 0.0 && seconds.is_finite()) {
                Err(format!("--seconds must be positive, got {seconds}"))
            } else {
                demo_bvh(seconds)
                    .write(&out)
                    .map_err(|e| e.to_string())
                    .map(|_| eprintln!("wrote {} ({seconds} s of demo walk)", out.display()))
            }
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
