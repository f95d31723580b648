//! Live puppeteering: the project's humanoid driven live by UWB, with egui panels.
//!
//! ```text
//! cargo run --release --example puppet --features egui                 # the simulator, built-in walk
//! cargo run --release --example puppet --features egui -- --rig-file assets/config/setup.example.toml
//! cargo run --release --example puppet --features egui -- --frames 120 --screenshot shot.png
//! ```
//!
//! With no hardware it runs on the simulator: the project's own demo walk, looping, with the noise model
//! chosen in the panel; the panel then also shows the error against the truth. With `--rig-file` it opens
//! that setup file's sources (serial, UDP, replays) and drives its first subject. The panels: devices (from
//! `MocapUiPlugin`), and "Puppet": solver (built-in WiP-H or MDS), noise, record (the live stream, to a
//! recording file, until stopped) and replay (that file as a source), metrics against the truth, and frame timing.
//!
//! For automation, `--frames N --screenshot PATH` renders N frames, saves the last one as PNG, prints the
//! frame timing (median frame time and the share spent in the mocap systems) and exits.

use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, save_to_disk};
use bevy::world_serialization::WorldAssetRoot;
use bevy_egui::{EguiContexts, EguiPrimaryContextPass, egui};
use std::path::PathBuf;
use std::time::Instant;
use wip_mocap::bevy::{
    MocapPose, MocapRig, MocapSubject, MocapSubjectStatus, MocapSystems, SourceId, SubjectSolver,
    UwbDevices, WipMocapPlugin,
};
use wip_mocap::motion::{Clip, ClipOptions, clip_from_bvh, demo::demo_bvh};
use wip_mocap::sim::{NoiseModel, SimConfig};
use wip_mocap::skeleton::{Anchors, SensorLayout};

/// Command-line options.
#[derive(Resource, Clone, Debug, Default)]
struct Options {
    frames: Option<u64>,
    screenshot: Option<PathBuf>,
    rig_file: Option<PathBuf>,
}

fn parse_args() -> Result<Options, String> {
    let mut o = Options::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--frames" => {
                let v = value("--frames")?;
                o.frames = Some(
                    v.parse()
                        .map_err(|_| format!("--frames: `{v}` is not a count"))?,
                );
            }
            "--screenshot" => o.screenshot = Some(value("--screenshot")?.into()),
            "--rig-file" => o.rig_file = Some(value("--rig-file")?.into()),
            "--help" | "-h" => {
                println!("puppet [--rig-file RIG.toml] [--frames N --screenshot PATH]");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}` (try --help)")),
        }
    }
    if o.screenshot.is_some() && o.frames.is_none() {
        return Err("--screenshot needs --frames N".into());
    }
    Ok(o)
}

/// The simulated take: the motion, its setup and the source playing it.
#[derive(Resource)]
struct Simulated {
    clip: Clip,
    noise: String,
    source: SourceId,
    /// The take the last "Stop recording" press closed.
    recorded: Option<PathBuf>,
}

/// The puppet's subject and rig root.
#[derive(Resource)]
struct Puppet {
    subject: Entity,
    rig: Entity,
    solver: &'static str,
}

/// Frame timing: whole frames and the mocap systems' share.
#[derive(Resource, Default)]
struct Timing {
    frame_ms: Vec<f64>,
    mocap_ms: Vec<f64>,
    mark: Option<Instant>,
    this_frame_ms: f64,
    errors_cm: std::collections::VecDeque<f64>,
}

const RIG_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/humanoid.glb");

fn sim_config(noise: &str) -> SimConfig {
    SimConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        noise: NoiseModel::parse(noise).expect("a known noise model"),
        seed: 0,
    }
}

fn main() -> AppExit {
    let opts = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return AppExit::error();
        }
    };
    let mocap = match &opts.rig_file {
        Some(path) => match WipMocapPlugin::from_setup_file(path) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("error: {e}");
                return AppExit::error();
            }
        },
        None => WipMocapPlugin::new(),
    };
    App::new()
        .add_plugins(
            DefaultPlugins
                .set(WindowPlugin {
                    primary_window: Some(Window {
                        title: "wip_mocap — puppet".into(),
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
        .add_plugins(mocap)
        .insert_resource(opts)
        .insert_resource(Timing::default())
        .add_systems(Startup, setup)
        .add_systems(
            PreUpdate,
            (
                mark_start.before(MocapSystems::ReadDevices),
                mark_stop_pre.after(MocapSystems::Reconstruct),
            ),
        )
        .add_systems(
            PostUpdate,
            (
                mark_start.before(MocapSystems::SolveIk),
                mark_stop_post.after(MocapSystems::SolveIk),
            ),
        )
        .add_systems(Update, (bind_hardware_subject, loop_simulation, measure))
        .add_systems(EguiPrimaryContextPass, puppet_panel)
        .add_systems(Last, automation)
        .run()
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    assets: Res<AssetServer>,
    opts: Res<Options>,
    devices: Option<ResMut<UwbDevices>>,
) {
    let anchors = Anchors::square(3.0);
    let c = anchors.centroid().as_vec3();
    commands.spawn((
        Camera3d::default(),
        Transform::from_translation(c + Vec3::new(3.2, 2.2, 5.2))
            .looking_at(c + Vec3::Y * 0.8, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 9000.0,
            shadow_maps_enabled: false,
            ..default()
        },
        Transform::from_xyz(3.0, 6.0, 4.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.insert_resource(GlobalAmbientLight {
        brightness: 400.0,
        ..default()
    });
    commands.spawn((
        Mesh3d(meshes.add(Plane3d::default().mesh().size(8.0, 8.0))),
        MeshMaterial3d(materials.add(Color::srgb(0.32, 0.34, 0.38))),
        Transform::from_translation(Vec3::new(c.x, 0.0, c.z)),
    ));
    for &p in &anchors.positions {
        commands.spawn((
            Mesh3d(meshes.add(Cuboid::new(0.08, 0.15, 0.08))),
            MeshMaterial3d(materials.add(Color::srgb(0.95, 0.75, 0.1))),
            Transform::from_translation(p.as_vec3() + Vec3::Y * 0.075),
        ));
    }
    let bytes = match std::fs::read(RIG_PATH) {
        Ok(b) => b,
        Err(e) => {
            error!("{RIG_PATH}: {e}");
            return;
        }
    };
    let scene = assets.load(GltfAssetLabel::Scene(0).from_asset("rigs/humanoid.glb"));
    // Hardware: the setup file's first subject is bound once the plugin has spawned it.
    let subject = if opts.rig_file.is_none() {
        let clip = clip_from_bvh(&demo_bvh(60.0), "demo", "<demo>", &ClipOptions::default())
            .expect("the demo motion converts");
        let Some(mut devices) = devices else { return };
        let noise = "paper".to_string();
        let source = devices.add_simulated(&clip, &sim_config(&noise));
        let mut placed = clip.clone();
        let a = anchors.centroid();
        placed.center_at(a.x, a.z);
        commands.insert_resource(Simulated {
            clip: placed,
            noise,
            source,
            recorded: None,
        });
        commands
            .spawn((Name::new("puppet"), MocapSubject::new(source, "subject")))
            .id()
    } else {
        Entity::PLACEHOLDER
    };
    let rig = match MocapRig::from_gltf(subject, &bytes, "humanoid.glb") {
        Ok(r) => r,
        Err(e) => {
            error!("{e}");
            return;
        }
    };
    let rig = commands.spawn((WorldAssetRoot(scene), rig)).id();
    commands.insert_resource(Puppet {
        subject,
        rig,
        solver: "WiP-H",
    });
}

/// With a setup file, the first subject the plugin spawned drives the rig.
fn bind_hardware_subject(
    mut puppet: Option<ResMut<Puppet>>,
    subjects: Query<Entity, With<MocapSubject>>,
    mut rigs: Query<&mut MocapRig>,
) {
    let Some(p) = puppet.as_mut() else { return };
    if p.subject != Entity::PLACEHOLDER {
        return;
    }
    if let Some(s) = subjects.iter().next() {
        p.subject = s;
        if let Ok(mut r) = rigs.get_mut(p.rig) {
            r.subject = s;
        }
    }
}

/// Restarts the simulated take when the motion ends, and after a noise change.
fn loop_simulation(
    sim: Option<ResMut<Simulated>>,
    mut devices: ResMut<UwbDevices>,
    puppet: Res<Puppet>,
    mut subjects: Query<&mut MocapSubject>,
) {
    let Some(mut sim) = sim else { return };
    let finished = devices
        .get(sim.source)
        .is_none_or(|s| matches!(s.status, wip_mocap::bevy::DeviceStatus::Finished));
    if finished {
        restart(&mut sim, &mut devices, &puppet, &mut subjects);
    }
}

fn restart(
    sim: &mut Simulated,
    devices: &mut UwbDevices,
    puppet: &Puppet,
    subjects: &mut Query<&mut MocapSubject>,
) {
    devices.remove(sim.source);
    // add_simulated centres the clip again; it is already centred, so this is a no-op shift.
    sim.source = devices.add_simulated(&sim.clip, &sim_config(&sim.noise));
    if let Ok(mut s) = subjects.get_mut(puppet.subject) {
        s.sources = vec![sim.source];
    }
}

fn mark_start(mut t: ResMut<Timing>) {
    t.mark = Some(Instant::now());
}

fn mark_stop_pre(mut t: ResMut<Timing>) {
    if let Some(m) = t.mark.take() {
        t.this_frame_ms = m.elapsed().as_secs_f64() * 1e3;
    }
}

fn mark_stop_post(mut t: ResMut<Timing>) {
    if let Some(m) = t.mark.take() {
        let ms = t.this_frame_ms + m.elapsed().as_secs_f64() * 1e3;
        t.mocap_ms.push(ms);
    }
}

/// Frame times, and the error against the truth when simulated.
fn measure(
    time: Res<Time>,
    mut t: ResMut<Timing>,
    sim: Option<Res<Simulated>>,
    puppet: Res<Puppet>,
    poses: Query<&MocapPose>,
    mut last: Local<u64>,
) {
    t.frame_ms.push(time.delta_secs_f64() * 1e3);
    let (Some(sim), Ok(pose)) = (sim, poses.get(puppet.subject)) else {
        return;
    };
    if pose.updates == *last || pose.joints.len() != 24 {
        return;
    }
    *last = pose.updates;
    let mut truth = vec![glam::DVec3::ZERO; 24];
    sim.clip.sample(pose.t, &mut truth);
    let ends = SensorLayout::feet().end_effectors();
    let e = ends
        .iter()
        .map(|&j| (pose.joints[j].as_dvec3() - truth[j]).length())
        .sum::<f64>()
        / ends.len() as f64;
    t.errors_cm.push_back(e * 100.0);
    if t.errors_cm.len() > 90 {
        t.errors_cm.pop_front();
    }
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied().unwrap_or(0.0)
}

#[allow(clippy::too_many_arguments)]
fn puppet_panel(
    mut contexts: EguiContexts,
    mut commands: Commands,
    sim: Option<ResMut<Simulated>>,
    mut devices: ResMut<UwbDevices>,
    mut puppet: ResMut<Puppet>,
    mut subjects: Query<&mut MocapSubject>,
    mut rigs: Query<&mut MocapRig>,
    statuses: Query<(&MocapPose, &MocapSubjectStatus)>,
    timing: Res<Timing>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let mut sim = sim;
    egui::Window::new("Puppet")
        .default_pos([980.0, 8.0])
        .show(ctx, |ui| {
            ui.heading("Solver");
            ui.horizontal(|ui| {
                for name in ["WiP-H", "MDS"] {
                    if ui.selectable_label(puppet.solver == name, name).clicked()
                        && puppet.solver != name
                    {
                        // A new subject entity: the old one's solver worker and history go with it.
                        let Ok(old) = subjects.get(puppet.subject) else {
                            return;
                        };
                        let solver = if name == "MDS" {
                            SubjectSolver::Mds
                        } else {
                            SubjectSolver::BuiltinWip
                        };
                        let s = MocapSubject {
                            solver,
                            ..old.clone()
                        };
                        commands.entity(puppet.subject).despawn();
                        let new = commands.spawn((Name::new("puppet"), s)).id();
                        puppet.subject = new;
                        puppet.solver = name;
                        if let Ok(mut r) = rigs.get_mut(puppet.rig) {
                            r.subject = new;
                        }
                    }
                }
            });
            if let Ok((pose, status)) = statuses.get(puppet.subject) {
                ui.label(format!(
                    "{}  latency {:.1} ms  confidence {:.2}",
                    status.solver,
                    pose.latency_s * 1e3,
                    pose.confidence
                ));
                ui.label(format!(
                    "frames {}  dropped {}  failed {}",
                    status.frames_submitted, status.frames_dropped, status.frames_failed
                ));
            }
            if let Some(sim) = sim.as_mut() {
                ui.separator();
                ui.heading("Simulator");
                ui.horizontal(|ui| {
                    for noise in ["clean", "paper", "realistic"] {
                        if ui.selectable_label(sim.noise == noise, noise).clicked()
                            && sim.noise != noise
                        {
                            sim.noise = noise.into();
                            restart(sim, &mut devices, &puppet, &mut subjects);
                        }
                    }
                });
                let errs: Vec<f64> = timing.errors_cm.iter().copied().collect();
                if !errs.is_empty() {
                    ui.label(format!(
                        "end-effector error vs truth: {:.1} cm (last {} poses)",
                        errs.iter().sum::<f64>() / errs.len() as f64,
                        errs.len()
                    ));
                }
                ui.horizontal(|ui| {
                    // Records the live stream (the simulated source's ranges as they arrive).
                    let recording = devices.recording(sim.source).is_some();
                    let label = if recording {
                        "Stop recording"
                    } else {
                        "Record take"
                    };
                    if ui.button(label).clicked() {
                        if recording {
                            match devices.stop_recording(sim.source) {
                                Some(Ok((p, _))) => sim.recorded = Some(p),
                                Some(Err(e)) => error!("record: {e}"),
                                None => {}
                            }
                        } else {
                            let path = PathBuf::from("puppet-take.csv");
                            // This example's own take file, replaced on each press.
                            let _ = std::fs::remove_file(&path);
                            if let Err(e) = devices.start_recording(sim.source, "subject", &path) {
                                error!("record: {e}");
                            }
                        }
                    }
                    if let Some(p) = sim.recorded.clone() {
                        if ui.button("Replay it").clicked() {
                            let uri = format!("replay://{}", p.display());
                            match devices.add(&uri) {
                                Ok(id) => {
                                    devices.remove(sim.source);
                                    sim.source = id;
                                    if let Ok(mut s) = subjects.get_mut(puppet.subject) {
                                        s.sources = vec![id];
                                    }
                                }
                                Err(e) => error!("replay: {e}"),
                            }
                        }
                        ui.label(p.display().to_string());
                    }
                });
            }
            ui.separator();
            ui.label(format!(
                "frame {:.1} ms (median)  mocap systems {:.2} ms",
                median(&timing.frame_ms),
                median(&timing.mocap_ms)
            ));
        });
    Ok(())
}

/// `--frames N --screenshot PATH`: save frame N, then print the timing and exit.
fn automation(
    mut commands: Commands,
    opts: Res<Options>,
    timing: Res<Timing>,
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
    // The screenshot is written a few frames after it is asked for; give up after 600 more.
    if done || *frame > n + 600 {
        let share = 100.0 * median(&timing.mocap_ms) / median(&timing.frame_ms).max(1e-9);
        println!(
            "puppet: {} frames, frame time {:.2} ms median, mocap systems {:.3} ms median ({share:.1} %)",
            *frame,
            median(&timing.frame_ms),
            median(&timing.mocap_ms)
        );
        exit.write(if done {
            AppExit::Success
        } else {
            AppExit::error()
        });
    }
}
