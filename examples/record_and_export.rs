//! Record a take from a running app, then export it: the rig with the motion as an animated glTF, and BVH.
//!
//! ```text
//! cargo run --release --example record_and_export -- [SOURCE] [SECONDS] [OUT_DIR] [RIG.glb]
//! ```
//!
//! Headless: `SOURCE` (`sim://demo`) feeds a subject for `SECONDS` (5), recorded to `OUT_DIR/take.csv`
//! (the temporary directory); `TakeExport` then has WiP-H solve the take again with fixed-lag smoothing (it
//! is complete: a pose may wait for the frames after it) onto `RIG.glb` (the humanoid): `take.glb` and
//! `take.bvh`.

use bevy::prelude::*;
use std::path::PathBuf;
use wip_mocap::prelude::*;

/// How long to record, and where.
#[derive(Resource)]
struct Plan {
    seconds: f64,
    out: PathBuf,
    rig: PathBuf,
}

fn main() -> AppExit {
    let mut args = std::env::args().skip(1);
    let source = args.next().unwrap_or_else(|| "sim://demo".into());
    let seconds = args.next().and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let out = args.next().map_or_else(std::env::temp_dir, PathBuf::from);
    let humanoid = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/humanoid.glb");
    let rig = args.next().unwrap_or_else(|| humanoid.into()).into();
    let mocap = WipMocapPlugin::new().with_source(&source).build();
    App::new()
        .add_plugins((MinimalPlugins, AssetPlugin::default(), TransformPlugin))
        .add_plugins(mocap.disable::<MocapGizmosPlugin>()) // no renderer to draw with
        .insert_resource(Plan { seconds, out, rig })
        .add_systems(Update, record_then_export)
        .run()
}

/// Starts recording the first subject's source, and after `seconds` stops and exports the take.
fn record_then_export(
    subjects: Query<&MocapSubject>,
    mut devices: ResMut<UwbDevices>,
    plan: Res<Plan>,
    time: Res<Time>,
    mut started: Local<Option<(SourceId, f64)>>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(subject) = subjects.iter().next() else {
        return;
    };
    let source = subject.sources[0];
    let Some((_, since)) = *started else {
        let take = plan.out.join("take.csv");
        match devices.start_recording(source, &subject.setup_subject, &take) {
            Ok(()) => *started = Some((source, time.elapsed_secs_f64())),
            Err(e) => _ = exit.write(fail(e.to_string())),
        }
        return;
    };
    if time.elapsed_secs_f64() - since < plan.seconds {
        return;
    }
    let result = match devices.stop_recording(source) {
        Some(Ok((take, samples))) => {
            println!("recorded {samples} ranges to {}", take.display());
            export(&take, &plan)
        }
        Some(Err(e)) => Err(e.to_string()),
        None => Err("the recording had stopped".into()),
    };
    exit.write(result.map_or_else(fail, |()| AppExit::Success));
}

/// The take through WiP-H (fixed-lag) onto the rig, as `take.glb` and `take.bvh` beside it.
fn export(take: &std::path::Path, plan: &Plan) -> Result<(), String> {
    let rig = std::fs::read(&plan.rig).map_err(|e| format!("{}: {e}", plan.rig.display()))?;
    let export = TakeExport::start(take, Some((rig, plan.rig.display().to_string())));
    let (glb, bvh) = export.outputs();
    let (glb, bvh) = (glb.display().to_string(), bvh.display().to_string());
    let done = export.wait().map_err(|e| e.to_string())?;
    println!("wrote {glb} and {bvh}: {} frames", done.report.frames);
    Ok(())
}

fn fail(why: String) -> AppExit {
    eprintln!("error: {why}");
    AppExit::error()
}
