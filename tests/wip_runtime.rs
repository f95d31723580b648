//! The WiP runtime against the Python reference loop (fixtures in tests/fixtures/wip, written by
//! `python -m wip_train.fixture`), on both backends, and on bad input.
//!
//! `ort`'s backend is process-global, so each backend's parity run happens in a child process (this test
//! binary re-run with `WIP_PARITY_CHILD=<backend>`). ONNX Runtime is looked for as the runtime does
//! (`ORT_DYLIB_PATH`, then Python's `onnxruntime`); when no library is found its half is skipped through
//! the skip log (a failure where `WIP_REQUIRE` names `onnxruntime`, as CI's does); once one is found, any
//! failure of that half is a failure.
#![cfg(feature = "wip-runtime")]

use glam::DVec3;
use std::path::{Path, PathBuf};
use wip_mocap::pwd::PwdFrame;
use wip_mocap::skeleton::{Anchors, SensorLayout};
use wip_mocap::solve::smoothing::{FixedLag, OneEuro, Smoothing};
use wip_mocap::solve::wip::{Backend, WipModel, WipOptions, WipSolver};
use wip_mocap::solve::{SolveError, Solver};

#[path = "../plugin/test_support.rs"]
mod test_support;
use test_support::{Need, skip};

/// Rust vs the Python reference loop, per coordinate in metres. Both run the same float32 graph; what
/// differs is kernel order and the float64 prior around it: the fixtures measure up to 2.1e-6 m (a few
/// ulps of metre-scale float32 values, grown over an autoregressive stream). 1e-5 leaves room for another
/// CPU's kernels and catches any real divergence, which starts at millimetres.
const TOLERANCE: f64 = 1e-5;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/wip")
}

struct Stream {
    model: String,
    anchors: Anchors,
    smoothing: OneEuro,
    frames: Vec<PwdFrame>,
    raw: Vec<Option<Vec<f64>>>,
    smoothed: Vec<Option<Vec<f64>>>,
}

fn read_stream(name: &str) -> Stream {
    let text = std::fs::read_to_string(fixtures().join(name)).expect("fixture");
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let a: Vec<Vec<f64>> = serde_json::from_value(v["anchors"].clone()).unwrap();
    let anchors = Anchors::new(a[1][0], DVec3::new(a[2][0], a[2][1], a[2][2]));
    let m = v["nodes"].as_u64().unwrap() as usize;
    let fps = v["fps"].as_f64().unwrap();
    let frames = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let distances: Vec<f64> = f["distances"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap_or(f64::NAN))
                .collect();
            let mask: Vec<bool> = f["mask"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_i64() == Some(1))
                .collect();
            PwdFrame {
                t: k as f64 / fps,
                sites: m - 3,
                anchors: 3,
                distances,
                mask,
                quality: Vec::new(),
            }
        })
        .collect();
    let poses =
        |key: &str| -> Vec<Option<Vec<f64>>> { serde_json::from_value(v[key].clone()).unwrap() };
    Stream {
        model: v["model"].as_str().unwrap().into(),
        anchors,
        smoothing: {
            let s: [f64; 3] = serde_json::from_value(v["smoothing"].clone()).unwrap();
            OneEuro {
                min_cutoff_hz: s[0],
                beta: s[1],
                derivative_cutoff_hz: s[2],
            }
        },
        frames,
        raw: poses("poses_raw"),
        smoothed: poses("poses_smoothed"),
    }
}

fn model_path(stream: &Stream) -> PathBuf {
    let local = fixtures().join(&stream.model);
    if local.exists() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("assets/models")
            .join(&stream.model)
    }
}

const STREAMS: [&str; 3] = [
    "stream_tiny_h.json",
    "stream_wip_h_feet.json",
    "stream_wip_si.json",
];

/// Runs every fixture stream on `backend`; returns, per stream and smoothing setting (off, then on), the flat node
/// positions (anchor frame = world frame for these anchors) or None where no pose came.
fn run_streams(backend: Backend) -> Vec<Vec<Option<Vec<f64>>>> {
    let mut out = Vec::new();
    for name in STREAMS {
        let s = read_stream(name);
        let model = WipModel::from_file(model_path(&s)).unwrap();
        let nodes = model.contract.nodes();
        let body = model.contract.body_nodes();
        for smoothing in [None, Some(Smoothing::OneEuro(s.smoothing))] {
            let mut opts = WipOptions::new(s.anchors.clone());
            opts.backend = backend;
            opts.smoothing = smoothing;
            // The Python reference has no site fusion (a Rust-side output stage).
            opts.site_fusion = None;
            let mut solver = WipSolver::new(&model, SensorLayout::feet(), opts).unwrap();
            let site_joints = SensorLayout::feet().site_joints();
            let mut poses = Vec::new();
            for f in &s.frames {
                poses.push(match solver.step(0, f) {
                    Ok(p) => {
                        // Compare the body nodes the model outputs (anchors are not part of a Pose).
                        let pts: Vec<DVec3> = if nodes == body + 3 && body == 24 {
                            p.joints.clone()
                        } else {
                            site_joints.iter().map(|&j| p.joints[j]).collect()
                        };
                        Some(pts.iter().flat_map(|q| [q.x, q.y, q.z]).collect())
                    }
                    Err(SolveError::NotEnoughData { .. }) => None,
                    Err(e) => panic!("{name}: {e}"),
                });
            }
            out.push(poses);
        }
    }
    out
}

fn max_diff(a: &[Option<Vec<f64>>], b: &[Option<Vec<f64>>], what: &str) -> f64 {
    assert_eq!(a.len(), b.len(), "{what}: frame counts");
    let mut worst: f64 = 0.0;
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        match (x, y) {
            (None, None) => {}
            (Some(x), Some(y)) => {
                // Rust poses hold the body nodes; the reference also lists the anchors after them.
                assert!(x.len() <= y.len(), "{what}: frame {k}: node counts");
                for (p, q) in x.iter().zip(y) {
                    worst = worst.max((p - q).abs());
                }
            }
            _ => panic!("{what}: frame {k}: one side has a pose, the other none"),
        }
    }
    worst
}

/// Child mode: run the streams on the backend named in the environment and write them out. Ignored in a
/// plain run (it shows as such, not as a pass): `both_backends_match_the_python_reference` runs it.
#[test]
#[ignore = "the child process of both_backends_match_the_python_reference, which runs it"]
fn parity_child() {
    let backend = std::env::var("WIP_PARITY_CHILD")
        .expect("parity_child runs only as the child of both_backends_match_the_python_reference");
    let out = std::env::var("WIP_PARITY_OUT").unwrap();
    let runs = run_streams(Backend::parse(&backend).unwrap());
    std::fs::write(out, serde_json::to_string(&runs).unwrap()).unwrap();
}

fn run_child(backend: &str) -> Result<Vec<Vec<Option<Vec<f64>>>>, String> {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("poses.json");
    let o = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "parity_child",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("WIP_PARITY_CHILD", backend)
        .env("WIP_PARITY_OUT", &out)
        .output()
        .unwrap();
    if !o.status.success() {
        return Err(format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ));
    }
    Ok(serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap())
}

#[test]
fn both_backends_match_the_python_reference() {
    let mut expected = Vec::new();
    for name in STREAMS {
        let s = read_stream(name);
        // The fixtures hold the runtime's default, so the parity covers what users get.
        assert_eq!(
            s.smoothing,
            OneEuro::default(),
            "{name}: smoothing settings"
        );
        expected.push(s.raw);
        expected.push(s.smoothed);
    }
    let tract = run_child("tract").expect("tract always runs");
    assert_eq!(tract.len(), expected.len(), "tract: runs");
    for (k, (got, want)) in tract.iter().zip(&expected).enumerate() {
        let d = max_diff(got, want, &format!("tract, run {k}"));
        eprintln!(
            "tract vs Python, {} (smoothing {}): max |Δ| = {d:.2e} m",
            STREAMS[k / 2],
            if k % 2 == 1 { "on" } else { "off" }
        );
        assert!(
            d < TOLERANCE,
            "tract vs Python, run {k} ({}): {d}",
            STREAMS[k / 2]
        );
    }
    // Only a machine without the library skips the ONNX Runtime half; once a library is found, any failure
    // of the child (a crash, a load error, a wrong answer) fails the test.
    if wip_mocap::solve::wip::onnxruntime_candidates().is_empty() {
        skip(
            Need::OnnxRuntime,
            "both_backends_match_the_python_reference (onnxruntime half; tract was checked)",
            "no libonnxruntime found (set ORT_DYLIB_PATH, or `pip install onnxruntime`)",
        );
        return;
    }
    let ort = run_child("onnxruntime")
        .unwrap_or_else(|why| panic!("ONNX Runtime was found but its parity run failed:\n{why}"));
    assert_eq!(ort.len(), expected.len(), "onnxruntime: runs");
    for (k, want) in expected.iter().enumerate() {
        let d = max_diff(&ort[k], want, &format!("onnxruntime, run {k}"));
        assert!(d < TOLERANCE, "onnxruntime vs Python, run {k}: {d}");
        let e = max_diff(&ort[k], &tract[k], &format!("backends, run {k}"));
        eprintln!(
            "onnxruntime vs Python {d:.2e} m, vs tract {e:.2e} m ({}, smoothing {})",
            STREAMS[k / 2],
            if k % 2 == 1 { "on" } else { "off" }
        );
        assert!(e < TOLERANCE, "onnxruntime vs tract, run {k}: {e}");
    }
}

// ---- bad input (in this process, on whichever backend `Auto` finds) ----

fn tiny() -> WipModel {
    WipModel::from_file(fixtures().join("tiny_h.onnx")).unwrap()
}

fn solver(smoothing: Option<Smoothing>) -> WipSolver {
    let mut opts = WipOptions::new(Anchors::square(3.0));
    opts.smoothing = smoothing;
    WipSolver::new(&tiny(), SensorLayout::feet(), opts).unwrap()
}

fn walk(count: usize) -> Vec<PwdFrame> {
    wip_mocap::pipeline::bench::demo_frames(&SensorLayout::feet(), &Anchors::square(3.0), count, 3)
}

fn finite(p: &wip_mocap::solve::Pose) -> bool {
    p.joints.iter().all(|j| j.is_finite()) && p.confidence.is_finite()
}

#[test]
fn nan_infinite_and_negative_distances_are_masked_never_nan() {
    let mut s = solver(Some(Smoothing::default()));
    let frames = walk(40);
    let mut rejected = 0;
    for (k, f) in frames.iter().enumerate() {
        let mut f = f.clone();
        let n = f.nodes();
        let bad = [f64::NAN, f64::INFINITY, -0.3, f64::NEG_INFINITY][k % 4];
        f.distances[2 * n + 4] = bad;
        f.distances[4 * n + 2] = bad;
        rejected += 1;
        let p = s.step(0, &f).unwrap();
        assert!(finite(&p), "frame {k}");
        assert!(p.confidence < 1.0);
    }
    assert_eq!(s.rejected_distances(), rejected);
}

#[test]
fn all_pairs_masked_holds_the_last_pose_or_says_not_enough_data() {
    let mut s = solver(None);
    let frames = walk(10);
    let anchors = Anchors::square(3.0);
    let empty = PwdFrame::new(0.0, 6, &anchors);
    assert!(matches!(
        s.step(0, &empty),
        Err(SolveError::NotEnoughData { .. })
    ));
    let p = s.step(0, &frames[1]).unwrap();
    let mut held = PwdFrame::new(frames[2].t, 6, &anchors);
    held.t = frames[2].t;
    let q = s.step(0, &held).unwrap();
    assert_eq!(q.joints, p.joints);
    assert_eq!(q.confidence, 0.0);
    assert!(s.step(0, &frames[3]).is_ok());
}

#[test]
fn no_pose_before_the_first_pelvis_head_distance() {
    let mut s = solver(None);
    let mut f = walk(2)[1].clone();
    f.clear(0, 1);
    assert!(matches!(
        s.step(0, &f),
        Err(SolveError::NotEnoughData { .. })
    ));
}

#[test]
fn further_anchors_reach_the_site_tracker_and_not_the_model() {
    let (three, four) = (
        Anchors::square(3.0),
        Anchors::square(3.0)
            .with_extra("anchor_up", glam::DVec3::new(3.0, 2.5, 3.0))
            .unwrap(),
    );
    let frames = wip_mocap::pipeline::bench::demo_frames(&SensorLayout::feet(), &four, 30, 3);
    assert_eq!(frames[0].anchors, 4);
    let run = |anchors: &Anchors, fusion: bool, reference_only: bool| {
        let mut opts = WipOptions::new(anchors.clone());
        if !fusion {
            opts.site_fusion = None;
        }
        let mut s = WipSolver::new(&tiny(), SensorLayout::feet(), opts).unwrap();
        frames
            .iter()
            .map(|f| {
                let f = if reference_only {
                    f.reference_frame().into_owned()
                } else {
                    f.clone()
                };
                s.step(0, &f).unwrap().joints
            })
            .collect::<Vec<_>>()
    };
    // Without fusion the model alone answers, from the reference anchors: bit for bit the same poses.
    assert_eq!(run(&four, false, false), run(&three, false, true));
    // With fusion the tracker ranges against the fourth anchor too, and the poses move.
    assert_ne!(run(&four, true, false), run(&three, true, true));
}

#[test]
fn wrong_frame_shapes_are_errors() {
    let mut s = solver(None);
    let f = PwdFrame::new(0.0, 4, &Anchors::square(3.0));
    assert!(matches!(
        s.step(0, &f),
        Err(SolveError::WrongShape {
            expected: 6,
            got: 4
        })
    ));
    let mut g = walk(2)[1].clone();
    g.distances.pop();
    assert!(matches!(s.step(0, &g), Err(SolveError::WrongShape { .. })));
}

#[test]
fn batched_subjects_match_one_at_a_time() {
    let frames = walk(30);
    let mut one = solver(Some(Smoothing::default()));
    let mut many = solver(Some(Smoothing::default()));
    for k in 0..10 {
        let batch: Vec<(u32, &PwdFrame)> =
            (0..3).map(|s| (s, &frames[k + 5 * s as usize])).collect();
        let got = many.step_many(&batch);
        assert_eq!(many.last_timing().batch, 3);
        for (s, f) in &batch {
            let want = one.step(*s, f).unwrap();
            let got = got[*s as usize].as_ref().unwrap();
            for (a, b) in got.joints.iter().zip(&want.joints) {
                assert!((*a - *b).length() < 1e-5, "subject {s}, step {k}");
            }
        }
    }
    let dup = many.step_many(&[(0, &frames[20]), (0, &frames[21])]);
    assert!(dup[0].is_ok() && matches!(dup[1], Err(SolveError::Runtime(_))));
}

#[test]
fn a_gap_longer_than_the_reset_time_starts_afresh() {
    let frames = walk(40);
    let mut s = solver(None);
    for f in &frames[..20] {
        s.step(0, f).unwrap();
    }
    let mut late = frames[30].clone();
    late.t += 2.0;
    let after_gap = s.step(0, &late).unwrap();
    let mut fresh = solver(None);
    // A fresh subject's scale starts from this frame too.
    let cold = fresh.step(0, &late).unwrap();
    for (a, b) in after_gap.joints.iter().zip(&cold.joints) {
        assert!((*a - *b).length() < 1e-6);
    }
}

#[test]
fn a_model_with_a_nan_weight_is_refused_at_load() {
    // tests/fixtures/wip/tiny_h_nan.onnx: tiny_h.onnx with one weight set to NaN (wip_train.fixture).
    let broken = WipModel::from_file(fixtures().join("tiny_h_nan.onnx")).unwrap();
    let e = WipSolver::new(
        &broken,
        SensorLayout::feet(),
        WipOptions::new(Anchors::square(3.0)),
    )
    .err()
    .expect("refused");
    assert!(
        matches!(e, wip_mocap::solve::wip::WipError::Probe { .. }),
        "{e}"
    );
    assert!(
        e.to_string().contains("tiny_h_nan.onnx") && e.to_string().contains("non-finite"),
        "{e}"
    );
    // The probe leaves a healthy solver as if it had never run.
    let s = solver(None);
    assert_eq!((s.rejected_distances(), s.rejected_scale_ranges()), (0, 0));
}

#[test]
fn a_model_for_another_layout_is_refused_by_name() {
    let e = WipSolver::new(
        &tiny(),
        SensorLayout::knees(),
        WipOptions::new(Anchors::square(3.0)),
    )
    .err()
    .expect("refused");
    assert!(
        e.to_string().contains("knees") && e.to_string().contains("trained on"),
        "{e}"
    );
    let mut opts = WipOptions::new(Anchors::square(3.0));
    opts.smoothing = Some(Smoothing::OneEuro(OneEuro {
        beta: f64::NAN,
        ..OneEuro::default()
    }));
    assert!(WipSolver::new(&tiny(), SensorLayout::feet(), opts.clone()).is_err());
    opts.smoothing = Some(Smoothing::FixedLag(FixedLag { delay_s: 0.0 }));
    assert!(WipSolver::new(&tiny(), SensorLayout::feet(), opts).is_err());
}

/// The built-in 10 s demo walk at 30 fps, and an evaluation setup for it: `feet` layout, 3 m anchor square,
/// `noise`, seed 0.
fn demo_walk(
    noise: wip_mocap::sim::NoiseModel,
) -> (
    wip_mocap::motion::Clip,
    wip_mocap::pipeline::eval::EvalConfig,
) {
    use wip_mocap::motion::{ClipOptions, clip_from_bvh};
    let clip = clip_from_bvh(
        &wip_mocap::motion::demo::demo_bvh(10.0),
        "demo",
        "<demo>",
        &ClipOptions {
            fps: Some(30.0),
            ..ClipOptions::default()
        },
    )
    .unwrap();
    let cfg = wip_mocap::pipeline::eval::EvalConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        placement: wip_mocap::pipeline::eval::Placement::Centred,
        noise,
        seed: 0,
        pair_timeout_s: 0.2,
    };
    (clip, cfg)
}

#[test]
fn the_shipped_model_reconstructs_the_demo_walk() {
    use wip_mocap::pipeline::eval::evaluate_clip;
    let (clip, cfg) = demo_walk(wip_mocap::sim::NoiseModel::parse("clean").unwrap());
    let mut wip = WipSolver::new(
        &WipModel::builtin_human(),
        SensorLayout::feet(),
        WipOptions::new(cfg.anchors.clone()),
    )
    .unwrap();
    let m = evaluate_clip(&clip, &mut wip, 0, &cfg);
    let (pe, eee) = (m.pe.unwrap() * 100.0, m.eee.unwrap() * 100.0);
    eprintln!("built-in WiP-H on the clean demo walk: PE {pe:.2} cm, EEE {eee:.2} cm");
    assert_eq!(m.frames_without_pose, 0);
    // Measured: PE 7.07, EEE 6.65 cm. Not near zero: with the defaults the sites are fused with the site
    // tracker, which trails exact ranges by 3–6 cm by design (its process noise is set for UWB noise), and
    // the demo walker is not a Bandai actor. The bounds catch a model or runtime that goes wrong.
    assert!(pe < 8.5 && eee < 8.0, "PE {pe} EEE {eee}");
}

#[test]
fn fixed_lag_shows_each_pose_late_and_flushes_the_rest() {
    let delay_s = 0.1;
    let mut s = solver(Some(Smoothing::FixedLag(FixedLag { delay_s })));
    let frames = walk(30);
    let mut shown = Vec::new();
    for f in &frames {
        match s.step(0, f) {
            Ok(p) => {
                assert!(finite(&p));
                assert!(
                    (p.t - (f.t - delay_s)).abs() < 0.02,
                    "pose at {} for frame {}",
                    p.t,
                    f.t
                );
                shown.push(p.t);
            }
            Err(SolveError::Delayed { delay_s: d, .. }) => {
                assert!(
                    shown.is_empty() && d == delay_s,
                    "a delay error after the first pose"
                );
            }
            Err(e) => panic!("{e}"),
        }
    }
    // The poses it still holds come out at the end, so every frame is shown exactly once, in order.
    shown.extend(s.flush(0).iter().map(|p| p.t));
    let times: Vec<f64> = frames.iter().map(|f| f.t).collect();
    assert_eq!(shown.len(), times.len());
    assert!(
        shown.iter().zip(&times).all(|(a, b)| (a - b).abs() < 1e-9),
        "{shown:?}"
    );
    assert!(s.flush(0).is_empty(), "a flushed subject holds nothing");
}

#[test]
fn fixed_lag_is_smoother_and_no_less_accurate_than_one_euro_on_the_noisy_demo_walk() {
    use wip_mocap::pipeline::eval::evaluate_clip;
    let (clip, cfg) = demo_walk(wip_mocap::sim::NoiseModel::paper());
    let run = |smoothing: Smoothing| {
        let mut opts = WipOptions::new(cfg.anchors.clone());
        opts.smoothing = Some(smoothing);
        let mut wip =
            WipSolver::new(&WipModel::builtin_human(), SensorLayout::feet(), opts).unwrap();
        evaluate_clip(&clip, &mut wip, 0, &cfg)
    };
    let (euro, lag) = (run(Smoothing::default()), run(FixedLag::default().into()));
    eprintln!(
        "demo walk, paper noise: One-Euro EEE {:.2} cm jerk {:.0} m/s³; fixed-lag EEE {:.2} cm jerk {:.0} m/s³ (truth {:.0})",
        euro.eee.unwrap() * 100.0,
        euro.jerk.unwrap(),
        lag.eee.unwrap() * 100.0,
        lag.jerk.unwrap(),
        lag.jerk_truth.unwrap()
    );
    // Every frame gets a pose measured against the frame it shows (a pose compared with the wrong frame
    // would be 0.2 s of walking off).
    assert_eq!(lag.frames_without_pose, 0);
    assert_eq!(lag.frames, euro.frames);
    assert!(lag.jerk.unwrap() < 0.5 * euro.jerk.unwrap());
    assert!(lag.eee.unwrap() <= euro.eee.unwrap());
}

#[test]
fn the_trackers_prior_steadies_the_pose_without_costing_accuracy_on_the_noisy_demo_walk() {
    use wip_mocap::pipeline::eval::evaluate_clip;
    let (clip, cfg) = demo_walk(wip_mocap::sim::NoiseModel::paper());
    let run = |tracker_prior: bool| {
        let mut opts = WipOptions::new(cfg.anchors.clone());
        opts.tracker_prior = tracker_prior;
        // The prior alone: with the tracker's distances, each frame's least squares is the tracker's
        // placement again.
        opts.tracker_ranges = false;
        let mut wip =
            WipSolver::new(&WipModel::builtin_human(), SensorLayout::feet(), opts).unwrap();
        evaluate_clip(&clip, &mut wip, 0, &cfg)
    };
    let (frame_ls, tracked) = (run(false), run(true));
    let cm = |v: Option<f64>| v.unwrap() * 100.0;
    eprintln!(
        "demo walk, paper noise, live: prior from each frame's least squares PE / EEE {:.2} / {:.2} cm, \
         jerk {:.0} m/s³; from the site tracker {:.2} / {:.2} cm, jerk {:.0} m/s³",
        cm(frame_ls.pe),
        cm(frame_ls.eee),
        frame_ls.jerk.unwrap(),
        cm(tracked.pe),
        cm(tracked.eee),
        tracked.jerk.unwrap()
    );
    assert_eq!(tracked.frames_without_pose, frame_ls.frames_without_pose);
    assert!(tracked.jerk.unwrap() < 0.85 * frame_ls.jerk.unwrap());
    assert!(cm(tracked.pe) < cm(frame_ls.pe) + 0.3);
    assert!(cm(tracked.eee) < cm(frame_ls.eee) + 0.3);
}

#[test]
fn the_network_reads_the_trackers_distances_so_ranges_through_the_body_do_not_lift_it() {
    use wip_mocap::pipeline::eval::evaluate_clip;
    use wip_mocap::sim::NoiseModel;
    let run = |noise: NoiseModel, tracker_ranges: bool| {
        let (clip, cfg) = demo_walk(noise);
        let mut opts = WipOptions::new(cfg.anchors.clone());
        opts.tracker_ranges = tracker_ranges;
        let mut wip =
            WipSolver::new(&WipModel::builtin_human(), SensorLayout::feet(), opts).unwrap();
        evaluate_clip(&clip, &mut wip, 0, &cfg)
    };
    let cm = |v: Option<f64>| v.unwrap() * 100.0;
    let realistic = || NoiseModel::parse("realistic").unwrap();
    let (raw_r, tracked_r) = (run(realistic(), false), run(realistic(), true));
    let (raw_p, tracked_p) = (
        run(NoiseModel::paper(), false),
        run(NoiseModel::paper(), true),
    );
    eprintln!(
        "demo walk, live, PE / EEE / GTE cm: realistic noise, measured distances {:.2} / {:.2} / {:.2}, \
         the tracker's {:.2} / {:.2} / {:.2}; paper noise {:.2} / {:.2} / {:.2} and {:.2} / {:.2} / {:.2}",
        cm(raw_r.pe),
        cm(raw_r.eee),
        cm(raw_r.gte),
        cm(tracked_r.pe),
        cm(tracked_r.eee),
        cm(tracked_r.gte),
        cm(raw_p.pe),
        cm(raw_p.eee),
        cm(raw_p.gte),
        cm(tracked_p.pe),
        cm(tracked_p.eee),
        cm(tracked_p.gte)
    );
    assert_eq!(tracked_r.frames_without_pose, raw_r.frames_without_pose);
    assert!(cm(tracked_r.eee) < cm(raw_r.eee) - 0.5);
    assert!(cm(tracked_r.pe) < cm(raw_r.pe));
    // Unbiased noise: the network barely reads the distances beside its prior; nothing is lost.
    assert!(cm(tracked_p.eee) < cm(raw_p.eee) + 0.2);
    assert!(cm(tracked_p.pe) < cm(raw_p.pe) + 0.2);
}

#[test]
fn site_fusion_puts_the_sites_on_exact_ranges_and_does_not_hurt_realistic_input() {
    use wip_mocap::pipeline::eval::evaluate_clip;
    use wip_mocap::sim::NoiseModel;
    use wip_mocap::solve::site_fusion::SiteFusion;
    // Fusion with each frame's own multilateration, at the model's fixed uncertainty; and (`tracked`)
    // the default: with the site tracker's estimates, at the model's running error.
    let fixed = SiteFusion {
        adapt_s: None,
        ..SiteFusion::default()
    };
    let run = |noise: NoiseModel, fusion: Option<SiteFusion>, tracked: bool| {
        let (clip, cfg) = demo_walk(noise);
        let mut opts = WipOptions::new(cfg.anchors.clone());
        opts.smoothing = None;
        opts.site_fusion = fusion;
        if !tracked {
            opts.site_tracker = None;
        }
        let mut wip =
            WipSolver::new(&WipModel::builtin_human(), SensorLayout::feet(), opts).unwrap();
        evaluate_clip(&clip, &mut wip, 0, &cfg)
    };
    let clean = || NoiseModel::parse("clean").unwrap();
    let (plain, fused) = (run(clean(), None, false), run(clean(), Some(fixed), false));
    let realistic = || NoiseModel::parse("realistic").unwrap();
    let (plain_r, fused_r, tracked_r) = (
        run(realistic(), None, false),
        run(realistic(), Some(fixed), false),
        run(realistic(), Some(SiteFusion::default()), true),
    );
    let cm = |v: Option<f64>| v.unwrap() * 100.0;
    eprintln!(
        "demo walk, no smoothing: clean EEE {:.2} → {:.2} cm, PE {:.2} → {:.2} cm with site fusion; \
         realistic EEE {:.2} → {:.2} cm (tracked, adaptive: {:.2} cm)",
        cm(plain.eee),
        cm(fused.eee),
        cm(plain.pe),
        cm(fused.pe),
        cm(plain_r.eee),
        cm(fused_r.eee),
        cm(tracked_r.eee)
    );
    // Exact ranges fix every site: the end-effectors land on them whatever the model said, and the
    // limbs follow, so the whole body gets closer.
    assert_eq!(fused.frames_without_pose, 0);
    assert!(cm(fused.eee) < 0.5, "EEE {} cm", cm(fused.eee));
    assert!(cm(fused.pe) < cm(plain.pe));
    // Dropped pairs, NLoS bias and outliers: fusion weighs them by the frame's residual and must not
    // make the end-effectors worse, nor lose a pose (the first frames, before a pelvis–head range, have
    // none either way).
    assert_eq!(fused_r.frames_without_pose, plain_r.frames_without_pose);
    assert!(cm(fused_r.eee) <= cm(plain_r.eee) + 0.2);
    // The tracker's estimates, robust to those, must help more than one frame's multilateration.
    assert_eq!(tracked_r.frames_without_pose, plain_r.frames_without_pose);
    assert!(
        cm(tracked_r.eee) < cm(fused_r.eee),
        "{:?} vs {:?}",
        tracked_r.eee,
        fused_r.eee
    );
}

#[test]
fn site_fusion_matches_the_python_reference() {
    use wip_mocap::solve::site_fusion::SiteFusion;
    let mut checked = 0;
    for name in STREAMS {
        let text = std::fs::read_to_string(fixtures().join(name)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let Some(sigma) = v["fusion_sigma_m"].as_f64() else {
            continue; // the reference fuses WiP-H poses only
        };
        let want: Vec<Option<Vec<f64>>> = serde_json::from_value(v["poses_fused"].clone()).unwrap();
        let s = read_stream(name);
        let model = WipModel::from_file(model_path(&s)).unwrap();
        let mut opts = WipOptions::new(s.anchors.clone());
        opts.smoothing = None;
        opts.site_fusion = Some(SiteFusion {
            network_sigma_m: sigma,
            adapt_s: None,
            // The reference weighs the model by the fixed σ alone.
            model_sigma: false,
        });
        // The reference fuses with each frame's own multilateration.
        opts.site_tracker = None;
        let mut solver = WipSolver::new(&model, SensorLayout::feet(), opts).unwrap();
        let got: Vec<Option<Vec<f64>>> = s
            .frames
            .iter()
            .map(|f| match solver.step(0, f) {
                Ok(p) => Some(p.joints.iter().flat_map(|q| [q.x, q.y, q.z]).collect()),
                Err(SolveError::NotEnoughData { .. }) => None,
                Err(e) => panic!("{name}: {e}"),
            })
            .collect();
        let d = max_diff(&got, &want, name);
        let moved = max_diff(&s.raw, &want, name);
        eprintln!(
            "{name}: site fusion vs Python max |Δ| = {d:.2e} m (fusion moved the poses up to {moved:.3} m)"
        );
        assert!(moved > 0.01, "{name}: the fixture must exercise the fusion");
        assert!(d < TOLERANCE, "{name}: {d}");
        checked += 1;
    }
    assert_eq!(checked, 2, "both WiP-H streams carry fused poses");
}

#[test]
fn the_model_sigma_output_matches_the_python_reference_and_raises_the_fused_sigma() {
    use wip_mocap::solve::site_fusion::SiteFusion;
    let mut checked = 0;
    for name in STREAMS {
        let text = std::fs::read_to_string(fixtures().join(name)).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let want: Vec<Option<Vec<f64>>> = match v.get("sigmas_raw") {
            Some(w) => serde_json::from_value(w.clone()).unwrap(),
            None => continue, // a graph without the `sigma` output
        };
        let s = read_stream(name);
        let model = WipModel::from_file(model_path(&s)).unwrap();
        assert!(model.contract.has_sigma, "{name}");
        let mut opts = WipOptions::new(s.anchors.clone());
        opts.smoothing = None;
        opts.site_fusion = None;
        let mut solver = WipSolver::new(&model, SensorLayout::feet(), opts).unwrap();
        let mut worst = 0.0f64;
        for (f, w) in s.frames.iter().zip(&want) {
            let ok = solver.step(0, f).is_ok();
            match (w, solver.node_sigmas(0)) {
                (Some(w), Some(got)) if ok => {
                    assert_eq!(w.len(), got.len(), "{name}");
                    for (a, b) in w.iter().zip(got) {
                        worst = worst.max((a - b).abs());
                    }
                }
                (None, _) => {}
                (w, got) => panic!("{name}: reference σ {w:?}, runtime σ {got:?}"),
            }
        }
        eprintln!("{name}: σ vs Python max |Δ| = {worst:.2e} m");
        assert!(worst < TOLERANCE, "{name}: {worst}");
        checked += 1;
    }
    assert!(checked >= 1, "the tiny fixture has a `sigma` output");

    // A model σ far above the floor weighs the model less: fused sites move further towards the ranges.
    let s = read_stream("stream_tiny_h.json");
    let model = WipModel::from_file(model_path(&s)).unwrap();
    let moved = |model_sigma: bool| {
        let mut opts = WipOptions::new(s.anchors.clone());
        opts.smoothing = None;
        opts.site_tracker = None;
        opts.site_fusion = Some(SiteFusion {
            network_sigma_m: 0.001,
            adapt_s: None,
            model_sigma,
        });
        let mut solver = WipSolver::new(&model, SensorLayout::feet(), opts).unwrap();
        let got: Vec<Option<Vec<f64>>> = s
            .frames
            .iter()
            .map(|f| {
                solver
                    .step(0, f)
                    .ok()
                    .map(|p| p.joints.iter().flat_map(|q| [q.x, q.y, q.z]).collect())
            })
            .collect();
        max_diff(&got, &s.raw, "tiny")
    };
    let (floor_only, with_model) = (moved(false), moved(true));
    assert!(
        with_model > floor_only * 2.0,
        "fusion moved the poses {floor_only:.4} m at a 1 mm σ, {with_model:.4} m with the model's σ"
    );
}

#[test]
fn one_bogus_pelvis_head_range_does_not_rescale_the_rest_of_the_take() {
    use wip_mocap::pwd::PwdFrame;
    let (clip, cfg) = demo_walk(wip_mocap::sim::NoiseModel::parse("clean").unwrap());
    let sites = cfg.layout.site_joints();
    let frames: Vec<PwdFrame> = (0..120)
        .map(|f| {
            let p: Vec<_> = sites
                .iter()
                .map(|&j| clip.frame(f)[j] + glam::DVec3::new(1.5, 0.0, 1.5))
                .collect();
            PwdFrame::from_positions(f as f64 / 30.0, &p, &cfg.anchors)
        })
        .collect();
    let run = |bogus: bool, tracker_ranges: bool| {
        let mut opts = WipOptions::new(cfg.anchors.clone());
        opts.smoothing = None;
        opts.tracker_ranges = tracker_ranges;
        let mut wip =
            WipSolver::new(&WipModel::builtin_human(), SensorLayout::feet(), opts).unwrap();
        let poses: Vec<_> = frames
            .iter()
            .enumerate()
            .map(|(k, f)| {
                let mut f = f.clone();
                // Pelvis–head: a value no radio reports, then one no body has.
                if bogus && k == 20 {
                    f.set(0, 1, 4_294_967.0);
                }
                if bogus && k == 40 {
                    f.set(0, 1, 3.0);
                }
                wip.step(0, &f).unwrap()
            })
            .collect();
        (
            poses,
            (wip.rejected_distances(), wip.rejected_scale_ranges()),
        )
    };
    let worst = |clean: &[wip_mocap::solve::Pose], hit: &[wip_mocap::solve::Pose]| {
        clean[60..]
            .iter()
            .zip(&hit[60..])
            .flat_map(|(a, b)| {
                a.joints
                    .iter()
                    .zip(&b.joints)
                    .map(|(p, q)| (*p - *q).length())
            })
            .fold(0.0, f64::max)
    };
    // The network reading the ranges themselves: the scale's own guard keeps the range out.
    let ((clean, none), (hit, rejected)) = (run(false, false), run(true, false));
    assert_eq!((none, rejected), ((0, 0), (1, 1)));
    // Once the bogus frames have left the model's window, the poses are as if they had never come.
    let moved = worst(&clean, &hit);
    assert!(moved < 0.01, "poses moved by up to {moved} m");
    // The default, the tracker's distances: the tracker weighs the range no body has down before the
    // scale sees it.
    let ((clean, none), (hit, rejected)) = (run(false, true), run(true, true));
    assert_eq!((none, rejected), ((0, 0), (1, 0)));
    let moved = worst(&clean, &hit);
    assert!(moved < 0.01, "poses moved by up to {moved} m");
}

// ---- what `eval` reports of a full-body solver ----

#[test]
fn each_joints_error_is_reported_and_they_average_to_pe() {
    use wip_mocap::motion::{ClipOptions, clip_from_bvh, demo::demo_bvh};
    use wip_mocap::pipeline::eval::{EvalConfig, Placement, evaluate_clip};
    use wip_mocap::sim::NoiseModel;
    let clip = clip_from_bvh(&demo_bvh(4.0), "demo", "<demo>", &ClipOptions::default()).unwrap();
    let cfg = EvalConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        placement: Placement::Centred,
        noise: NoiseModel::paper(),
        seed: 0,
        pair_timeout_s: 0.2,
    };
    let model = WipModel::from_file(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/wip_h_feet.onnx"),
    )
    .unwrap();
    // Whichever backend this process runs (one per process).
    let opts = WipOptions::new(cfg.anchors.clone());
    let mut wip = WipSolver::new(&model, cfg.layout.clone(), opts).unwrap();
    let m = evaluate_clip(&clip, &mut wip, 0, &cfg);
    assert_eq!(m.joints.len(), 24, "{:?}", m.joints);
    assert_eq!(m.joints[0].joint, "pelvis");
    assert_eq!(m.joints[0].aligned, 0.0, "the root is aligned onto itself");
    // PE is the mean over frames and joints; so is the mean of the joints' means.
    let mean = m.joints.iter().map(|e| e.aligned).sum::<f64>() / 24.0;
    let pe = m.pe.expect("a full body has a PE");
    assert!((mean - pe).abs() < 1e-9 * pe.max(1.0), "{mean} vs {pe}");
    // The sites' entries are the by-site figures.
    for s in &m.sites {
        let j = m.joints.iter().find(|j| j.joint == s.joint).unwrap();
        assert_eq!(j, s);
    }
}

#[test]
fn wip_si_fusion_stands_a_planted_paw_on_the_floor_where_given_the_feet() {
    // A dog-sized body standing still (withers 42 cm high, paws 4 cm), every range with σ 10 cm: floor
    // anchors barely see the paws' height, and their noise only ever lifts them.
    let sites = [
        DVec3::new(1.5, 0.42, 1.5),
        DVec3::new(1.5, 0.5, 1.85),
        DVec3::new(1.4, 0.04, 1.75),
        DVec3::new(1.6, 0.04, 1.75),
        DVec3::new(1.4, 0.04, 1.2),
        DVec3::new(1.6, 0.04, 1.2),
    ];
    let anchors = Anchors::square(3.0);
    let layout = SensorLayout::feet();
    let mut rng = wip_mocap::sim::rng::Rng::stream(4, 0);
    let frames: Vec<PwdFrame> = (0..240)
        .map(|f| {
            let mut frame = PwdFrame::from_positions(f as f64 / 30.0, &sites, &anchors);
            let n = frame.nodes();
            for i in 0..frame.sites {
                for j in i + 1..n {
                    let d = (frame.distances[i * n + j] + 0.1 * rng.normal()).max(0.01);
                    frame.distances[i * n + j] = d;
                    frame.distances[j * n + i] = d;
                }
            }
            frame
        })
        .collect();
    // The paws' mean signed height error over the last 5 s.
    let paw_lift = |feet: bool| {
        let mut opts = WipOptions::new(anchors.clone());
        if feet {
            opts.tracker_feet = Some((
                vec![2, 3, 4, 5],
                wip_mocap::solve::StanceSettings::for_height(0.42),
            ));
        }
        let model = WipModel::builtin_shape_invariant();
        let mut s = WipSolver::new(&model, layout.clone(), opts).unwrap();
        let joints = layout.site_joints();
        let (mut lift, mut n) = (0.0, 0);
        for (k, f) in frames.iter().enumerate() {
            let Ok(p) = s.step(0, f) else { continue };
            if k >= 90 {
                lift += (2..6)
                    .map(|i| p.joints[joints[i]].y - sites[i].y)
                    .sum::<f64>()
                    / 4.0;
                n += 1;
            }
        }
        lift / n as f64
    };
    let (without, with) = (paw_lift(false), paw_lift(true));
    assert!(
        without > 0.03,
        "without the feet the paws hover {without} m"
    );
    assert!(
        with.abs() < 0.5 * without,
        "with the feet {with} m against {without} m"
    );
}
