//! Your humanoid character, driven live by your hardware.
//!
//! ```text
//! cargo run --release --example your_humanoid --features egui -- [SOURCE | SETUP.toml] [CHARACTER.glb] [SUBJECT]
//! ```
//!
//! `SOURCE` is a source URI (`cdp://…`, `nlink:///dev/ttyUSB0`, `replay://take.csv`; `sim://demo`, the
//! built-in walk through the simulator, by default) or a capture setup file saying which device id sits
//! where. `CHARACTER.glb` is any humanoid glTF whose bones the matcher knows (Mixamo, Rigify, Unreal, VRM,
//! the project's own `assets/rigs/humanoid.glb` by default); if it cannot be mapped, the warning names the
//! bones it could not find. `SUBJECT` is the subject the character follows: `subject` (the one a source URI
//! implies) by default, or a name from the setup file.

use bevy::prelude::*;
use bevy::world_serialization::WorldAssetRoot;
use std::path::PathBuf;
use wip_mocap::prelude::*;

/// The character's file name, inside the asset folder it was found in, and the subject it follows.
#[derive(Resource)]
struct Character {
    file: PathBuf,
    subject: String,
}

fn main() -> AppExit {
    let mut args = std::env::args().skip(1);
    let source = args.next().unwrap_or_else(|| "sim://demo".into());
    let default_character = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/humanoid.glb");
    let character = PathBuf::from(args.next().unwrap_or_else(|| default_character.into()));
    // A source URI implies one subject named `subject`; a setup file names its own.
    let subject = args.next().unwrap_or_else(|| "subject".into());
    let (Some(folder), Some(file)) = (character.parent(), character.file_name()) else {
        eprintln!("error: {} is not a file", character.display());
        return AppExit::error();
    };
    // The plugin opens the source and spawns its subjects (a setup file's, or the one a URI implies).
    let mocap = if source.ends_with(".toml") {
        match WipMocapPlugin::from_setup_file(&source) {
            Ok(plugin) => plugin,
            Err(e) => {
                eprintln!("error: {e}");
                return AppExit::error();
            }
        }
    } else {
        WipMocapPlugin::new().with_source(&source)
    };
    let file = file.into();
    App::new()
        .add_plugins(DefaultPlugins.set(AssetPlugin {
            file_path: folder.to_string_lossy().into_owned(),
            ..default()
        }))
        .add_plugins(mocap)
        .insert_resource(Character { file, subject })
        .add_systems(Startup, (stage, spawn_character))
        .run()
}

/// The character follows its subject by name, whenever the plugin has spawned it.
fn spawn_character(mut commands: Commands, assets: Res<AssetServer>, character: Res<Character>) {
    let scene = assets.load(GltfAssetLabel::Scene(0).from_asset(character.file.clone()));
    // The rig is read from the spawned scene; MocapRig::problem() says why, if it cannot move.
    let rig = MocapRig::following(character.subject.clone());
    commands.spawn((WorldAssetRoot(scene), rig));
}

/// A camera over the default 3 m anchor square, a light and a floor.
fn stage(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let centre = Vec3::new(1.0, 0.0, 1.0);
    commands.spawn((
        Camera3d::default(),
        Transform::from_xyz(4.5, 2.2, 6.0).looking_at(centre + Vec3::Y * 0.9, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight::default(),
        Transform::from_xyz(3.0, 6.0, 4.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(10.0, 10.0))),
        MeshMaterial3d(materials.add(Color::srgb(0.32, 0.34, 0.38))),
        Transform::from_translation(centre),
    ));
}
