//! Field replay: an animal recording replayed onto the project's camel-like rig, with foot contacts and
//! gait phase shown.
//!
//! ```text
//! cargo run --release --example field_replay --features egui
//! cargo run --release --example field_replay --features egui -- --recording camel.csv --solver wip-si
//! ```
//!
//! Without `--recording` it first makes one: the project's procedural trot on the camel rig
//! ([`wip_mocap::animal::procedural`]), 60 s round a circle, measured by the simulator with the
//! `realistic` noise model (dropouts, NLoS through the body, outliers) between six tags — withers, head,
//! four feet — and three anchors 10 m apart, written in the recording format to the system's temporary
//! directory. The replay then goes through the plugin like any field recording: `replay://` source →
//! subject (the geometric solver by default, `--solver wip-si` for the shape-invariant model) →
//! `MocapQuadruped` (contacts, foot locking, gait phase, quadruped IK). A recording given with
//! `--recording` must name its tags after the camel rig's joints (as the generated one does).
//!
//! `--frames N --screenshot PATH` renders N frames, saves the last one and exits.

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, save_to_disk};
use bevy::world_serialization::WorldAssetRoot;
use bevy_egui::{EguiContexts, EguiPrimaryContextPass, egui};
use std::path::PathBuf;
use wip_mocap::animal::FEET;
use wip_mocap::animal::QuadrupedSetup;
use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
use wip_mocap::animal::retarget::QuadrupedRetargeter;
use wip_mocap::bevy::{
    MocapGait, MocapQuadruped, MocapSubject, MocapSubjectStatus, SubjectSolver, UwbDevices,
    WipMocapPlugin,
};
use wip_mocap::device::setup::CaptureSetup;
use wip_mocap::recording::write_simulated;
use wip_mocap::rig::RigSkeleton;
use wip_mocap::sim::{NoiseModel, SimConfig};
use wip_mocap::skeleton::Anchors;

const RIG_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/camel.glb");

#[derive(Resource, Clone, Debug)]
struct Options {
    recording: Option<PathBuf>,
    solver: String,
    frames: Option<u64>,
    screenshot: Option<PathBuf>,
}

fn parse_args() -> Result<Options, String> {
    let mut o = Options {
        recording: None,
        solver: "mds".into(),
        frames: None,
        screenshot: None,
    };
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--recording" => o.recording = Some(value("--recording")?.into()),
            "--solver" => {
                o.solver = value("--solver")?;
                if o.solver != "mds" && o.solver != "wip-si" {
                    return Err(format!(
                        "--solver must be mds or wip-si, got `{}`",
                        o.solver
                    ));
                }
            }
            "--frames" => {
                let v = value("--frames")?;
                o.frames = Some(
                    v.parse()
                        .map_err(|_| format!("--frames: `{v}` is not a count"))?,
                );
            }
            "--screenshot" => o.screenshot = Some(value("--screenshot")?.into()),
            "--help" | "-h" => {
                println!(
                    "field_replay [--recording FILE.csv] [--solver mds|wip-si] [--frames N --screenshot PATH]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    Ok(o)
}

/// The anchors of the generated field recording: 10 m apart, a camel needs room.
fn anchors() -> Anchors {
    Anchors::square(10.0)
}

/// Makes the project's own field recording: a procedural camel trot through the realistic simulator.
fn make_recording(rt: &QuadrupedRetargeter, setup: &QuadrupedSetup) -> Result<PathBuf, String> {
    let mut clip = procedural_clip(rt, ProceduralGait::Trot, 60.0, 30.0);
    let c = anchors().centroid();
    clip.center_at(c.x, c.z);
    let cfg = SimConfig {
        layout: setup.layout.clone(),
        anchors: anchors(),
        noise: NoiseModel::parse("realistic")?,
        seed: 7,
    };
    let path = std::env::temp_dir().join("wip_mocap-camel-trot.csv");
    let source = "wip_mocap field_replay: procedural camel trot, realistic noise";
    write_simulated(&path, &clip, &cfg, &[("source".into(), source.into())])?;
    Ok(path)
}

fn main() -> AppExit {
    let opts = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return AppExit::error();
        }
    };
    App::new()
        .add_plugins(
            DefaultPlugins
                .set(WindowPlugin {
                    primary_window: Some(Window {
                        title: "wip_mocap — field replay".into(),
                        resolution: (1280u32, 720u32).into(),
                        ..default()
                    }),
                    ..default()
                })
                .set(AssetPlugin {
                    file_path: concat!(env!("CARGO_MANIFEST_DIR"), "/assets").into(),
                    ..default()
                }),
        )
        .add_plugins(WipMocapPlugin::new())
        .insert_resource(opts)
        .add_systems(Startup, setup)
        .add_systems(Update, (follow_camera, draw_contacts))
        .add_systems(EguiPrimaryContextPass, gait_panel)
        .add_systems(Last, automation)
        .run()
}

#[derive(Resource)]
struct Replay {
    rig: Entity,
    subject: Entity,
    source: String,
    source_id: wip_mocap::bevy::SourceId,
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    assets: Res<AssetServer>,
    opts: Res<Options>,
    mut devices: ResMut<UwbDevices>,
    mut exit: MessageWriter<AppExit>,
) {
    let fail = |e: String, exit: &mut MessageWriter<AppExit>| {
        error!("{e}");
        exit.write(AppExit::error());
    };
    let bytes = match std::fs::read(RIG_PATH) {
        Ok(b) => b,
        Err(e) => return fail(format!("{RIG_PATH}: {e}"), &mut exit),
    };
    let rt = match RigSkeleton::from_gltf(&bytes, "camel.glb")
        .map_err(|e| e.to_string())
        .and_then(|sk| QuadrupedRetargeter::new(sk).map_err(String::from))
    {
        Ok(r) => r,
        Err(e) => return fail(e, &mut exit),
    };
    let setup = match QuadrupedSetup::for_rig(&rt, "quadruped") {
        Ok(s) => s,
        Err(e) => return fail(e.to_string(), &mut exit),
    };
    let path = match opts.recording.clone() {
        Some(p) => p,
        None => match make_recording(&rt, &setup) {
            Ok(p) => p,
            Err(e) => return fail(e, &mut exit),
        },
    };
    let uri = format!("replay://{}", path.display());
    let source = match devices
        .add_with_setup(&uri, CaptureSetup::by_name(setup.layout.clone(), anchors()))
    {
        Ok(s) => s,
        Err(e) => return fail(e.to_string(), &mut exit),
    };
    let solver = if opts.solver == "wip-si" {
        SubjectSolver::BuiltinWipSi
    } else {
        SubjectSolver::Mds
    };
    // A field take loops, and the panel pauses, seeks and changes its speed.
    if let Some(control) = devices.replay(source) {
        control.set_looping(true);
    }
    let subject = commands
        .spawn((
            Name::new("camel"),
            MocapSubject::new(source, "subject").with_solver(solver),
        ))
        .id();
    let rig = match MocapQuadruped::from_gltf(subject, &bytes, "camel.glb") {
        Ok(r) => r,
        Err(e) => return fail(e.to_string(), &mut exit),
    };
    let scene = assets.load(GltfAssetLabel::Scene(0).from_asset("rigs/camel.glb"));
    let rig = commands.spawn((WorldAssetRoot(scene), rig)).id();
    commands.insert_resource(Replay {
        rig,
        subject,
        source: uri,
        source_id: source,
    });
    let c = anchors().centroid().as_vec3();
    commands.spawn((
        Camera3d::default(),
        Transform::from_translation(c + Vec3::new(0.0, 5.0, 11.0)).looking_at(c, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 9000.0,
            ..default()
        },
        Transform::from_xyz(3.0, 8.0, 4.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.insert_resource(GlobalAmbientLight {
        brightness: 400.0,
        ..default()
    });
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(16.0, 16.0))),
        MeshMaterial3d(materials.add(Color::srgb(0.76, 0.66, 0.48))),
        Transform::from_translation(Vec3::new(c.x, 0.0, c.z)),
    ));
}

/// Keeps the camel in view: the camera looks at the rig's withers target from a fixed offset.
fn follow_camera(
    replay: Option<Res<Replay>>,
    gaits: Query<&MocapGait>,
    mut cams: Query<&mut Transform, With<Camera3d>>,
) {
    let Some(r) = replay else { return };
    let Some(t) = gaits.get(r.rig).ok().and_then(|g| g.targets) else {
        return;
    };
    for mut cam in &mut cams {
        let goal = Transform::from_translation(t.withers + Vec3::new(0.0, 3.0, 9.0))
            .looking_at(t.withers - Vec3::Y * 0.8, Vec3::Y);
        cam.translation = cam.translation.lerp(goal.translation, 0.05);
        cam.rotation = cam.rotation.slerp(goal.rotation, 0.05);
    }
}

/// Feet targets as rings: green while planted, grey while swinging.
fn draw_contacts(replay: Option<Res<Replay>>, gaits: Query<&MocapGait>, mut gizmos: Gizmos) {
    let Some(r) = replay else { return };
    let Ok(g) = gaits.get(r.rig) else { return };
    let Some(t) = g.targets else { return };
    for (k, foot) in t.feet.iter().enumerate() {
        let color = if g.contacts[k] {
            Color::srgb(0.1, 0.9, 0.2)
        } else {
            Color::srgb(0.5, 0.5, 0.5)
        };
        gizmos.circle(
            Isometry3d::new(
                Vec3::new(foot.x, 0.01, foot.z),
                Quat::from_rotation_x(std::f32::consts::FRAC_PI_2),
            ),
            0.15,
            color,
        );
    }
}

fn gait_panel(
    mut contexts: EguiContexts,
    replay: Option<Res<Replay>>,
    mut rigs: Query<(&mut MocapQuadruped, &MocapGait)>,
    statuses: Query<&MocapSubjectStatus>,
    devices: Res<UwbDevices>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let Some(r) = replay else { return Ok(()) };
    let Ok((mut q, g)) = rigs.get_mut(r.rig) else {
        return Ok(());
    };
    egui::Window::new("Gait")
        .default_pos([980.0, 8.0])
        .show(ctx, |ui| {
            ui.label(&r.source);
            if let Ok(s) = statuses.get(r.subject) {
                ui.label(format!(
                    "solver {}  frames {}  failed {}",
                    s.solver, s.frames_submitted, s.frames_failed
                ));
            }
            if let Some(c) = devices.replay(r.source_id) {
                ui.horizontal(|ui| {
                    let paused = c.is_paused();
                    if ui.button(if paused { "play" } else { "pause" }).clicked() {
                        c.set_paused(!paused);
                    }
                    if ui.button("-5 s").clicked() {
                        c.seek((c.position_s() - 5.0).max(0.0));
                    }
                    if ui.button("+5 s").clicked() {
                        c.seek(c.position_s() + 5.0);
                    }
                    let mut looping = c.is_looping();
                    if ui.checkbox(&mut looping, "loop").changed() {
                        c.set_looping(looping);
                    }
                });
                let mut speed = c.speed().unwrap_or(1.0);
                if ui
                    .add(egui::Slider::new(&mut speed, 0.25..=4.0).text("speed"))
                    .changed()
                {
                    c.set_speed(speed);
                }
                ui.label(format!("{:.1} / {:.1} s", c.position_s(), c.duration_s()));
            }
            ui.separator();
            for (k, name) in FEET.iter().enumerate() {
                ui.horizontal(|ui| {
                    let (text, color) = if g.contacts[k] {
                        ("planted", egui::Color32::from_rgb(30, 200, 60))
                    } else {
                        ("swing", egui::Color32::GRAY)
                    };
                    ui.colored_label(
                        color,
                        format!("{name:<12} {text:<8} strikes {}", g.strikes[k]),
                    );
                });
            }
            ui.separator();
            match g.phase {
                Some(p) => {
                    ui.add(egui::ProgressBar::new(p as f32).text(format!("phase {p:.2}")));
                }
                None => {
                    ui.label("phase: waiting for strikes");
                }
            }
            ui.label(format!(
                "period {}",
                g.period_s.map_or("—".to_string(), |p| format!("{p:.2} s"))
            ));
            ui.label(format!("pattern: {}", g.pattern.describe()));
            ui.checkbox(&mut q.lock_feet, "lock planted feet");
        });
    Ok(())
}

fn automation(
    mut commands: Commands,
    opts: Res<Options>,
    mut frame: Local<u64>,
    mut exit: MessageWriter<AppExit>,
) {
    let Some(n) = opts.frames else { return };
    *frame += 1;
    if *frame == n
        && let Some(path) = &opts.screenshot
    {
        commands
            .spawn(Screenshot::primary_window())
            .observe(save_to_disk(path.clone()));
    }
    let done = match &opts.screenshot {
        Some(p) => *frame > n && p.exists(),
        None => *frame >= n,
    };
    if done || *frame > n + 600 {
        exit.write(if done {
            AppExit::Success
        } else {
            AppExit::error()
        });
    }
}
