//! Headless tests of `WipMocapPlugin`: `MinimalPlugins`, `TimeUpdateStrategy::ManualDuration`, no window,
//! no GPU. Simulated subjects are released in step with the app's time ([`UwbDevices::add_simulated`]), so
//! frame times are the motion's own; solvers run on worker threads, so each test waits (in real time) for
//! their answers and compares every pose against the ground truth at the pose's own time.
#![cfg(feature = "bevy")]

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use std::time::{Duration, Instant};
use wip_mocap::bevy::*;
use wip_mocap::calibrate::DecisionKind;
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::motion::{Clip, ClipOptions, clip_from_bvh};
use wip_mocap::pwd::PwdFrame;
use wip_mocap::sim::{NoiseModel, SimConfig};
use wip_mocap::skeleton::{Anchors, SensorLayout};
use wip_mocap::solve::{
    MdsProcrustes, Pose, Reconstructs, SolveError, Solver, SubjectId, TrackerSettings,
};

const STEP: f64 = 1.0 / 60.0;

fn app() -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, AssetPlugin::default(), TransformPlugin))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            STEP,
        )))
        .add_plugins(WipMocapPlugin::new().build().disable::<MocapGizmosPlugin>());
    app
}

fn demo(seconds: f64) -> Clip {
    clip_from_bvh(
        &demo_bvh(seconds),
        "demo",
        "<demo>",
        &ClipOptions {
            fps: Some(30.0),
            ..ClipOptions::default()
        },
    )
    .unwrap()
}

fn sim(seed: u64) -> SimConfig {
    SimConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        noise: NoiseModel::parse("clean").unwrap(),
        seed,
    }
}

/// The clip as `add_simulated` places it (over the anchors' centroid).
fn placed(clip: &Clip, cfg: &SimConfig) -> Clip {
    let mut c = clip.clone();
    let a = cfg.anchors.centroid();
    c.center_at(a.x, a.z);
    c
}

/// Mean distance (m) between a pose's valid joints and the truth at the pose's time.
fn error_vs_truth(pose: &MocapPose, truth: &Clip) -> f64 {
    let f = ((pose.t * truth.fps).round() as usize).min(truth.frame_count() - 1);
    let want = truth.frame(f);
    let (mut sum, mut n) = (0.0, 0);
    for (j, p) in pose.joints.iter().enumerate() {
        if pose.valid[j] {
            sum += (p.as_dvec3() - want[j]).length();
            n += 1;
        }
    }
    sum / n as f64
}

/// Steps the app `frames` times, pausing briefly so worker threads can answer, and records every new pose
/// of `subject` with its error.
fn run(app: &mut App, subject: Entity, frames: usize, truth: &Clip) -> Vec<f64> {
    run_until(app, subject, frames, usize::MAX, truth, 3)
}

/// As [`run`], pausing `pause_ms` after each update (a learned model on a debug build is slower) and
/// stopping early once `enough` poses came.
fn run_until(
    app: &mut App,
    subject: Entity,
    frames: usize,
    enough: usize,
    truth: &Clip,
    pause_ms: u64,
) -> Vec<f64> {
    let mut errors = Vec::new();
    let mut last = 0;
    for _ in 0..frames {
        if errors.len() >= enough {
            break;
        }
        app.update();
        std::thread::sleep(Duration::from_millis(pause_ms));
        let pose = app.world().get::<MocapPose>(subject).unwrap();
        if pose.updates > last {
            last = pose.updates;
            errors.push(error_vs_truth(pose, truth));
        }
    }
    errors
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn a_simulated_subject_follows_the_truth_with_mds_the_site_tracker_and_the_wip_model() {
    let clip = demo(6.0);
    // Clean ranges, so each bound is what the solver itself achieves (measured 0.00, 3.11 and 9.52 cm) with
    // room for scheduling, not for error: MDS is exact on clean ranges; the tracker, tuned for UWB noise,
    // trails them by a few centimetres; WiP-H's joints between the sites are learned from another body.
    for (solver, tolerance_cm, pause_ms) in [
        (SubjectSolver::Mds, 0.02, 3),
        (SubjectSolver::Track(TrackerSettings::default()), 4.5, 3),
        (SubjectSolver::BuiltinWip, 12.0, 15),
    ] {
        let mut app = app();
        let cfg = sim(1);
        let source = app
            .world_mut()
            .resource_mut::<UwbDevices>()
            .add_simulated(&clip, &cfg);
        let subject = app
            .world_mut()
            .spawn(MocapSubject::new(source, "subject").with_solver(solver.clone()))
            .id();
        // Up to the clip's 6 s of frames (360 updates at 60 Hz), stopping once 60 poses are in: how many
        // poses a debug build answers depends on the machine's load, so the loop waits for them instead
        // of counting what came in a fixed time.
        let errors = run_until(&mut app, subject, 360, 60, &placed(&clip, &cfg), pause_ms);
        let status = app
            .world()
            .get::<MocapSubjectStatus>(subject)
            .unwrap()
            .clone();
        // The settled mean below skips the first 10 poses; 30 more make it a fair judge.
        assert!(
            errors.len() >= 40,
            "{solver:?}: only {} poses ({status:?})",
            errors.len()
        );
        // The first frames have partial data (pairs still arriving); judge the settled run.
        let settled = mean(&errors[10..]) * 100.0;
        eprintln!(
            "{solver:?}: {} poses, mean error {settled:.2} cm ({status:?})",
            errors.len()
        );
        assert!(settled < tolerance_cm, "{solver:?}: {settled:.2} cm");
        let pose = app.world().get::<MocapPose>(subject).unwrap();
        assert!(pose.latency_s >= 0.0 && pose.latency_s < 1.0);
        match solver {
            SubjectSolver::Mds => assert_eq!(pose.valid.iter().filter(|v| **v).count(), 6),
            SubjectSolver::Track(_) => {
                assert_eq!(pose.valid.iter().filter(|v| **v).count(), 6);
                // Live, the tracker tests a person's feet (the `feet` layout's last two sites) for stance.
                let tested: Vec<bool> = pose.stance.iter().map(Option::is_some).collect();
                assert_eq!(tested, [false, false, false, false, true, true]);
            }
            _ => assert!(pose.valid.iter().all(|v| *v)),
        }
    }
}

#[derive(Resource, Default)]
struct Seen {
    lost: Vec<Entity>,
    found: Vec<Entity>,
    disconnected: usize,
    connected: usize,
}

fn watch(
    mut seen: ResMut<Seen>,
    mut lost: MessageReader<SubjectLost>,
    mut found: MessageReader<SubjectFound>,
    mut dis: MessageReader<DeviceDisconnected>,
    mut con: MessageReader<DeviceConnected>,
) {
    seen.lost.extend(lost.read().map(|m| m.subject));
    seen.found.extend(found.read().map(|m| m.subject));
    seen.disconnected += dis.read().count();
    seen.connected += con.read().count();
}

#[test]
fn two_subjects_and_a_source_removed_mid_run_and_added_back() {
    let clip = demo(8.0);
    let mut app = app();
    app.init_resource::<Seen>().add_systems(Update, watch);
    let (ca, cb) = (sim(2), sim(3));
    let (sa, sb) = {
        let mut d = app.world_mut().resource_mut::<UwbDevices>();
        (d.add_simulated(&clip, &ca), d.add_simulated(&clip, &cb))
    };
    let a = app
        .world_mut()
        .spawn(MocapSubject::new(sa, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let b = app
        .world_mut()
        .spawn(MocapSubject::new(sb, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let truth = placed(&clip, &ca);
    let ea = run(&mut app, a, 60, &truth);
    assert!(!ea.is_empty() && mean(&ea[5..]) < 0.05);
    assert!(app.world().get::<MocapPose>(b).unwrap().updates > 0);
    let found = &app.world().resource::<Seen>().found;
    assert!(
        found.contains(&a) && found.contains(&b) && found.len() == 2,
        "{found:?} (a {a}, b {b})"
    );

    // Remove a's source: a is reported lost, b keeps going, nothing panics.
    assert!(app.world_mut().resource_mut::<UwbDevices>().remove(sa));
    let b_before = app.world().get::<MocapPose>(b).unwrap().updates;
    run(&mut app, a, 30, &truth);
    let seen = app.world().resource::<Seen>();
    assert_eq!(seen.lost, vec![a]);
    assert!(seen.disconnected >= 1);
    assert!(app.world().get::<MocapSubjectStatus>(a).unwrap().lost);
    assert!(app.world().get::<MocapPose>(b).unwrap().updates > b_before);

    // Add it back (a new source id): the subject takes it and is found again.
    let again = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &ca);
    app.world_mut().get_mut::<MocapSubject>(a).unwrap().sources = vec![again];
    let updates_before = app.world().get::<MocapPose>(a).unwrap().updates;
    run(&mut app, a, 60, &truth);
    assert!(app.world().get::<MocapPose>(a).unwrap().updates > updates_before);
    assert!(!app.world().get::<MocapSubjectStatus>(a).unwrap().lost);
    assert_eq!(
        app.world()
            .resource::<Seen>()
            .found
            .iter()
            .filter(|e| **e == a)
            .count(),
        2
    );
}

/// MDS held back until the test opens its gate: the solver is busy for as long as the test says, so
/// whether updates wait for it is a matter of logic, not of the machine's speed.
struct Gated {
    inner: MdsProcrustes,
    gate: crossbeam_channel::Receiver<()>,
}

impl Solver for Gated {
    fn name(&self) -> String {
        "gated-mds".into()
    }
    fn reconstructs(&self) -> Reconstructs {
        Reconstructs::SitesOnly
    }
    fn step(&mut self, s: SubjectId, f: &PwdFrame) -> Result<Pose, SolveError> {
        // Blocks until the gate's sender is dropped (then `recv` fails at once, for every later step).
        let _ = self.gate.recv();
        self.inner.step(s, f)
    }
    fn reset(&mut self, s: SubjectId) {
        self.inner.reset(s)
    }
}

/// MDS that notes how many pairs each frame it gets has measured.
struct CountingPairs {
    inner: MdsProcrustes,
    measured: std::sync::Arc<std::sync::Mutex<Vec<usize>>>,
}

impl Solver for CountingPairs {
    fn name(&self) -> String {
        "counting-mds".into()
    }
    fn reconstructs(&self) -> Reconstructs {
        Reconstructs::SitesOnly
    }
    fn step(&mut self, s: SubjectId, f: &PwdFrame) -> Result<Pose, SolveError> {
        self.measured.lock().unwrap().push(f.measured_pairs());
        self.inner.step(s, f)
    }
    fn reset(&mut self, s: SubjectId) {
        self.inner.reset(s)
    }
}

#[test]
fn a_slow_app_frame_that_brings_several_frames_of_samples_gives_each_frame_its_own() {
    // Ten app frames a second, thirty pose frames: each update brings three frames' samples at once.
    let clip = demo(3.0);
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, AssetPlugin::default(), TransformPlugin))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_millis(
            100,
        )))
        .add_plugins(WipMocapPlugin::new().build().disable::<MocapGizmosPlugin>());
    let cfg = sim(0);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let measured = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let counts = measured.clone();
    let solver = SubjectSolver::Custom {
        name: "counting".into(),
        make: std::sync::Arc::new(move |layout: &SensorLayout, anchors: &Anchors| {
            Ok(Box::new(CountingPairs {
                inner: MdsProcrustes::new(layout.clone(), anchors.clone()),
                measured: counts.clone(),
            }) as Box<dyn Solver>)
        }),
    };
    app.world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(solver));
    let t0 = Instant::now();
    while measured.lock().unwrap().len() < 60 {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
        assert!(t0.elapsed() < Duration::from_secs(20), "frames never came");
    }
    let m = measured.lock().unwrap().clone();
    // The first frame may come before every pair has spoken once; every later one has all 33.
    assert!(m[5..].iter().all(|&n| n == 33), "{m:?}");
}

#[test]
fn a_slow_solver_never_stalls_the_frame_loop_and_drops_are_counted() {
    let clip = demo(6.0);
    let mut app = app();
    let cfg = sim(4);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let (open_gate, gate) = crossbeam_channel::bounded::<()>(0);
    let solver = SubjectSolver::Custom {
        name: "gated".into(),
        make: std::sync::Arc::new(move |layout: &SensorLayout, anchors: &Anchors| {
            Ok(Box::new(Gated {
                inner: MdsProcrustes::new(layout.clone(), anchors.clone()),
                gate: gate.clone(),
            }) as Box<dyn Solver>)
        }),
    };
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(solver))
        .id();
    // A watchdog opens the gate if the updates below hang on the solver (so a regression fails instead of
    // hanging CI); the updates finishing first tell it to stand down.
    let (finished, stand_down) = crossbeam_channel::bounded::<()>(1);
    let watchdog = std::thread::spawn(move || {
        let fired = stand_down.recv_timeout(Duration::from_secs(120)).is_err();
        drop(open_gate);
        fired
    });
    for _ in 0..120 {
        app.update();
        std::thread::sleep(Duration::from_millis(2));
    }
    let blocked = {
        let status = app.world().get::<MocapSubjectStatus>(subject).unwrap();
        let pose = app.world().get::<MocapPose>(subject).unwrap();
        // With the solver held on its first batch, nothing came back and every newer batch but the
        // queued one was dropped.
        assert_eq!(pose.updates, 0, "the gated solver answered");
        assert!(status.frames_submitted >= 50, "{status:?}");
        assert!(
            status.frames_dropped + 2 >= status.frames_submitted,
            "{status:?}"
        );
        status.clone()
    };
    finished.send(()).unwrap();
    assert!(
        !watchdog.join().unwrap(),
        "the frame loop waited for the solver"
    );
    // The gate is open: the held batch, then the queued newest, come back.
    for _ in 0..2000 {
        if app.world().get::<MocapPose>(subject).unwrap().updates >= 1 {
            break;
        }
        app.update();
        std::thread::sleep(Duration::from_millis(2));
    }
    let pose = app.world().get::<MocapPose>(subject).unwrap();
    eprintln!(
        "while the solver was held: {blocked:?}; then {} poses",
        pose.updates
    );
    assert!(pose.updates >= 1, "no pose after the solver was released");
}

#[test]
fn joint_entities_follow_the_pose_before_transform_propagation() {
    let clip = demo(4.0);
    let mut app = app();
    let cfg = sim(5);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let head = app
        .world_mut()
        .spawn((MocapJoint { subject, joint: 15 }, Transform::default()))
        .id();
    let truth = placed(&clip, &cfg);
    let errors = run(&mut app, subject, 60, &truth);
    assert!(!errors.is_empty());
    let pose = app.world().get::<MocapPose>(subject).unwrap().joints[15];
    let global = app
        .world()
        .get::<GlobalTransform>(head)
        .unwrap()
        .translation();
    assert!((global - pose).length() < 1e-5, "{global} vs {pose}");
}

#[test]
fn the_onnx_asset_loader_validates_the_contract() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/wip/tiny_h.onnx"
        ),
        dir.path().join("good.onnx"),
    )
    .unwrap();
    std::fs::write(dir.path().join("bad.onnx"), b"this is not a model\n").unwrap();
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: dir.path().display().to_string(),
            ..AssetPlugin::default()
        },
        TransformPlugin,
    ))
    .add_plugins(WipMocapPlugin::new().build().disable::<MocapGizmosPlugin>());
    let server = app.world().resource::<AssetServer>().clone();
    let good: Handle<WipModelAsset> = server.load("good.onnx");
    let bad: Handle<WipModelAsset> = server.load("bad.onnx");
    let t0 = Instant::now();
    while !(server.is_loaded(&good) && server.load_state(&bad).is_failed()) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "assets did not settle"
        );
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    let assets = app.world().resource::<Assets<WipModelAsset>>();
    assert_eq!(assets.get(&good).unwrap().0.contract.window, 4);
    let why = match server.load_state(&bad) {
        bevy::asset::LoadState::Failed(e) => e.to_string(),
        other => format!("{other:?}"),
    };
    assert!(why.contains("not a readable ONNX model"), "{why}");
}

#[test]
fn the_gizmo_plugin_draws_without_a_renderer() {
    let clip = demo(3.0);
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        TransformPlugin,
        bevy::mesh::MeshPlugin,
        bevy::gizmos::GizmoPlugin,
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        STEP,
    )))
    .add_plugins(WipMocapPlugin::new());
    let cfg = sim(6);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let errors = run(&mut app, subject, 40, &placed(&clip, &cfg));
    assert!(!errors.is_empty());
    let links = app
        .world()
        .resource::<UwbDevices>()
        .get(source)
        .unwrap()
        .links
        .len();
    assert_eq!(
        links,
        6 * 5 / 2 + 6 * 3,
        "every site-site and site-anchor link is tracked"
    );
}

#[test]
fn a_rig_file_opens_its_sources_and_spawns_its_subjects_with_their_solvers() {
    let dir = tempfile::tempdir().unwrap();
    let rig = dir.path().join("rig.toml");
    // The simulator names its devices after the nodes, so the rig maps names to themselves.
    std::fs::write(
        &rig,
        r#"
sources = ["sim://demo?noise=clean"]
[anchors]
anchor_o = { id = "anchor_o", position = [0.0, 0.0, 0.0] }
anchor_x = { id = "anchor_x", position = [3.0, 0.0, 0.0] }
anchor_z = { id = "anchor_z", position = [0.0, 0.0, 3.0] }
[[subject]]
name = "walker"
solver = "mds"
sites = { pelvis = "pelvis", head = "head", l_wrist = "l_wrist", r_wrist = "r_wrist", l_foot = "l_foot", r_foot = "r_foot" }
"#,
    )
    .unwrap();
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, AssetPlugin::default(), TransformPlugin))
        .add_plugins(
            WipMocapPlugin::from_setup_file(&rig)
                .unwrap()
                .build()
                .disable::<MocapGizmosPlugin>(),
        );
    let t0 = Instant::now();
    let subject = loop {
        app.update();
        let mut q = app
            .world_mut()
            .query::<(Entity, &Name, &MocapSubject, &MocapPose)>();
        let found = q
            .iter(app.world())
            .find(|(_, _, _, p)| p.updates >= 5)
            .map(|(e, n, s, _)| (e, n.as_str().to_string(), format!("{:?}", s.solver)));
        if let Some(f) = found {
            break f;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no poses from the rig's source"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(subject.1, "walker");
    assert_eq!(subject.2, "Mds");
    assert_eq!(app.world().resource::<UwbDevices>().len(), 1);

    std::fs::write(&rig, "[anchors]\n").unwrap();
    let e = WipMocapPlugin::from_setup_file(&rig).unwrap_err();
    assert!(matches!(e, MocapError::Setup(_)), "{e:?}");
    assert!(e.to_string().contains("rig.toml"), "{e}");
}

#[test]
fn a_spawned_rig_follows_a_scripted_pose_and_its_animation_player_is_paused() {
    use wip_mocap::rig::RigSkeleton;
    use wip_mocap::rig::generate::humanoid;
    use wip_mocap::rig::retarget::{HumanoidMap, Retargeter};
    let bytes = humanoid().to_glb().unwrap();
    let sk = RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
    let reference = Retargeter::new(sk.clone(), HumanoidMap::for_rig(&sk, None, "h").unwrap());
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, AssetPlugin::default(), TransformPlugin))
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            STEP,
        )))
        .add_plugins(WipMocapPlugin::new().build().disable::<MocapGizmosPlugin>());
    let clip = demo(2.0);
    let frame = clip.frame(17).to_vec();
    let subject = app
        .world_mut()
        .spawn(MocapPose {
            joints: frame.iter().map(|j| j.as_vec3()).collect(),
            valid: vec![true; 24],
            ..Default::default()
        })
        .id();
    // A scene as the glTF loader would spawn it: a root, then named joint entities in the rig's hierarchy.
    let root = app
        .world_mut()
        .spawn((
            Transform::default(),
            bevy::animation::AnimationPlayer::default(),
        ))
        .id();
    let mut ids = Vec::new();
    for k in 0..sk.len() {
        let parent = sk.parents[k].map_or(root, |p| ids[p]);
        let r = sk.rest[k];
        let e = app
            .world_mut()
            .spawn((
                Name::new(sk.names[k].clone()),
                Transform {
                    translation: r.translation,
                    rotation: r.rotation,
                    scale: r.scale,
                },
                ChildOf(parent),
            ))
            .id();
        ids.push(e);
    }
    app.world_mut()
        .entity_mut(root)
        .insert(MocapRig::from_gltf(subject, &bytes, "humanoid.glb").unwrap());
    app.update();
    app.update();
    assert!(app.world().get::<MocapRig>(root).unwrap().is_bound());
    assert!(
        app.world()
            .get::<bevy::animation::AnimationPlayer>(root)
            .unwrap()
            .all_paused()
    );
    let joints: Vec<glam::DVec3> = frame.clone();
    let want = reference
        .retarget(&joints, reference.scale_for(&joints))
        .world;
    for (k, e) in ids.iter().enumerate() {
        let got = app
            .world()
            .get::<GlobalTransform>(*e)
            .unwrap()
            .translation();
        assert!(
            (got - want[k]).length() < 1e-4,
            "{}: {got} vs {}",
            sk.names[k],
            want[k]
        );
    }
    // Independent of the retargeter: what any correct solution must satisfy, computed here by hand.
    let world = |name: &str| {
        app.world()
            .get::<GlobalTransform>(ids[sk.index(name).unwrap()])
            .unwrap()
            .translation()
    };
    let rest = rest_world(&sk);
    let f = |j: usize| frame[j].as_vec3();
    let s = leg_scale(&sk, &frame);
    // 1. Rigid bones: every joint keeps its rest distance to its parent (float32 transforms: 1e-4 m).
    for k in 0..sk.len() {
        if let Some(p) = sk.parents[k] {
            let got = (world(&sk.names[k]) - world(&sk.names[p])).length();
            let want = (rest[k] - rest[p]).length();
            assert!(
                (got - want).abs() < 1e-4,
                "{}: bone {got} m, rest {want} m",
                sk.names[k]
            );
        }
    }
    // 2. Root motion: the hips over the scaled pelvis (the root is placed, not solved), lowered where the
    //    rig's legs would otherwise not reach the feet, never raised.
    let (hips, pelvis) = (world("Hips"), f(0) * s);
    assert!(
        (hips - pelvis).with_y(0.0).length() < 1e-4,
        "hips {hips} vs {pelvis}"
    );
    assert!(
        (0.0..0.1).contains(&(pelvis.y - hips.y + 1e-5)),
        "hips {hips} vs {pelvis}"
    );
    // 3. End-effectors near their scaled targets (SMPL 20/21 wrists, 7/8 ankles): the retargeter moves
    //    each limb's target with the root's lowering and the rig's own shoulder and hip placement (0.37 cm
    //    on average for this rig over the demo walk, `drive --solver truth`), so a hand or foot is within
    //    the hips' lowering plus 1 cm of the scaled joint.
    let lowered = pelvis.y - hips.y;
    for (bone, joint) in [
        ("LeftHand", 20),
        ("RightHand", 21),
        ("LeftFoot", 7),
        ("RightFoot", 8),
    ] {
        let target = f(joint) * s;
        let miss = (world(bone) - target).length();
        assert!(
            miss < lowered + 0.01,
            "{bone}: {miss} m from its target (hips lowered {lowered} m)"
        );
    }
}

/// A rig's rest pose in world space, from its local transforms (its joints carry no scale).
fn rest_world(sk: &wip_mocap::rig::RigSkeleton) -> Vec<Vec3> {
    let mut pos = vec![Vec3::ZERO; sk.len()];
    let mut rot = vec![Quat::IDENTITY; sk.len()];
    for k in 0..sk.len() {
        let (pt, pr) = sk.parents[k].map_or((Vec3::ZERO, Quat::IDENTITY), |p| (pos[p], rot[p]));
        pos[k] = pt + pr * sk.rest[k].translation;
        rot[k] = pr * sk.rest[k].rotation;
    }
    pos
}

/// The subject-to-rig scale computed by hand: the rig's leg (hip–knee–ankle, the project's humanoid
/// names) over the subject's (SMPL 1–4–7 and 2–5–8), both sides averaged.
fn leg_scale(sk: &wip_mocap::rig::RigSkeleton, frame: &[glam::DVec3]) -> f32 {
    let rest = rest_world(sk);
    let at = |name: String| rest[sk.index(&name).unwrap()];
    let rig_leg: f32 = ["Left", "Right"]
        .iter()
        .map(|side| {
            let (h, k, a) = (
                at(format!("{side}UpLeg")),
                at(format!("{side}Leg")),
                at(format!("{side}Foot")),
            );
            (k - h).length() + (a - k).length()
        })
        .sum::<f32>()
        / 2.0;
    let f = |j: usize| frame[j].as_vec3();
    let subject_leg = ((f(4) - f(1)).length()
        + (f(7) - f(4)).length()
        + (f(5) - f(2)).length()
        + (f(8) - f(5)).length())
        / 2.0;
    rig_leg / subject_leg
}

/// A headless app that loads glTF files from `assets` (no renderer). Call `finish` and `cleanup` after
/// adding plugins: `App::run` would, and `GltfPlugin` registers its loader in `finish`.
fn gltf_app(assets: &str) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin {
            file_path: assets.into(),
            ..AssetPlugin::default()
        },
        TransformPlugin,
        bevy::mesh::MeshPlugin,
        bevy::image::ImagePlugin::default(),
        bevy::world_serialization::WorldSerializationPlugin,
        bevy::animation::AnimationPlugin,
        bevy::gltf::GltfPlugin::default(),
    ));
    app
}

/// [`gltf_app`] with the mocap plugins (no gizmos) on manual time, finished and ready to update.
fn mocap_gltf_app(assets: &str) -> App {
    let mut app = gltf_app(assets);
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
        STEP,
    )))
    .add_plugins(WipMocapPlugin::new().build().disable::<MocapGizmosPlugin>());
    app.finish();
    app.cleanup();
    app
}

#[test]
fn the_projects_humanoid_glb_spawns_through_the_gltf_loader_and_follows_a_pose() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    let mut app = mocap_gltf_app(assets);
    let clip = demo(2.0);
    let frame = clip.frame(9).to_vec();
    let subject = app
        .world_mut()
        .spawn(MocapPose {
            joints: frame.iter().map(|j| j.as_vec3()).collect(),
            valid: vec![true; 24],
            ..Default::default()
        })
        .id();
    let bytes = std::fs::read(format!("{assets}/rigs/humanoid.glb")).unwrap();
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/humanoid.glb"));
    let root = app
        .world_mut()
        .spawn((
            WorldAssetRoot(scene.clone()),
            MocapRig::from_gltf(subject, &bytes, "humanoid.glb").unwrap(),
        ))
        .id();
    let t0 = Instant::now();
    while !app.world().get::<MocapRig>(root).unwrap().is_bound() {
        if t0.elapsed() > Duration::from_secs(20) {
            let state = app.world().resource::<AssetServer>().load_state(&scene);
            panic!("the glTF scene never spawned its joints: {state:?}");
        }
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    app.update();
    let mut q = app.world_mut().query::<(&Name, &GlobalTransform)>();
    let hand = q
        .iter(app.world())
        .find(|(n, _)| n.as_str() == "LeftHand")
        .map(|(_, g)| g.translation())
        .expect("the scene has the rig's LeftHand");
    let sk = wip_mocap::rig::RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
    let rt = wip_mocap::rig::retarget::Retargeter::new(
        sk.clone(),
        wip_mocap::rig::retarget::HumanoidMap::for_rig(&sk, None, "h").unwrap(),
    );
    // The scene's joints show what the offline retargeting computes for the same pose...
    let want = rt.retarget(&frame, rt.scale_for(&frame)).world[sk.index("LeftHand").unwrap()];
    assert!((hand - want).length() < 1e-3, "{hand} vs {want}");
    // ...and, independently of it, the hand is by the pose's left wrist scaled to the rig (SMPL 20), within
    // the retargeter's target adjustment (see `a_spawned_rig_follows_a_scripted_pose…`).
    let s = leg_scale(&sk, &frame);
    let target = frame[20].as_vec3() * s;
    assert!(
        (hand - target).length() < 0.01,
        "hand {hand}, scaled wrist {target}"
    );
}

#[test]
fn a_driven_rig_reimports_in_bevy_with_one_animation_of_the_right_length() {
    use bevy::animation::AnimationClip;
    use bevy::gltf::Gltf;
    let dir = tempfile::tempdir().unwrap();
    let rig = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/rigs/humanoid.glb"
    ))
    .unwrap();
    let clip = demo(3.0);
    let driven =
        wip_mocap::pipeline::drive::drive(&rig, "humanoid.glb", None, &clip, None).unwrap();
    std::fs::write(dir.path().join("driven.glb"), &driven.glb).unwrap();
    let mut app = gltf_app(&dir.path().display().to_string());
    app.finish();
    app.cleanup();
    let handle: Handle<Gltf> = app.world().resource::<AssetServer>().load("driven.glb");
    let t0 = Instant::now();
    while !app
        .world()
        .resource::<AssetServer>()
        .is_loaded_with_dependencies(&handle)
    {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the driven rig did not load"
        );
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    let gltf = app.world().resource::<Assets<Gltf>>().get(&handle).unwrap();
    assert_eq!(gltf.animations.len(), 1);
    let anim = app
        .world()
        .resource::<Assets<AnimationClip>>()
        .get(&gltf.animations[0])
        .unwrap();
    let want = (clip.frame_count() - 1) as f32 / clip.fps as f32;
    assert!(
        (anim.duration() - want).abs() < 1e-3,
        "{} vs {want}",
        anim.duration()
    );
}

/// The project's procedural trot on the camel rig, `seconds` long at 30 fps, and its quadruped layout.
fn camel_trot(seconds: f64) -> (Clip, SensorLayout) {
    use wip_mocap::animal::QuadrupedSetup;
    use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
    let bytes = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/rigs/camel.glb"
    ))
    .unwrap();
    let rt = wip_mocap::animal::retarget::QuadrupedRetargeter::new(
        wip_mocap::rig::RigSkeleton::from_gltf(&bytes, "camel.glb").unwrap(),
    )
    .unwrap();
    let clip = procedural_clip(&rt, ProceduralGait::Trot, seconds, 30.0);
    let layout = QuadrupedSetup::for_clip(&clip, "quadruped").unwrap().layout;
    (clip, layout)
}

#[test]
fn a_quadruped_rig_follows_simulated_sites_with_contacts_and_the_gait_pattern() {
    quadruped_follows_a_trot(false);
}

#[test]
fn a_quadruped_rig_read_from_its_spawned_scene_follows_the_same_trot() {
    quadruped_follows_a_trot(true);
}

/// A camel rig (made from its file's bytes, or read from the spawned scene) driven by a simulated trot.
fn quadruped_follows_a_trot(from_scene: bool) {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    use wip_mocap::animal::gait::GaitPattern;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    let bytes = std::fs::read(format!("{assets}/rigs/camel.glb")).unwrap();
    let (clip, layout) = camel_trot(14.0);
    let mut app = mocap_gltf_app(assets);
    let cfg = SimConfig {
        layout,
        anchors: Anchors::square(10.0),
        noise: NoiseModel::Clean,
        seed: 0,
    };
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/camel.glb"));
    let root = app
        .world_mut()
        .spawn((
            WorldAssetRoot(scene),
            if from_scene {
                MocapQuadruped::for_subject(subject)
            } else {
                MocapQuadruped::from_gltf(subject, &bytes, "camel.glb").unwrap()
            },
        ))
        .id();
    let steps = (13.0 / STEP) as usize;
    for _ in 0..steps {
        app.update();
        std::thread::sleep(Duration::from_millis(2));
    }
    let rig = app.world().get::<MocapQuadruped>(root).unwrap();
    assert!(rig.is_bound() && rig.problem().is_none());
    assert!(rig.retargeter().is_some());
    let gait = app.world().get::<MocapGait>(root).unwrap().clone();
    assert_eq!(gait.pattern, GaitPattern::Trot, "{gait:?}");
    assert!(gait.strikes.iter().all(|&s| s >= 6), "{gait:?}");
    let period = gait.period_s.unwrap();
    let want = 0.75 * 1.85f64.sqrt(); // the procedural trot's period for a 1.85 m withers height
    assert!((period - want).abs() < 0.1, "period {period} vs {want}");
    // The rig's hooves are on their (locked) targets.
    let targets = gait.targets.unwrap();
    let mut q = app.world_mut().query::<(&Name, &GlobalTransform)>();
    for (k, name) in [
        "FrontLeftHoof",
        "FrontRightHoof",
        "RearLeftHoof",
        "RearRightHoof",
    ]
    .iter()
    .enumerate()
    {
        let p = q
            .iter(app.world())
            .find(|(n, _)| n.as_str() == *name)
            .map(|(_, g)| g.translation())
            .unwrap();
        assert!(
            (p - targets.feet[k]).length() < 0.02,
            "{name}: {p} vs {}",
            targets.feet[k]
        );
    }
}

/// A full-body solver that answers each frame with the true pose at its time (the streaming test needs
/// full bodies without waiting on a debug build's WiP).
struct TruthSolver {
    truth: Clip,
}

impl Solver for TruthSolver {
    fn name(&self) -> String {
        "truth".into()
    }
    fn reconstructs(&self) -> Reconstructs {
        Reconstructs::FullBody
    }
    fn step(&mut self, _: SubjectId, f: &PwdFrame) -> Result<Pose, SolveError> {
        let mut joints = vec![glam::DVec3::ZERO; 24];
        self.truth.sample(f.t, &mut joints);
        Ok(Pose {
            t: f.t,
            joints,
            valid: vec![true; 24],
            confidence: 1.0,
            world_anchored: true,
            stance: Vec::new(),
        })
    }
    fn reset(&mut self, _: SubjectId) {}
}

#[test]
fn a_subject_streams_vmc_and_vrchat_and_stops_when_told() {
    use std::net::UdpSocket;
    use wip_mocap::stream::StreamSettings;
    let clip = demo(4.0);
    let mut app = app();
    let cfg = sim(6);
    let truth = placed(&clip, &cfg);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let solver = SubjectSolver::Custom {
        name: "truth".into(),
        make: std::sync::Arc::new(move |_: &SensorLayout, _: &Anchors| {
            Ok(Box::new(TruthSolver {
                truth: truth.clone(),
            }) as Box<dyn Solver>)
        }),
    };
    let vmc = UdpSocket::bind("127.0.0.1:0").unwrap();
    let vrchat = UdpSocket::bind("127.0.0.1:0").unwrap();
    for s in [&vmc, &vrchat] {
        s.set_nonblocking(true).unwrap();
    }
    let subject = app
        .world_mut()
        .spawn((
            MocapSubject::new(source, "subject").with_solver(solver),
            MocapStream::new(StreamSettings {
                vmc: Some(vmc.local_addr().unwrap()),
                vrchat: Some(vrchat.local_addr().unwrap()),
                ..Default::default()
            }),
        ))
        .id();
    // Read between updates, so no datagram waits in a full socket buffer.
    let take = |s: &UdpSocket, needle: &[u8]| {
        let mut buf = [0u8; 65536];
        let mut n = 0;
        while let Ok(len) = s.recv(&mut buf) {
            assert!(
                buf[..len].windows(needle.len()).any(|w| w == needle),
                "a datagram without {:?}",
                String::from_utf8_lossy(needle)
            );
            n += 1;
        }
        n
    };
    let (mut bundles, mut trackers) = (0u64, 0u64);
    let mut poses = 0;
    let mut last = 0;
    for _ in 0..120 {
        app.update();
        std::thread::sleep(Duration::from_millis(3));
        bundles += take(&vmc, b"/VMC/Ext/Bone/Pos");
        trackers += take(&vrchat, b"/tracking/trackers/");
        let u = app.world().get::<MocapPose>(subject).unwrap().updates;
        if u > last {
            poses += 1;
            last = u;
        }
    }
    std::thread::sleep(Duration::from_millis(50));
    bundles += take(&vmc, b"/VMC/Ext/Bone/Pos");
    trackers += take(&vrchat, b"/tracking/trackers/");
    let status = app
        .world()
        .get::<MocapStreamStatus>(subject)
        .unwrap()
        .clone();
    assert_eq!(status.error, None);
    assert!(poses >= 20, "only {poses} poses");
    // Every applied pose went out (the first may have been applied before the stream opened).
    assert!(
        status.stats.frames_sent + 1 >= poses && status.stats.frames_sent > 0,
        "{poses} poses, {status:?}"
    );
    assert_eq!(bundles, status.stats.frames_sent, "{status:?}");
    // Hip, two feet and the head, a position and a rotation each.
    assert_eq!(trackers, 8 * status.stats.frames_sent);

    // Disabled: nothing more is sent.
    app.world_mut()
        .get_mut::<MocapStream>(subject)
        .unwrap()
        .enabled = false;
    for _ in 0..30 {
        app.update();
        std::thread::sleep(Duration::from_millis(3));
    }
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(take(&vmc, b"/VMC/"), 0);
    assert_eq!(take(&vrchat, b"/tracking/"), 0);
}

#[test]
fn changed_settings_apply_to_a_running_subject() {
    let clip = demo(8.0);
    let mut app = app();
    let cfg = sim(7);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .id();
    // The time step between consecutive poses, over `updates` app updates.
    let steps = |app: &mut App, updates: usize| {
        let (mut last_t, mut last_u, mut dts) = (None, 0, Vec::new());
        for _ in 0..updates {
            app.update();
            std::thread::sleep(Duration::from_millis(3));
            let pose = app.world().get::<MocapPose>(subject).unwrap();
            if pose.updates > last_u {
                if let Some(t) = last_t
                    && pose.updates == last_u + 1
                {
                    dts.push(pose.t - t);
                }
                last_u = pose.updates;
                last_t = Some(pose.t);
            }
        }
        dts.sort_by(f64::total_cmp);
        dts.get(dts.len() / 2).copied()
    };
    let before = steps(&mut app, 120).expect("poses at 30 Hz");
    assert!((before - 1.0 / 30.0).abs() < 1e-3, "{before}");
    app.world_mut()
        .resource_mut::<MocapSettings>()
        .frame_rate_hz = 10.0;
    let after = steps(&mut app, 180).expect("poses at 10 Hz");
    assert!(
        (after - 0.1).abs() < 1e-3,
        "the new rate did not apply: {after}"
    );
}

#[test]
fn the_public_components_and_resources_are_reflected_for_inspectors() {
    use bevy::ecs::reflect::{ReflectComponent, ReflectResource};
    use bevy::reflect::GetPath;
    use std::any::TypeId;
    let mut app = app();
    app.update();
    let registry = app.world().resource::<AppTypeRegistry>().clone();
    let registry = registry.read();
    for (name, id) in [
        ("MocapSubject", TypeId::of::<MocapSubject>()),
        ("MocapPose", TypeId::of::<MocapPose>()),
        ("MocapSubjectStatus", TypeId::of::<MocapSubjectStatus>()),
        ("MocapJoint", TypeId::of::<MocapJoint>()),
        ("MocapGait", TypeId::of::<MocapGait>()),
        ("MocapRig", TypeId::of::<MocapRig>()),
        ("MocapQuadruped", TypeId::of::<MocapQuadruped>()),
        ("MocapStream", TypeId::of::<MocapStream>()),
        ("MocapStreamStatus", TypeId::of::<MocapStreamStatus>()),
    ] {
        let reg = registry
            .get(id)
            .unwrap_or_else(|| panic!("{name} is not registered"));
        assert!(
            reg.data::<ReflectComponent>().is_some(),
            "{name} is not reflected as a component"
        );
    }
    for (name, id) in [
        ("MocapSettings", TypeId::of::<MocapSettings>()),
        ("UwbDevices", TypeId::of::<UwbDevices>()),
    ] {
        let reg = registry
            .get(id)
            .unwrap_or_else(|| panic!("{name} is not registered"));
        assert!(
            reg.data::<ReflectResource>().is_some(),
            "{name} is not reflected as a resource"
        );
    }
    let settings = MocapSettings::default();
    assert_eq!(*settings.path::<f64>("frame_rate_hz").unwrap(), 30.0);
    // A pose and a status read field by field through reflection, as an inspector reads them.
    let pose = MocapPose {
        confidence: 0.5,
        t: 2.0,
        ..Default::default()
    };
    assert_eq!(*pose.path::<f32>("confidence").unwrap(), 0.5);
    assert_eq!(*pose.path::<f64>("t").unwrap(), 2.0);
    let status = MocapSubjectStatus {
        frames_dropped: 3,
        ..Default::default()
    };
    assert_eq!(*status.path::<u64>("frames_dropped").unwrap(), 3);
}

#[derive(Resource, Default)]
struct Observed {
    lost_global: Vec<Entity>,
    lost_on_subject: usize,
    found: Vec<Entity>,
    disconnected: Vec<String>,
}

#[test]
fn observers_hear_device_and_subject_events() {
    let clip = demo(6.0);
    let mut app = app();
    app.init_resource::<Observed>()
        .add_observer(|e: On<SubjectLost>, mut seen: ResMut<Observed>| {
            seen.lost_global.push(e.subject)
        })
        .add_observer(|e: On<SubjectFound>, mut seen: ResMut<Observed>| seen.found.push(e.subject))
        .add_observer(|e: On<DeviceDisconnected>, mut seen: ResMut<Observed>| {
            seen.disconnected.push(e.reason.clone())
        });
    let cfg = sim(8);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .observe(|_: On<SubjectLost>, mut seen: ResMut<Observed>| seen.lost_on_subject += 1)
        .id();
    for _ in 0..60 {
        app.update();
        std::thread::sleep(Duration::from_millis(3));
    }
    assert_eq!(app.world().resource::<Observed>().found, vec![subject]);
    app.world_mut().resource_mut::<UwbDevices>().remove(source);
    for _ in 0..10 {
        app.update();
    }
    let seen = app.world().resource::<Observed>();
    assert_eq!(seen.disconnected, vec!["removed".to_string()]);
    assert_eq!(seen.lost_global, vec![subject], "the subject's loss, once");
    assert_eq!(seen.lost_on_subject, 1, "its own observer heard it too");
}

#[test]
fn a_rig_reads_itself_from_the_spawned_scene_and_says_once_why_it_cannot_move() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    let mut app = mocap_gltf_app(assets);
    let clip = demo(2.0);
    let frame = clip.frame(9).to_vec();
    let subject = app
        .world_mut()
        .spawn(MocapPose {
            joints: frame.iter().map(|j| j.as_vec3()).collect(),
            valid: vec![true; 24],
            ..Default::default()
        })
        .id();
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/humanoid.glb"));
    // No file bytes: the rig is read from the entities the scene spawns.
    let root = app
        .world_mut()
        .spawn((
            WorldAssetRoot(scene.clone()),
            MocapRig::for_subject(subject),
        ))
        .id();
    let t0 = Instant::now();
    while !app.world().get::<MocapRig>(root).unwrap().is_bound() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the glTF scene never spawned its joints"
        );
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    app.update();
    let mut q = app.world_mut().query::<(&Name, &GlobalTransform)>();
    let hand = q
        .iter(app.world())
        .find(|(n, _)| n.as_str() == "LeftHand")
        .map(|(_, g)| g.translation())
        .unwrap();
    // The same as retargeting the pose onto the skeleton read from the file.
    let bytes = std::fs::read(format!("{assets}/rigs/humanoid.glb")).unwrap();
    let sk = wip_mocap::rig::RigSkeleton::from_gltf(&bytes, "humanoid.glb").unwrap();
    let rt = wip_mocap::rig::retarget::Retargeter::new(
        sk.clone(),
        wip_mocap::rig::retarget::HumanoidMap::for_rig(&sk, None, "h").unwrap(),
    );
    let want = rt.retarget(&frame, rt.scale_for(&frame)).world[sk.index("LeftHand").unwrap()];
    assert!((hand - want).length() < 1e-3, "{hand} vs {want}");
    assert_eq!(app.world().get::<MocapRig>(root).unwrap().problem(), None);
    // A pose of the sensor sites only cannot drive a humanoid: said (once), and the rig holds still.
    let mut pose = app.world_mut().get_mut::<MocapPose>(subject).unwrap();
    for (j, v) in pose.valid.iter_mut().enumerate() {
        *v = [0, 15, 20, 21, 10, 11].contains(&j);
    }
    app.update();
    let problem = app
        .world()
        .get::<MocapRig>(root)
        .unwrap()
        .problem()
        .map(str::to_string);
    let problem = problem.expect("a sites-only pose is reported");
    assert!(
        problem.contains("24 joints") && problem.contains("l_elbow"),
        "{problem}"
    );
}

#[test]
fn a_rig_follows_its_subject_by_name_spawned_before_it_and_again_when_it_is_replaced() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    let mut app = mocap_gltf_app(assets);
    let clip = demo(2.0);
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/humanoid.glb"));
    // The rigs come first; the subjects do not exist yet, so nothing is said.
    let root = app
        .world_mut()
        .spawn((
            WorldAssetRoot(scene.clone()),
            MocapRig::following("performer"),
        ))
        .id();
    let typo = app
        .world_mut()
        .spawn((WorldAssetRoot(scene), MocapRig::following("performr")))
        .id();
    for _ in 0..3 {
        app.update();
    }
    let rig = |app: &App, e: Entity| app.world().get::<MocapRig>(e).unwrap().clone();
    assert_eq!(rig(&app, root).problem(), None);
    assert_eq!(rig(&app, root).subject, Entity::PLACEHOLDER);
    // A subject (fed by no source here: its pose is scripted) named as a setup file would name it.
    let pose_at = |k: usize| MocapPose {
        joints: clip.frame(k).iter().map(|j| j.as_vec3()).collect(),
        valid: vec![true; 24],
        ..Default::default()
    };
    let subject = |app: &mut App, k: usize| {
        app.world_mut()
            .spawn((
                Name::new("performer"),
                MocapSubject::new(SourceId(77), "performer"),
                pose_at(k),
            ))
            .id()
    };
    let first = subject(&mut app, 9);
    let left_hand = |app: &mut App| {
        let mut q = app
            .world_mut()
            .query::<(&Name, &GlobalTransform, &ChildOf)>();
        q.iter(app.world())
            .filter(|(n, _, _)| n.as_str() == "LeftHand")
            .map(|(_, g, _)| g.translation())
            .collect::<Vec<_>>()
    };
    let t0 = Instant::now();
    while !rig(&app, root).is_bound() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the scene never spawned"
        );
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    app.update();
    assert_eq!(rig(&app, root).subject, first);
    assert_eq!(rig(&app, root).problem(), None);
    let before = left_hand(&mut app);
    // The misspelt name is said once, naming the subjects there are.
    let problem = rig(&app, typo).problem().map(str::to_string);
    let problem = problem.expect("a name no subject has is reported");
    assert!(
        problem.contains("`performr`") && problem.contains("performer"),
        "{problem}"
    );
    // The subject is replaced (a source re-opened): the rig follows the new one, which is elsewhere.
    app.world_mut().despawn(first);
    let second = subject(&mut app, 45);
    app.update();
    app.update();
    assert_eq!(rig(&app, root).subject, second);
    let after = left_hand(&mut app);
    let moved = before
        .iter()
        .zip(&after)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0f32, f32::max);
    assert!(
        moved > 0.05,
        "the hands did not follow the new subject ({moved} m)"
    );
}

#[test]
fn a_rig_that_is_not_a_humanoid_says_which_bones_it_lacks() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    let mut app = mocap_gltf_app(assets);
    let subject = app.world_mut().spawn(MocapPose::default()).id();
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/camel.glb"));
    let root = app
        .world_mut()
        .spawn((WorldAssetRoot(scene), MocapRig::for_subject(subject)))
        .id();
    let t0 = Instant::now();
    let problem = loop {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
        if let Some(p) = app.world().get::<MocapRig>(root).unwrap().problem() {
            break p.to_string();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no word on the camel"
        );
    };
    assert!(
        problem.contains("no joint found for") && problem.contains("l_knee"),
        "{problem}"
    );
    assert!(!app.world().get::<MocapRig>(root).unwrap().is_bound());
}

/// An app with the project's assets and a subject trotting as the camel for `seconds`, simulated under
/// the paper's noise over 10 m anchors and reconstructed by `solver`.
fn noisy_camel_trot(seconds: f64, seed: u64, solver: SubjectSolver) -> (App, Entity) {
    let (clip, layout) = camel_trot(seconds);
    let mut app = mocap_gltf_app(concat!(env!("CARGO_MANIFEST_DIR"), "/assets"));
    let cfg = SimConfig {
        layout,
        anchors: Anchors::square(10.0),
        noise: NoiseModel::parse("paper").unwrap(),
        seed,
    };
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(solver))
        .id();
    (app, subject)
}

/// The camel rig's scene spawned with `rig` on its root.
fn spawn_camel(app: &mut App, rig: MocapQuadruped) -> Entity {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/camel.glb"));
    app.world_mut().spawn((WorldAssetRoot(scene), rig)).id()
}

#[test]
fn the_site_tracker_tests_a_quadrupeds_paws_and_the_rig_takes_its_contacts() {
    use wip_mocap::solve::TrackerSettings;
    let solver = SubjectSolver::Track(TrackerSettings::default());
    let (mut app, subject) = noisy_camel_trot(10.0, 2, solver);
    let root = spawn_camel(&mut app, MocapQuadruped::for_subject(subject));
    let (mut checked, mut planted, mut lifted) = (0, 0, 0);
    let mut last = u64::MAX;
    for _ in 0..(9.0 / STEP) as usize {
        app.update();
        std::thread::sleep(Duration::from_millis(1));
        let pose = app.world().get::<MocapPose>(subject).unwrap();
        if pose.updates == last || pose.stance.len() < 6 {
            continue;
        }
        last = pose.updates;
        // The withers and head are no feet; every placed paw carries its stance.
        assert!(pose.stance[0].is_none() && pose.stance[1].is_none());
        let Some(paws) = (2..6)
            .map(|k| pose.stance[k].map(|s| s.planted))
            .collect::<Option<Vec<bool>>>()
        else {
            continue;
        };
        let gait = app.world().get::<MocapGait>(root).unwrap();
        if app.world().get::<MocapQuadruped>(root).unwrap().is_bound() && gait.targets.is_some() {
            assert_eq!(
                gait.contacts.to_vec(),
                paws,
                "the rig's contacts are the tracker's"
            );
            checked += 1;
        }
        planted += paws.iter().filter(|p| **p).count();
        lifted += paws.iter().filter(|p| !**p).count();
    }
    assert!(checked > 30, "{checked} poses checked");
    assert!(
        planted > 0 && lifted > 0,
        "planted {planted}, lifted {lifted}"
    );
}

#[test]
fn a_quadruped_under_noise_is_averaged_towards_its_steady_gait_unless_turned_off() {
    // MDS: each frame's own geometry, whose errors are white enough for the noise estimate to see.
    let (mut app, subject) = noisy_camel_trot(16.0, 5, SubjectSolver::Mds);
    let mut rig = |weight: f64| {
        let mut q = MocapQuadruped::for_subject(subject);
        q.gait_weight = weight;
        spawn_camel(&mut app, q)
    };
    let (averaged, off) = (rig(1.0), rig(0.0));
    let mut most = 0.0f64;
    for _ in 0..(15.0 / STEP) as usize {
        app.update();
        std::thread::sleep(Duration::from_millis(1));
        most = most.max(app.world().get::<MocapGait>(averaged).unwrap().averaging);
        assert_eq!(app.world().get::<MocapGait>(off).unwrap().averaging, 0.0);
    }
    assert!(most > 0.05, "never averaged: {most}");
    assert!(most <= 1.0);
}

#[test]
fn a_quadruped_take_replays_without_a_setup_onto_a_rig_read_from_its_scene() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    let assets = concat!(env!("CARGO_MANIFEST_DIR"), "/assets");
    // The take: a procedural trot, its sites named after the camel's joints (no layout has them).
    let (mut clip, layout) = camel_trot(8.0);
    let anchors = Anchors::square(10.0);
    clip.center_at(anchors.centroid().x, anchors.centroid().z);
    let cfg = SimConfig {
        layout,
        anchors,
        noise: NoiseModel::Clean,
        seed: 0,
    };
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("trot.csv");
    wip_mocap::recording::write_simulated(&take, &clip, &cfg, &[]).unwrap();
    let mut app = mocap_gltf_app(assets);
    // In real time: the tracker's motion model expects the animal's own pace.
    let uri = format!("replay://{}", take.display());
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add(&uri)
        .unwrap();
    let solver = SubjectSolver::Track(wip_mocap::solve::TrackerSettings::default());
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(solver))
        .id();
    let scene = app
        .world()
        .resource::<AssetServer>()
        .load(GltfAssetLabel::Scene(0).from_asset("rigs/camel.glb"));
    let root = app
        .world_mut()
        .spawn((WorldAssetRoot(scene), MocapQuadruped::for_subject(subject)))
        .id();
    let t0 = Instant::now();
    loop {
        app.update();
        std::thread::sleep(Duration::from_millis(2));
        let gait = app.world().get::<MocapGait>(root).unwrap();
        if gait.strikes.iter().all(|&s| s >= 3) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the trot never drove the rig: {gait:?}, {:?}",
            app.world().get::<MocapSubjectStatus>(subject)
        );
    }
    let pose = app.world().get::<MocapPose>(subject).unwrap();
    assert_eq!(pose.joint_names[0], cfg.layout.site_names()[0]);
    let rig = app.world().get::<MocapQuadruped>(root).unwrap();
    assert!(rig.is_bound() && rig.problem().is_none());
    assert!(
        app.world()
            .get::<MocapGait>(root)
            .unwrap()
            .targets
            .is_some()
    );
}

#[test]
fn a_live_take_is_recorded_from_the_app_and_replays_without_a_setup() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take.csv");
    let clip = demo(4.0);
    let mut app = app();
    let cfg = sim(9);
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    app.world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds));
    {
        let mut d = app.world_mut().resource_mut::<UwbDevices>();
        d.start_recording(source, "subject", &take).unwrap();
        // One take at a time, a subject the setup has, and never over an existing file.
        assert!(matches!(
            d.start_recording(source, "subject", &take),
            Err(MocapError::AlreadyRecording { .. })
        ));
    }
    for _ in 0..120 {
        app.update();
    }
    let mut d = app.world_mut().resource_mut::<UwbDevices>();
    let so_far = d.recording(source).unwrap().1;
    let (path, samples) = d.stop_recording(source).unwrap().unwrap();
    assert_eq!(samples, so_far);
    assert!(d.stop_recording(source).is_none());
    // 2 s of the simulator's 33 pairs at 30 Hz.
    assert!(samples > 1500, "{samples}");
    let rec = wip_mocap::recording::read_recording(
        std::io::BufReader::new(std::fs::File::open(&path).unwrap()),
        "take.csv",
    )
    .unwrap();
    assert_eq!(rec.samples.len() as u64, samples);
    assert_eq!(rec.sites, 6);
    assert_eq!(rec.anchors.as_ref().unwrap().len(), 3);
    // The take implies its own setup: it opens as a source with no setup given.
    let uri = format!("replay://{}?speed=max", path.display());
    assert!(d.add(&uri).is_ok());
    let e = d
        .start_recording(source, "nobody", &dir.path().join("other.csv"))
        .unwrap_err();
    assert!(
        matches!(&e, MocapError::UnknownSubject { subject, .. } if subject == "nobody"),
        "{e:?}"
    );
    assert!(e.to_string().contains("nobody"), "{e}");
    // A raw recording says nothing of who wears which tag: it needs a setup.
    let raw = dir.path().join("raw.csv");
    std::fs::write(
        &raw,
        "# wip_mocap recording v1\nt,node_a,node_b,distance_m,quality\n0.0,A,B,1.0,1.0\n",
    )
    .unwrap();
    assert!(matches!(
        d.add(&format!("replay://{}", raw.display())),
        Err(MocapError::NeedsSetup { .. })
    ));
    assert!(matches!(d.add("nonsense://x"), Err(MocapError::Source(_))));
    exported_onto_the_humanoid(&path, &raw);
}

/// The take exported off the frame loop (WiP-H, fixed-lag) as an animated glTF and BVH beside it; a take
/// without anchors is refused, naming its file.
#[cfg(feature = "wip-runtime")]
fn exported_onto_the_humanoid(take: &std::path::Path, raw: &std::path::Path) {
    let mut export = TakeExport::start(take, None);
    let t0 = Instant::now();
    let done = loop {
        if let Some(done) = export.poll() {
            break done.unwrap();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the export never finished"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(export.poll().is_none(), "the outcome is given once");
    let (glb, bvh) = export.outputs();
    assert_eq!(glb, take.with_extension("glb"));
    // 2 s recorded: ~60 frames at 30 Hz, each with a pose after the start-up.
    assert!(done.report.frames >= 50, "{:?}", done.report);
    assert!(done.report.frames_without_pose < 10, "{:?}", done.report);
    let doc = gltf::Gltf::from_slice(&std::fs::read(glb).unwrap()).unwrap();
    assert_eq!(doc.animations().count(), 1);
    let text = std::fs::read_to_string(bvh).unwrap();
    let frames: usize = text
        .lines()
        .find_map(|l| l.strip_prefix("Frames:"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap();
    assert_eq!(frames, done.report.frames);
    let e = TakeExport::start(raw, None).wait().unwrap_err();
    assert!(matches!(e, MocapError::Export(_)), "{e:?}");
    assert!(e.to_string().contains("raw.csv"), "{e}");
}

#[cfg(not(feature = "wip-runtime"))]
fn exported_onto_the_humanoid(_: &std::path::Path, _: &std::path::Path) {
    eprintln!("skipped: exporting a take needs the wip-runtime feature (WiP-H)");
}

#[test]
fn a_rig_with_unknown_names_binds_with_a_bone_map() {
    use bevy::gltf::GltfAssetLabel;
    use bevy::world_serialization::WorldAssetRoot;
    use wip_mocap::rig::conventions::Convention;
    // The humanoid with opaque bone names (the VRM test rig: its declaration is in the file, not in the
    // spawned entities, so the scene-read rig needs a map).
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("opaque.glb"),
        Convention::Vrm1.to_glb().unwrap(),
    )
    .unwrap();
    let mut app = mocap_gltf_app(&dir.path().display().to_string());
    let clip = demo(2.0);
    let subject = app
        .world_mut()
        .spawn(MocapPose {
            joints: clip.frame(5).iter().map(|j| j.as_vec3()).collect(),
            valid: vec![true; 24],
            ..Default::default()
        })
        .id();
    let map: wip_mocap::motion::MapFile = toml::from_str(
        r#"[joints]
pelvis = "bone_00"
neck = "bone_04"
head = "bone_05"
l_collar = "bone_06"
l_shoulder = "bone_07"
l_elbow = "bone_08"
l_wrist = "bone_09"
l_hip = "bone_10"
l_knee = "bone_11"
l_ankle = "bone_12"
l_foot = "bone_13"
r_collar = "bone_14"
r_shoulder = "bone_15"
r_elbow = "bone_16"
r_wrist = "bone_17"
r_hip = "bone_18"
r_knee = "bone_19"
r_ankle = "bone_20"
r_foot = "bone_21"
"#,
    )
    .unwrap();
    let load = |app: &mut App| {
        app.world()
            .resource::<AssetServer>()
            .load(GltfAssetLabel::Scene(0).from_asset("opaque.glb"))
    };
    let (s1, s2) = (load(&mut app), load(&mut app));
    let mapped = app
        .world_mut()
        .spawn((
            WorldAssetRoot(s1),
            MocapRig::for_subject(subject).with_map(map).unwrap(),
        ))
        .id();
    let unmapped = app
        .world_mut()
        .spawn((WorldAssetRoot(s2), MocapRig::for_subject(subject)))
        .id();
    let t0 = Instant::now();
    loop {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
        let w = app.world();
        if w.get::<MocapRig>(mapped).unwrap().is_bound()
            && w.get::<MocapRig>(unmapped).unwrap().problem().is_some()
        {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the scenes never bound"
        );
    }
    let problem = app
        .world()
        .get::<MocapRig>(unmapped)
        .unwrap()
        .problem()
        .unwrap()
        .to_string();
    assert!(problem.contains("no joint found for"), "{problem}");
    assert_eq!(app.world().get::<MocapRig>(mapped).unwrap().problem(), None);
    // Saved for next time: the bound rig's map, written out and read back, binds a fresh copy.
    let saved = dir.path().join("opaque.map.toml");
    let bone_map = app
        .world()
        .get::<MocapRig>(mapped)
        .unwrap()
        .bone_map()
        .unwrap();
    std::fs::write(&saved, bone_map.to_toml()).unwrap();
    assert!(
        MocapRig::for_subject(subject).bone_map().is_none(),
        "unbound: no map yet"
    );
    let s3 = load(&mut app);
    let again = app
        .world_mut()
        .spawn((
            WorldAssetRoot(s3),
            MocapRig::for_subject(subject)
                .with_map_file(&saved)
                .unwrap(),
        ))
        .id();
    let t0 = Instant::now();
    while !app.world().get::<MocapRig>(again).unwrap().is_bound() {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the saved map never bound"
        );
    }
    // No file: the rig as it was; a broken one: a map error naming it.
    let missing = dir.path().join("none.toml");
    assert!(
        MocapRig::for_subject(subject)
            .with_map_file(&missing)
            .is_ok()
    );
    std::fs::write(&missing, "[joints]\npelvis = 3\n").unwrap();
    assert!(matches!(
        MocapRig::for_subject(subject).with_map_file(&missing),
        Err(MocapError::Map(m)) if m.to_string().contains("none.toml")
    ));
}

#[test]
fn a_placement_check_listens_to_a_standing_performer_and_says_what_it_found() {
    let mut rng = wip_mocap::sim::rng::Rng::new(4);
    let clip = wip_mocap::pipeline::calibrate::standing_clip(6.0, 30.0, &mut rng);
    let mut app = app();
    let mut cfg = sim(3);
    cfg.noise = NoiseModel::parse("paper").unwrap();
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    {
        let mut d = app.world_mut().resource_mut::<UwbDevices>();
        assert!(d.placement_check(source).is_none());
        assert!(matches!(
            d.start_placement_check(source, "nobody", 3.0),
            Err(MocapError::UnknownSubject { .. })
        ));
        d.start_placement_check(source, "subject", 3.0).unwrap();
    }
    let mut saw_progress = false;
    for _ in 0..(5.0 / STEP) as usize {
        app.update();
        let d = app.world().resource::<UwbDevices>();
        match d.placement_check(source).unwrap() {
            PlacementStatus::Running { progress, .. } => saw_progress |= progress > 0.2,
            PlacementStatus::Done { subject, result } => {
                assert_eq!(subject, "subject");
                let report = result.as_ref().unwrap();
                assert!(report.findings.is_empty(), "{:?}", report.findings);
                assert!(report.seconds > 2.5, "{}", report.seconds);
                assert!(saw_progress);
                return;
            }
        }
    }
    panic!("the check never finished");
}

#[test]
fn the_tags_find_their_sites_from_a_walk() {
    let clip = demo(12.0);
    let mut app = app();
    let mut cfg = sim(6);
    cfg.noise = NoiseModel::parse("paper").unwrap();
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    app.world_mut()
        .resource_mut::<UwbDevices>()
        .start_tag_assignment(source, "subject", 10.0)
        .unwrap();
    for _ in 0..(12.0 / STEP) as usize {
        app.update();
        let d = app.world().resource::<UwbDevices>();
        if let AssignStatus::Done { result, .. } = d.tag_assignment(source).unwrap() {
            let a = result.as_ref().unwrap();
            // The simulator's tags are named after their sites.
            for s in &a.sites {
                assert_eq!(s.site, s.tag, "{a:?}");
            }
            // The built-in walk swings its hands and feet behind the pelvis, which the sides' decision
            // reads as doubt: right, but with a low confidence (a raised hand settles it).
            assert!((0.0..=1.0).contains(&a.confidence), "{a:?}");
            assert_eq!(a.decisions.len(), 5, "{a:?}");
            return;
        }
    }
    panic!("the assignment never finished");
}

#[test]
fn the_prompt_settles_the_sides_and_the_assignment_is_used_and_saved() {
    use wip_mocap::skeleton::smpl;
    // 12 s of the walk, then 4 s standing still as the prompt asks: the right hand 20 cm above the
    // head, the left at the shoulder, the right knee lifted (the foot 30 cm up).
    let mut clip = demo(12.0);
    let n = clip.skeleton.len();
    let mut pose = clip.frame(clip.frame_count() - 1).to_vec();
    pose[smpl::R_WRIST] = pose[smpl::R_SHOULDER].with_y(pose[smpl::HEAD].y + 0.2);
    pose[smpl::L_WRIST] = pose[smpl::L_SHOULDER];
    pose[smpl::R_FOOT].y += 0.3;
    for _ in 0..(4.0 * clip.fps) as usize {
        clip.joints.extend_from_slice(&pose);
    }
    assert_eq!(clip.joints.len() % n, 0);
    let mut app = app();
    let mut cfg = sim(6);
    cfg.noise = NoiseModel::parse("paper").unwrap();
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_simulated(&clip, &cfg);
    let subject = app
        .world_mut()
        .spawn(MocapSubject::new(source, "subject").with_solver(SubjectSolver::Mds))
        .id();
    let mut d = app.world_mut().resource_mut::<UwbDevices>();
    // Nothing to settle, use or save before an assignment has finished.
    assert!(matches!(
        d.start_raised_hand(source, 3.0),
        Err(MocapError::NoResult { .. })
    ));
    assert!(matches!(
        d.use_tag_assignment(source),
        Err(MocapError::NoResult { .. })
    ));
    d.start_tag_assignment(source, "subject", 10.0).unwrap();
    let step = |app: &mut App| {
        app.update();
    };
    let mut frames = 0;
    while !matches!(
        app.world().resource::<UwbDevices>().tag_assignment(source),
        Some(AssignStatus::Done { .. })
    ) {
        step(&mut app);
        frames += 1;
        assert!(
            frames < (13.0 / STEP) as usize,
            "the assignment never finished"
        );
    }
    // Past the walk, into the standing: the prompt listens while the hand is up.
    while (frames as f64) * STEP < 12.3 {
        step(&mut app);
        frames += 1;
    }
    app.world_mut()
        .resource_mut::<UwbDevices>()
        .start_raised_hand(source, 3.0)
        .unwrap();
    let settled = loop {
        step(&mut app);
        frames += 1;
        assert!(frames < (16.0 / STEP) as usize, "the prompt never finished");
        let d = app.world().resource::<UwbDevices>();
        if let Some(AssignStatus::Done { result, .. }) = d.raised_hand(source) {
            break result.clone().unwrap();
        }
    };
    // The simulator's tags are named after their sites; the sides now rest on the raised hand.
    for s in &settled.sites {
        assert_eq!(s.site, s.tag, "{settled:?}");
    }
    let sides = settled
        .decision(DecisionKind::LeftAndRight)
        .expect("a decision on the sides");
    assert_eq!(
        sides.what, "left and right: the raised right hand",
        "{sides:?}"
    );
    assert!(sides.confidence > 0.9, "{sides:?}");
    assert!(
        settled
            .decisions
            .iter()
            .any(|d| d.kind == DecisionKind::Pairing && d.what.contains("lifted right knee")),
        "the feet are settled by the knee: {settled:?}"
    );
    let d = app.world().resource::<UwbDevices>();
    match d.tag_assignment(source) {
        Some(AssignStatus::Done { result, .. }) => assert_eq!(result.as_ref().unwrap(), &settled),
        other => panic!("{other:?}"),
    }
    // Saving needs a file: the source's own, or one named.
    assert!(matches!(
        d.save_tag_assignment(source, None),
        Err(MocapError::NoSetupFile { .. })
    ));
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("studio.toml");
    let setup = &d.get(source).unwrap().setup;
    let mut text = String::from("# the studio\n[anchors]\n");
    for (name, (id, p)) in ["anchor_o", "anchor_x", "anchor_z"]
        .iter()
        .zip(setup.anchor_ids.iter().zip(&setup.anchors.positions))
    {
        text += &format!(
            "{name} = {{ id = \"{id}\", position = [{}, {}, {}] }}\n",
            p.x, p.y, p.z
        );
    }
    text += "\n[[subject]]\nname = \"subject\"\nlayout = \"feet\"\n";
    std::fs::write(&file, text).unwrap();
    let mut d = app.world_mut().resource_mut::<UwbDevices>();
    d.set_setup_file(source, &file).unwrap();
    assert_eq!(d.save_tag_assignment(source, None).unwrap(), file);
    let written = std::fs::read_to_string(&file).unwrap();
    assert!(written.starts_with("# the studio"), "{written}");
    let parsed = wip_mocap::device::setup::CaptureSetup::parse(
        &written,
        "studio.toml",
        &wip_mocap::skeleton::LayoutRegistry::default(),
    )
    .unwrap();
    assert_eq!(parsed.subjects[0].site_ids, setup_site_ids(&settled));
    // Used in the app: the subject is set up again and goes on.
    d.use_tag_assignment(source).unwrap();
    let before = app.world().get::<MocapPose>(subject).unwrap().updates;
    for _ in 0..20 {
        step(&mut app);
    }
    let after = app.world().get::<MocapPose>(subject).unwrap().updates;
    assert!(
        after > before,
        "no poses after the setup changed ({before} → {after})"
    );
    assert!(matches!(
        app.world_mut()
            .resource_mut::<UwbDevices>()
            .save_anchor_survey(source, None),
        Err(MocapError::NoResult { .. })
    ));
}

/// The assignment's tags in the `feet` layout's site order.
fn setup_site_ids(a: &wip_mocap::calibrate::assign::Assignment) -> Vec<String> {
    SensorLayout::feet()
        .site_names()
        .iter()
        .map(|s| a.tag_of(s).unwrap().to_string())
        .collect()
}

#[test]
fn the_anchors_survey_themselves_from_a_source_that_ranges_them() {
    let mut app = app();
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        // Paced at ten times real time (`speed=max` could overflow the source's channel on a slow test
        // machine); a paced source stamps its samples on the live clock, so 1 s of them holds 10 s of
        // ranges, what the survey's target is stated for.
        .add("sim://demo?anchor_ranges=1&speed=10&noise=paper")
        .unwrap();
    // The setup's anchors (a 3 m square) within 5 cm.
    let surveyed = survey_within(&mut app, source, 0.05);
    let mut d = app.world_mut().resource_mut::<UwbDevices>();
    // Used from now on: the setup's anchors are the surveyed ones.
    d.use_anchor_survey(source).unwrap();
    assert_eq!(d.get(source).unwrap().setup.anchors.positions, surveyed);
    assert!(matches!(
        app.world_mut()
            .resource_mut::<UwbDevices>()
            .start_anchor_survey(SourceId(999), 5.0),
        Err(MocapError::UnknownSource(_))
    ));
}

#[test]
fn a_survey_finishes_though_its_source_goes_quiet_right_after_its_seconds() {
    use wip_mocap::device::{DeviceSample, SourceHandle};
    let mut app = app();
    let setup =
        wip_mocap::device::setup::CaptureSetup::by_name(SensorLayout::feet(), Anchors::square(3.0));
    let (ids, positions) = (setup.anchor_ids.clone(), setup.anchors.positions.clone());
    // 1.2 s of the anchors' exact ranges at 30 Hz, then nothing more (still connected) until the test ends.
    let (_hold, wait) = crossbeam_channel::bounded::<()>(1);
    let handle = SourceHandle::spawn("anchors", 4096, move |out| {
        for f in 0..=36 {
            for i in 0..ids.len() {
                for j in i + 1..ids.len() {
                    out.sample(DeviceSample {
                        t: f as f64 / 30.0,
                        a: ids[i].clone(),
                        b: ids[j].clone(),
                        distance_m: (positions[i] - positions[j]).length(),
                        quality: 1.0,
                        rssi_dbm: None,
                    });
                }
            }
        }
        let _ = wait.recv();
    });
    let source = app
        .world_mut()
        .resource_mut::<UwbDevices>()
        .add_handle(handle, setup);
    survey_within(&mut app, source, 0.01);
}

/// Surveys `source`'s anchors for 1 s of its samples, stepping `app` until the result comes back (20 s at
/// most), checks every anchor within `tolerance_m` of the setup's and returns the surveyed positions.
fn survey_within(app: &mut App, source: SourceId, tolerance_m: f64) -> Vec<glam::DVec3> {
    app.world_mut()
        .resource_mut::<UwbDevices>()
        .start_anchor_survey(source, 1.0)
        .unwrap();
    let t0 = Instant::now();
    loop {
        app.update();
        std::thread::sleep(Duration::from_millis(2));
        let d = app.world().resource::<UwbDevices>();
        if let SurveyStatus::Done { result, .. } = d.anchor_survey(source).unwrap() {
            let r = result.as_ref().unwrap();
            let truth = &d.get(source).unwrap().setup.anchors.positions;
            for (a, t) in r.anchors.iter().zip(truth) {
                assert!((a.position - *t).length() < tolerance_m, "{a:?} vs {t}");
            }
            return r.anchors.iter().map(|a| a.position).collect();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the survey's result never came back"
        );
    }
}

#[test]
fn a_source_repeating_one_error_is_reported_once_a_second() {
    use wip_mocap::device::{SourceHandle, SourceStatus};
    let mut app = app();
    #[derive(Resource, Default)]
    struct Errors(Vec<String>);
    app.init_resource::<Errors>()
        .add_observer(|e: On<DeviceError>, mut seen: ResMut<Errors>| {
            seen.0.push(e.message.clone())
        });
    // A source that floods the same error, then another one, then waits to be told to repeat.
    let (go, wait) = crossbeam_channel::bounded::<()>(1);
    let handle = SourceHandle::spawn("flood", 1024, move |out| {
        for _ in 0..50 {
            out.status(SourceStatus::Error("bad checksum".into()));
        }
        out.status(SourceStatus::Error("unplugged".into()));
        let _ = wait.recv();
        out.status(SourceStatus::Error("unplugged".into()));
        out.status(SourceStatus::Error("unplugged".into()));
    });
    let setup =
        wip_mocap::device::setup::CaptureSetup::by_name(SensorLayout::feet(), Anchors::square(3.0));
    app.world_mut()
        .resource_mut::<UwbDevices>()
        .add_handle(handle, setup);
    for _ in 0..10 {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        app.world().resource::<Errors>().0,
        vec!["bad checksum".to_string(), "unplugged".to_string()]
    );
    // Over a second of app time later the same error is news again, once.
    for _ in 0..70 {
        app.update();
    }
    go.send(()).unwrap();
    for _ in 0..10 {
        app.update();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(
        app.world().resource::<Errors>().0,
        vec![
            "bad checksum".to_string(),
            "unplugged".to_string(),
            "unplugged".to_string()
        ]
    );
}
