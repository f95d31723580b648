//! An animal from a recorded take: `replay://` → the site tracker → a quadruped rig, with foot contacts,
//! foot locking and the gait phase.
//!
//! ```text
//! cargo run --release --example animal_take --features egui -- [TAKE.csv] [RIG.glb]
//! ```
//!
//! A take is a recording whose header names its sites — withers, head, then the front left, front right,
//! rear left and rear right feet — and its anchors; any names will do, the order is what counts. No setup
//! is needed. Without a take the example makes one: the project's procedural trot on the rig (the camel,
//! `assets/rigs/camel.glb`, by default), 60 s through the realistic noise model, anchors 10 m apart.

use bevy::prelude::*;
use bevy::world_serialization::WorldAssetRoot;
use std::path::{Path, PathBuf};
use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
use wip_mocap::animal::{QuadrupedSetup, retarget::QuadrupedRetargeter};
use wip_mocap::prelude::*;
use wip_mocap::sim::{NoiseModel, SimConfig};

/// What to replay, and the rig's file name inside its folder.
#[derive(Resource)]
struct Take(String, PathBuf);

fn main() -> AppExit {
    let mut args = std::env::args().skip(1);
    let take = args.next().map(PathBuf::from);
    let camel = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/camel.glb");
    let rig = PathBuf::from(args.next().unwrap_or_else(|| camel.into()));
    let (Some(folder), Some(file)) = (rig.parent(), rig.file_name()) else {
        return error_exit(format!("{} is not a file", rig.display()));
    };
    let take = match take.map_or_else(|| make_take(&rig), Ok) {
        Ok(t) => t,
        Err(e) => return error_exit(e),
    };
    App::new()
        .add_plugins(DefaultPlugins.set(AssetPlugin {
            file_path: folder.to_string_lossy().into_owned(),
            ..default()
        }))
        .add_plugins(WipMocapPlugin::new())
        .insert_resource(Take(format!("replay://{}", take.display()), file.into()))
        .add_systems(Startup, start)
        .run()
}

/// Opens the take (its header implies the setup), spawns the subject and the rig that follows it.
fn start(
    mut commands: Commands,
    mut devices: ResMut<UwbDevices>,
    assets: Res<AssetServer>,
    take: Res<Take>,
) {
    let Ok(source) = devices.add(&take.0).inspect_err(|e| error!("{e}")) else {
        return;
    };
    if let Some(replay) = devices.replay(source) {
        replay.set_looping(true);
    }
    // Geometry only: the site tracker places each tag from its ranges, whatever body wears it.
    let solver = SubjectSolver::Track(TrackerSettings::default());
    let subject = commands
        .spawn(MocapSubject::new(source, "subject").with_solver(solver))
        .id();
    let scene = assets.load(GltfAssetLabel::Scene(0).from_asset(take.1.clone()));
    commands.spawn((WorldAssetRoot(scene), MocapQuadruped::for_subject(subject)));
    commands.spawn((
        Camera3d::default(),
        Transform::from_xyz(5.0, 6.0, 18.0).looking_at(Vec3::new(5.0, 1.0, 5.0), Vec3::Y),
    ));
    commands.spawn(DirectionalLight::default());
}

fn error_exit(e: String) -> AppExit {
    eprintln!("error: {e}");
    AppExit::error()
}

/// A 60 s procedural trot on `rig`, simulated with realistic noise, written to the temporary directory.
fn make_take(rig: &Path) -> Result<PathBuf, String> {
    let bytes = std::fs::read(rig).map_err(|e| format!("{}: {e}", rig.display()))?;
    let skeleton = wip_mocap::rig::RigSkeleton::from_gltf(&bytes, &rig.display().to_string())
        .map_err(|e| e.to_string())?;
    let retargeter = QuadrupedRetargeter::new(skeleton).map_err(|e| e.to_string())?;
    let mut clip = procedural_clip(&retargeter, ProceduralGait::Trot, 60.0, 30.0);
    let anchors = Anchors::square(10.0);
    clip.center_at(anchors.centroid().x, anchors.centroid().z);
    let cfg = SimConfig {
        layout: QuadrupedSetup::for_clip(&clip, "quadruped")?.layout,
        anchors,
        noise: NoiseModel::parse("realistic")?,
        seed: 7,
    };
    let path = std::env::temp_dir().join("wip_mocap-trot-take.csv");
    wip_mocap::recording::write_simulated(&path, &clip, &cfg, &[])?;
    Ok(path)
}
