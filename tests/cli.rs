//! The `wip-mocap` command line, end to end, on the project's own motion (no third-party data).

use std::path::Path;
use std::process::{Command, Output};
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::recording::read_recording;

#[path = "../plugin/test_support.rs"]
mod test_support;
use test_support::validate_glb;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wip-mocap"))
        .args(args)
        .output()
        .expect("run wip-mocap")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "runs the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn eval_runs_on_the_built_in_demo_and_writes_the_documented_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.json");
    // The default solver is the built-in WiP-H model: the full body.
    let o = run(&["eval", "--json", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let w = json(&out);
    assert!(
        w["solver"]
            .as_str()
            .unwrap()
            .starts_with("wip:wip_h_feet.onnx"),
        "{}",
        w["solver"]
    );
    assert_eq!(w["solver_output"], "full_body");
    assert_eq!(w["joints_evaluated"].as_array().unwrap().len(), 24);
    let (pe, eee) = (w["pe_cm"].as_f64().unwrap(), w["eee_cm"].as_f64().unwrap());
    assert!(pe > 0.5 && pe < 20.0 && eee < 25.0, "PE {pe} EEE {eee}");
    assert!(w["foot_contact"].as_f64().is_some());

    let o = run(&["eval", "--solver", "mds", "--json", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("EEE") && table.contains("sensor sites only"),
        "{table}"
    );
    let r = json(&out);
    for key in [
        "frames",
        "seconds",
        "joints_evaluated",
        "pe_cm",
        "eee_cm",
        "gte_cm",
        "gse_cm",
        "jerk_km_s3",
        "aje_km_s3",
        "foot_contact",
        "solver",
        "noise",
        "layout",
    ] {
        assert!(r.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(r["frames"], 1800);
    assert_eq!(r["solver"], "mds");
    assert_eq!(r["solver_output"], "sites");
    assert_eq!(r["noise"], "paper");
    assert_eq!(r["layout"], "feet");
    assert!(r["pe_cm"].is_null(), "MDS cannot produce PE over 24 joints");
    assert!(r["foot_contact"].is_null());
    let eee = r["eee_cm"].as_f64().unwrap();
    assert!((5.0..60.0).contains(&eee), "EEE {eee}");
    assert_eq!(r["joints_evaluated"].as_array().unwrap().len(), 6);

    // Same seed, same numbers; clean input on the knees layout is exact at the sites.
    let again = dir.path().join("again.json");
    assert!(
        run(&["eval", "--solver", "mds", "--json", again.to_str().unwrap()])
            .status
            .success()
    );
    assert_eq!(json(&again)["eee_cm"], r["eee_cm"]);
    let clean = dir.path().join("clean.json");
    assert!(
        run(&[
            "eval",
            "--solver",
            "mds",
            "--noise",
            "clean",
            "--layout",
            "knees",
            "--json",
            clean.to_str().unwrap()
        ])
        .status
        .success()
    );
    let c = json(&clean);
    assert_eq!(c["layout"], "knees");
    assert!(c["eee_cm"].as_f64().unwrap() < 0.01);
    assert!(
        c["foot_skate_cm_s"].is_null(),
        "knees layout has no foot sites"
    );
    let realistic = dir.path().join("realistic.json");
    assert!(
        run(&[
            "eval",
            "--solver",
            "mds",
            "--noise",
            "realistic",
            "--json",
            realistic.to_str().unwrap()
        ])
        .status
        .success()
    );
    assert_eq!(json(&realistic)["noise"], "realistic");
}

#[test]
fn simulate_writes_a_readable_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("demo.csv");
    let o = run(&[
        "simulate",
        "--out",
        rec.to_str().unwrap(),
        "--noise",
        "clean",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = read_recording(
        std::io::BufReader::new(std::fs::File::open(&rec).unwrap()),
        "demo.csv",
    )
    .unwrap();
    assert_eq!(r.sites, 6);
    assert_eq!(r.nodes.len(), 9);
    assert_eq!(r.samples.len(), 1800 * 33);
    assert!(r.metadata.iter().any(|(k, v)| k == "noise" && v == "clean"));
}

#[test]
fn survey_and_assign_skip_unreadable_motion_and_fail_when_none_is_left() {
    let dir = tempfile::tempdir().unwrap();
    demo_bvh(12.0).write(&dir.path().join("good.bvh")).unwrap();
    std::fs::write(dir.path().join("garbage.bvh"), b"\x00\x01 not a bvh").unwrap();
    let d = dir.path().to_str().unwrap();
    let survey = [
        "survey",
        "--simulate",
        "--walk",
        "--trials",
        "1",
        "--motion",
        d,
    ];
    let assign = ["assign", "--simulate", "--no-prompt", "--motion", d];
    for args in [&survey[..], &assign[..]] {
        let o = run(args);
        let err = stderr(&o);
        assert!(o.status.success(), "{args:?}: {err}");
        // The broken file is named once, with its line.
        assert_eq!(err.matches("garbage.bvh").count(), 1, "{args:?}: {err}");
        assert!(
            err.contains("garbage.bvh:1: expected `HIERARCHY`"),
            "{args:?}: {err}"
        );
    }
    std::fs::remove_file(dir.path().join("good.bvh")).unwrap();
    let eval = ["eval", "--solver", "mds", "--motion", d];
    for (args, message) in [
        (&eval[..], "none of the 1 files under"),
        (&survey[..], "no BVH file could be read"),
        (&assign[..], "none of the 1 motion files could be read"),
    ] {
        let o = run(args);
        let err = stderr(&o);
        assert!(
            !o.status.success() && err.contains(message),
            "{args:?}: {err}"
        );
    }
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "runs the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn a_directory_run_skips_bad_files_says_where_and_counts_them() {
    let dir = tempfile::tempdir().unwrap();
    let good = demo_bvh(4.0);
    good.write(&dir.path().join("good.bvh")).unwrap();
    let text = good.to_text();
    let truncated: String = text
        .lines()
        .take(text.lines().count() - 20)
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(dir.path().join("truncated.bvh"), truncated).unwrap();
    std::fs::write(dir.path().join("garbage.bvh"), b"\x00\x01 not a bvh").unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let first_frame = lines
        .iter()
        .position(|l| l.starts_with("Frame Time"))
        .unwrap()
        + 1;
    let mut values: Vec<&str> = lines[first_frame].split(' ').collect();
    values[3] = "NaN";
    lines[first_frame] = values.join(" ");
    let nan: String = lines.iter().map(|l| format!("{l}\n")).collect();
    std::fs::write(dir.path().join("sub_nan.bvh"), nan).unwrap();
    let out = dir.path().join("r.json");
    let o = run(&[
        "eval",
        "--motion",
        dir.path().to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("truncated.bvh:") && err.contains("truncated: the header declares 240 frames"),
        "{err}"
    );
    assert!(err.contains("garbage.bvh:1: expected `HIERARCHY`"), "{err}");
    assert!(
        err.contains("sub_nan.bvh:") && err.contains("not a finite number"),
        "{err}"
    );
    assert!(err.contains("skipped 3 of 4 files"), "{err}");
    let r = json(&out);
    assert_eq!(r["skipped_files"], 3);
    assert_eq!(r["clips"], 1);
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "runs the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn bad_invocations_fail_with_clear_messages() {
    let dir = tempfile::tempdir().unwrap();
    let o = run(&["eval", "--motion", dir.path().to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no .bvh files found"), "{}", stderr(&o));
    let o = run(&["eval", "--motion", "/definitely/not/here.bvh"]);
    assert!(
        !o.status.success() && stderr(&o).contains("no such file"),
        "{}",
        stderr(&o)
    );
    let o = run(&["eval", "--solver", "model.onnx"]);
    assert!(
        !o.status.success() && stderr(&o).contains("model.onnx: No such file"),
        "{}",
        stderr(&o)
    );
    let o = run(&["eval", "--solver", "wip", "--backend", "cuda"]);
    assert!(
        !o.status.success() && stderr(&o).contains("unknown backend `cuda`"),
        "{}",
        stderr(&o)
    );
    let o = run(&["eval", "--noise", "loud"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown noise model `loud`"));
    let o = run(&["eval", "--layout", "tail"]);
    assert!(!o.status.success() && stderr(&o).contains("known layouts: feet, knees"));
    let o = run(&["eval", "--fps", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("--fps must be positive"));
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "runs the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn an_unknown_rig_needs_a_map_file_and_then_matches_the_known_rig() {
    let dir = tempfile::tempdir().unwrap();
    let mut bvh = demo_bvh(4.0);
    let original: Vec<String> = bvh.joints.iter().map(|j| j.name.clone()).collect();
    for (k, j) in bvh.joints.iter_mut().enumerate() {
        j.name = if j.end_site {
            format!("J{k:02}.end")
        } else {
            format!("J{k:02}")
        };
    }
    let odd = dir.path().join("odd.bvh");
    bvh.write(&odd).unwrap();
    let o = run(&[
        "eval",
        "--motion",
        odd.to_str().unwrap(),
        "--noise",
        "clean",
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("odd.bvh") && err.contains("no joint found for") && err.contains("--map"),
        "{err}"
    );

    // A map file naming the renamed joints reproduces the known rig's result exactly.
    let smpl_of = |name: &str| -> Option<&'static str> {
        Some(match name {
            "pelvis" => "pelvis",
            "left_hip" => "l_hip",
            "right_hip" => "r_hip",
            "left_knee" => "l_knee",
            "right_knee" => "r_knee",
            "left_ankle" => "l_ankle",
            "right_ankle" => "r_ankle",
            "left_toe" => "l_foot",
            "right_toe" => "r_foot",
            "neck" => "neck",
            "head" => "head",
            "left_collar" => "l_collar",
            "right_collar" => "r_collar",
            "left_shoulder" => "l_shoulder",
            "right_shoulder" => "r_shoulder",
            "left_elbow" => "l_elbow",
            "right_elbow" => "r_elbow",
            "left_wrist" => "l_wrist",
            "right_wrist" => "r_wrist",
            "left_hand" => "l_hand",
            "right_hand" => "r_hand",
            _ => return None,
        })
    };
    let mut map =
        String::from("# map for the renamed demo rig\nunits = \"m\"\nup = \"y\"\n[joints]\n");
    for (k, n) in original.iter().enumerate() {
        if let Some(s) = smpl_of(n) {
            map.push_str(&format!("{s} = \"J{k:02}\"\n"));
        }
    }
    let map_path = dir.path().join("odd.toml");
    std::fs::write(&map_path, map).unwrap();
    let a = dir.path().join("a.json");
    let o = run(&[
        "eval",
        "--motion",
        odd.to_str().unwrap(),
        "--map",
        map_path.to_str().unwrap(),
        "--json",
        a.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let named = dir.path().join("named.bvh");
    demo_bvh(4.0).write(&named).unwrap();
    let b = dir.path().join("b.json");
    assert!(
        run(&[
            "eval",
            "--motion",
            named.to_str().unwrap(),
            "--json",
            b.to_str().unwrap()
        ])
        .status
        .success()
    );
    assert_eq!(json(&a)["eee_cm"], json(&b)["eee_cm"]);

    std::fs::write(&map_path, "[joints]\nelbow = \"J01\"\n").unwrap();
    let o = run(&[
        "eval",
        "--motion",
        odd.to_str().unwrap(),
        "--map",
        map_path.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("`elbow` is not an SMPL-24 joint"),
        "{}",
        stderr(&o)
    );
    std::fs::write(&map_path, "[joints\n").unwrap();
    let o = run(&[
        "eval",
        "--motion",
        odd.to_str().unwrap(),
        "--map",
        map_path.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("odd.toml:1:"),
        "{}",
        stderr(&o)
    );
}

/// Reads the `joints.npy` header out of an uncompressed `.npz` (what numpy would see).
fn npz_header(bytes: &[u8], member: &str) -> String {
    let name = format!("{member}.npy");
    let mut i = 0;
    while i + 30 < bytes.len() {
        if bytes[i..i + 4] == 0x0403_4b50u32.to_le_bytes() {
            let size = u32::from_le_bytes(bytes[i + 18..i + 22].try_into().unwrap()) as usize;
            let nlen = u16::from_le_bytes(bytes[i + 26..i + 28].try_into().unwrap()) as usize;
            let n = std::str::from_utf8(&bytes[i + 30..i + 30 + nlen]).unwrap();
            let data = &bytes[i + 30 + nlen..i + 30 + nlen + size];
            if n == name {
                assert_eq!(&data[..6], b"\x93NUMPY");
                let hl = u16::from_le_bytes([data[8], data[9]]) as usize;
                return String::from_utf8(data[10..10 + hl].to_vec()).unwrap();
            }
            i += 30 + nlen + size;
        } else {
            break;
        }
    }
    panic!("{name} not in the archive");
}

#[test]
fn dataset_build_writes_an_npz_with_the_documented_arrays_and_split() {
    let dir = tempfile::tempdir().unwrap();
    let motion = dir.path().join("motion");
    std::fs::create_dir_all(motion.join("nested")).unwrap();
    for k in 0..10 {
        let sub = if k % 2 == 0 {
            motion.clone()
        } else {
            motion.join("nested")
        };
        demo_bvh(1.0 + k as f64 * 0.1)
            .write(&sub.join(format!("clip{k}.bvh")))
            .unwrap();
    }
    std::fs::write(motion.join("broken.bvh"), "HIERARCHY\nROOT x\n{\n").unwrap();
    let out = dir.path().join("d.npz");
    let o = run(&[
        "dataset",
        "build",
        "--motion",
        motion.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--split",
        "val=0.2",
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("broken.bvh")
            && err.contains("skipped 1 files")
            && err.contains("10 clips (2 val)"),
        "{err}"
    );
    let bytes = std::fs::read(&out).unwrap();
    let frames: usize = (0..10)
        .map(|k| ((1.0 + k as f64 * 0.1) * 30.0f64).round() as usize)
        .sum();
    let h = npz_header(&bytes, "joints");
    assert!(
        h.contains("'descr': '<f4'") && h.contains(&format!("'shape': ({frames}, 24, 3)")),
        "{h} vs {frames}"
    );
    assert!(npz_header(&bytes, "clip_split").contains("'shape': (10,)"));
    assert!(npz_header(&bytes, "fps").contains("'shape': ()"));
    for m in [
        "clip_start",
        "clip_frames",
        "clip_name",
        "clip_source",
        "clip_family",
        "joint_names",
        "parents",
    ] {
        npz_header(&bytes, m);
    }
    let o = run(&[
        "dataset",
        "build",
        "--motion",
        motion.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--split",
        "val=2",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("within 0..1"));
}

#[test]
fn demo_bvh_round_trips_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("walk.bvh");
    assert!(
        run(&["demo", "--out", out.to_str().unwrap(), "--seconds", "2"])
            .status
            .success()
    );
    let back = wip_mocap::motion::Bvh::read(&out).unwrap();
    assert_eq!(back, demo_bvh(2.0));
}

#[test]
fn record_from_the_simulator_and_from_a_replay_with_limits() {
    let dir = tempfile::tempdir().unwrap();
    let motion = dir.path().join("walk.bvh");
    demo_bvh(2.0).write(&motion).unwrap();
    let a = dir.path().join("a.csv");
    let src = format!("sim://{}?noise=paper&speed=max", motion.display());
    let o = run(&["record", "--source", &src, "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("wrote 1980 samples"), "{}", stderr(&o));
    let rec = read_recording(
        std::io::BufReader::new(std::fs::File::open(&a).unwrap()),
        "a.csv",
    )
    .unwrap();
    assert_eq!((rec.samples.len(), rec.sites), (1980, 6));
    let b = dir.path().join("b.csv");
    let o = run(&[
        "record",
        "--source",
        &format!("replay://{}?speed=max", a.display()),
        "--out",
        b.to_str().unwrap(),
        "--samples",
        "500",
    ]);
    assert!(
        o.status.success() && stderr(&o).contains("wrote 500 samples"),
        "{}",
        stderr(&o)
    );
    let c = dir.path().join("c.csv");
    let o = run(&[
        "record",
        "--source",
        &format!("replay://{}", a.display()),
        "--out",
        c.to_str().unwrap(),
        "--seconds",
        "0.5",
    ]);
    assert!(
        o.status.success() && stderr(&o).contains("stopped by 0.5 s elapsed"),
        "{}",
        stderr(&o)
    );
    // An existing take is never replaced without --force, and is left as it was.
    let before = std::fs::read(&c).unwrap();
    let again = |force: bool| {
        let mut args = vec![
            "record",
            "--source",
            &src,
            "--out",
            c.to_str().unwrap(),
            "--samples",
            "10",
        ];
        if force {
            args.push("--force");
        }
        run(&args)
    };
    let o = again(false);
    assert!(
        !o.status.success() && stderr(&o).contains("exists; pass --force"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&c).unwrap(), before);
    let o = again(true);
    assert!(
        o.status.success() && stderr(&o).contains("wrote 10 samples"),
        "{}",
        stderr(&o)
    );
    // A source that delivers nothing is a failure, and leaves no header-only file behind.
    let empty = dir.path().join("empty.csv");
    std::fs::write(
        &empty,
        format!(
            "{}\n{}\n",
            wip_mocap::recording::MAGIC,
            wip_mocap::recording::COLUMNS
        ),
    )
    .unwrap();
    let d = dir.path().join("d.csv");
    let o = run(&[
        "record",
        "--source",
        &format!("replay://{}?speed=max", empty.display()),
        "--out",
        d.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("delivered no sample"),
        "{}",
        stderr(&o)
    );
    assert!(!d.exists());
    // --force with a source that delivers nothing keeps the take it would have replaced.
    let kept = std::fs::read(&c).unwrap();
    let o = run(&[
        "record",
        "--source",
        &format!("replay://{}?speed=max", empty.display()),
        "--out",
        c.to_str().unwrap(),
        "--force",
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("is as it was"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read(&c).unwrap(), kept);
    assert!(!dir.path().join("c.csv.part").exists());

    let rig = dir.path().join("rig.toml");
    let bad_rig = include_str!("../assets/config/setup.example.toml")
        .replace("position = [0.0, 0.0, 0.0]", "position = [1.0, 0.0, 0.0]");
    std::fs::write(&rig, bad_rig).unwrap();
    let o = run(&[
        "record",
        "--source",
        &src,
        "--setup",
        rig.to_str().unwrap(),
        "--out",
        c.to_str().unwrap(),
    ]);
    let line = 1 + include_str!("../assets/config/setup.example.toml")
        .lines()
        .position(|l| l.starts_with("anchor_o = "))
        .unwrap();
    assert!(
        !o.status.success()
            && stderr(&o).contains(&format!("rig.toml:{line}: anchor_o must be at [0, 0, 0]")),
        "{}",
        stderr(&o)
    );
    let o = run(&[
        "record",
        "--source",
        "cdp://nowhere",
        "--out",
        c.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("not IPv4-address:port"));
    let o = run(&[
        "record",
        "--source",
        "replay:///no/such.csv",
        "--out",
        c.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("/no/such.csv"));
}

#[test]
fn record_flushes_everything_on_sigint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_wip-mocap"))
        .args([
            "record",
            "--source",
            "sim://demo?noise=clean",
            "--out",
            out.to_str().unwrap(),
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Let it record for a while in real time, then interrupt it as Ctrl-C would.
    let start = std::time::Instant::now();
    while start.elapsed() < std::time::Duration::from_secs(20) {
        std::thread::sleep(std::time::Duration::from_millis(200));
        if std::fs::metadata(&out)
            .map(|m| m.len() > 20_000)
            .unwrap_or(false)
        {
            break;
        }
    }
    // SAFETY: sending a signal to our own child process.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("stopped by signal"), "{err}");
    let n: usize = err
        .split("wrote ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    let rec = read_recording(
        std::io::BufReader::new(std::fs::File::open(&out).unwrap()),
        "live.csv",
    )
    .unwrap();
    assert_eq!(
        rec.samples.len(),
        n,
        "every sample the recorder counted is in the file"
    );
    assert!(n > 100);
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "runs the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn bench_writes_the_documented_json_and_eval_takes_a_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bench.json");
    let o = run(&[
        "bench",
        "--backend",
        "tract",
        "--subjects",
        "3",
        "--steps",
        "12",
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v = json(&out);
    let r = &v.as_array().expect("an array")[0];
    for key in [
        "backend",
        "model",
        "step_ms_p50",
        "step_ms_p99",
        "subjects",
        "subject_frames_per_s",
        "session_run_ms_p50",
        "runtime_overhead_pct",
    ] {
        assert!(r.get(key).is_some(), "missing {key}");
    }
    assert_eq!(r["backend"], "tract");
    assert_eq!(r["subjects"], 3);
    // The report's derived figures follow from its measured ones as documented (`BenchResult`), so a
    // bench that mislabels or mixes up its medians fails here; the timings themselves are not judged.
    let v = |k: &str| {
        r[k].as_f64()
            .unwrap_or_else(|| panic!("{k} is not a number: {r}"))
    };
    for k in [
        "step_ms_p50",
        "step_ms_p99",
        "session_run_ms_p50",
        "batch_step_ms_p50",
    ] {
        assert!(v(k).is_finite() && v(k) > 0.0, "{k}: {r}");
    }
    assert!(v("step_ms_p99") >= v("step_ms_p50"), "{r}");
    let overhead = (v("step_ms_p50") / v("session_run_ms_p50") - 1.0) * 100.0;
    assert!((v("runtime_overhead_pct") - overhead).abs() < 1e-9, "{r}");
    let throughput = 3.0 / (v("batch_step_ms_p50") / 1e3);
    assert!(
        (v("subject_frames_per_s") - throughput).abs() < 1e-6 * throughput,
        "{r}"
    );

    let model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/wip/tiny_h.onnx"
    );
    let o = run(&[
        "eval",
        "--solver",
        model,
        "--backend",
        "tract",
        "--noise",
        "clean",
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("WiP model tiny_h.onnx on tract"),
        "{}",
        stderr(&o)
    );
    assert_eq!(json(&out)["solver"], "wip:tiny_h.onnx (tract)");

    let o = run(&[
        "bench",
        "--solver",
        "/nonexistent.onnx",
        "--backend",
        "tract",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("/nonexistent.onnx"));
}

#[test]
fn drive_writes_an_animated_rig_a_bvh_and_the_documented_report() {
    let dir = tempfile::tempdir().unwrap();
    let walk = dir.path().join("walk.bvh");
    assert!(
        run(&["demo", "--out", walk.to_str().unwrap(), "--seconds", "4"])
            .status
            .success()
    );
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/humanoid.glb");
    let (out, rep, bvh) = (
        dir.path().join("out.glb"),
        dir.path().join("r.json"),
        dir.path().join("out.bvh"),
    );
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--motion",
        walk.to_str().unwrap(),
        "--solver",
        "truth",
        "--out",
        out.to_str().unwrap(),
        "--json",
        rep.to_str().unwrap(),
        "--bvh",
        bvh.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = json(&rep);
    for key in [
        "frames",
        "effector_error_cm",
        "bone_length_change_pct",
        "foot_skate_cm_s",
        "ik_ms_per_frame",
    ] {
        assert!(r.get(key).is_some(), "missing {key}");
    }
    assert_eq!(r["frames"], 120);
    assert!(r["effector_error_cm"].as_f64().unwrap() < 2.0, "{r}");
    assert!(r["bone_length_change_pct"].as_f64().unwrap() < 0.1, "{r}");
    // The file passes the Khronos validator and re-imports with one animation of the right length.
    validate_glb(
        "drive_writes_an_animated_rig_a_bvh_and_the_documented_report",
        &out,
    );
    let bytes = std::fs::read(&out).unwrap();
    let doc = gltf::Gltf::from_slice(&bytes).unwrap();
    assert_eq!(doc.animations().count(), 1);
    let anim = doc.animations().next().unwrap();
    let input = anim.samplers().next().unwrap().input();
    assert_eq!(input.count(), 120);
    assert!(anim.channels().count() >= 22);
    // The BVH reads back with the same frame count.
    let b = wip_mocap::motion::bvh::Bvh::read(&bvh).unwrap();
    assert_eq!(b.frame_count(), 120);
    // Sites-only solvers cannot drive a humanoid, and say so.
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--solver",
        "mds",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("needs all 24 joints"),
        "{}",
        stderr(&o)
    );
}

#[test]
#[cfg_attr(
    not(feature = "wip-runtime"),
    ignore = "drives with the CLI's default WiP solver: needs the `wip-runtime` feature"
)]
fn drive_turns_a_recorded_take_into_an_animation() {
    let dir = tempfile::tempdir().unwrap();
    let walk = dir.path().join("walk.bvh");
    assert!(
        run(&["demo", "--out", walk.to_str().unwrap(), "--seconds", "4"])
            .status
            .success()
    );
    let take = dir.path().join("take.csv");
    let o = run(&[
        "simulate",
        "--motion",
        walk.to_str().unwrap(),
        "--noise",
        "paper",
        "--out",
        take.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/humanoid.glb");
    let (out, rep) = (dir.path().join("take.glb"), dir.path().join("r.json"));
    // No --solver: a take is solved by the built-in WiP-H; its header gives the sites and the anchors.
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--recording",
        take.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = json(&rep);
    // 4 s of ranges at 30 fps from the first sample to the last.
    let frames = r["frames"].as_u64().unwrap();
    assert!((118..=121).contains(&frames), "{r}");
    assert!(r["solver"].as_str().unwrap().contains("wip"), "{r}");
    assert!(r["foot_skate_cm_s"].is_null(), "no truth, no skate: {r}");
    assert!(r["effector_error_cm"].as_f64().unwrap() < 2.0, "{r}");
    assert!(r["frames_without_pose"].as_u64().unwrap() < 10, "{r}");
    validate_glb("drive_turns_a_recorded_take_into_an_animation", &out);
    let doc = gltf::Gltf::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(doc.animations().count(), 1);
    // A take cannot be driven by its truth, and a raw take names what it lacks.
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--recording",
        take.to_str().unwrap(),
        "--solver",
        "truth",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("no truth"),
        "{}",
        stderr(&o)
    );
    let raw = dir.path().join("raw.csv");
    std::fs::write(
        &raw,
        "# wip_mocap recording v1\nt,node_a,node_b,distance_m,quality\n0.0,A1,A2,1.0,1.0\n",
    )
    .unwrap();
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--recording",
        raw.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("raw.csv") && stderr(&o).contains("--setup"),
        "{}",
        stderr(&o)
    );
}

/// The project's camel rig, and a field take of its trot written into `dir`: its tags named after its joints,
/// paper noise, anchors 10 m apart, `seconds` long.
fn camel_trot_take(dir: &Path, seconds: f64) -> (&'static str, std::path::PathBuf) {
    use wip_mocap::animal::QuadrupedSetup;
    use wip_mocap::animal::procedural::{ProceduralGait, procedural_clip};
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/rigs/camel.glb");
    let rt = wip_mocap::animal::retarget::QuadrupedRetargeter::new(
        wip_mocap::rig::RigSkeleton::from_gltf(&std::fs::read(rig).unwrap(), "camel").unwrap(),
    )
    .unwrap();
    let mut clip = procedural_clip(&rt, ProceduralGait::Trot, seconds, 30.0);
    let anchors = wip_mocap::skeleton::Anchors::square(10.0);
    clip.center_at(anchors.centroid().x, anchors.centroid().z);
    let cfg = wip_mocap::sim::SimConfig {
        layout: QuadrupedSetup::for_clip(&clip, "quadruped").unwrap().layout,
        anchors,
        noise: wip_mocap::sim::NoiseModel::parse("paper").unwrap(),
        seed: 2,
    };
    let take = dir.join("trot.csv");
    wip_mocap::recording::write_simulated(&take, &clip, &cfg, &[]).unwrap();
    (rig, take)
}

#[test]
fn dataset_build_keeps_an_animals_sites_in_the_layouts_order() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, take) = camel_trot_take(dir.path(), 4.0);
    // The driven camel as a BVH of its own skeleton: an animal's clip as a user's files would hold it.
    let motion = dir.path().join("motion");
    std::fs::create_dir(&motion).unwrap();
    let bvh = motion.join("trot.bvh");
    let o = run(&[
        "drive",
        "--rig",
        rig,
        "--recording",
        take.to_str().unwrap(),
        "--out",
        dir.path().join("trot.glb").to_str().unwrap(),
        "--bvh",
        bvh.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(motion.join("broken.bvh"), "HIERARCHY\nROOT x\n{\n").unwrap();
    let out = dir.path().join("camel.npz");
    let build = |layout: &str| {
        run(&[
            "dataset",
            "build",
            "--motion",
            motion.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--layout",
            layout,
            "--split",
            "val=0",
        ])
    };
    let o = build("quadruped");
    let err = stderr(&o);
    assert!(
        o.status.success() && err.contains("broken.bvh") && err.contains("1 clips (0 val)"),
        "{err}"
    );
    let bytes = std::fs::read(&out).unwrap();
    let h = npz_header(&bytes, "joints");
    assert!(h.contains(", 6, 3)") && !h.contains("(0, "), "{h}");
    assert!(npz_header(&bytes, "nodes").contains("'shape': (1,)"));
    assert!(npz_header(&bytes, "parents").contains("'shape': (6,)"));
    // The names are the layout's roles, whatever the skeleton calls its joints (UTF-32 in the archive).
    let utf32 = |s: &str| {
        s.chars()
            .flat_map(|c| (c as u32).to_le_bytes())
            .collect::<Vec<u8>>()
    };
    for role in ["quadruped", "withers", "front_left", "rear_right"] {
        let needle = utf32(role);
        assert!(bytes.windows(needle.len()).any(|w| w == needle), "{role}");
    }
    // A layout that is not an animal's is refused, saying what is expected.
    let o = build("feet");
    assert!(
        !o.status.success() && stderr(&o).contains("quadruped") && stderr(&o).contains("SMPL-24"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn drive_turns_an_animals_recorded_take_into_a_quadruped_animation() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, take) = camel_trot_take(dir.path(), 12.0);
    let (out, rep, bvh) = (
        dir.path().join("trot.glb"),
        dir.path().join("r.json"),
        dir.path().join("trot.bvh"),
    );
    // `drive --rig RIG --recording TAKE --out OUT` and more.
    let drive = |more: &[&str]| {
        let take = take.to_str().unwrap();
        let args = [
            "drive",
            "--rig",
            rig,
            "--recording",
            take,
            "--out",
            out.to_str().unwrap(),
        ];
        run(&[&args[..], more].concat())
    };
    let o = drive(&[
        "--bvh",
        bvh.to_str().unwrap(),
        "--json",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = json(&rep);
    assert_eq!(r["solver"].as_str().unwrap(), "track", "{r}");
    assert!(
        r["rig_family"].as_str().unwrap().contains("quadruped"),
        "{r}"
    );
    let frames = r["frames"].as_u64().unwrap();
    assert!((355..=361).contains(&frames), "{r}");
    assert!(r["foot_skate_cm_s"].is_null(), "no truth, no skate: {r}");
    assert!(r["bone_length_change_pct"].as_f64().unwrap() < 0.1, "{r}");
    validate_glb(
        "drive_turns_an_animals_recorded_take_into_a_quadruped_animation",
        &out,
    );
    let doc = gltf::Gltf::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(doc.animations().count(), 1);
    assert!(std::fs::metadata(&bvh).unwrap().len() > 1000);
    // Fixed-lag: the tracker smooths, contacts look at both sides of each frame, and every frame is
    // still shown (0.2 s late).
    let o = drive(&["--smoothing", "fixed-lag", "--json", rep.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lag = json(&rep);
    assert!(
        lag["solver"].as_str().unwrap().contains("fixed-lag"),
        "{lag}"
    );
    assert!(
        (355..=361).contains(&lag["frames"].as_u64().unwrap()),
        "{lag}"
    );
    // A full-body solver cannot reconstruct an animal.
    let o = drive(&["--solver", "wip"]);
    assert!(
        !o.status.success() && stderr(&o).contains("sites-only"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_site_tracker_is_a_solver_of_its_own_and_its_settings_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.json");
    let eee = |args: &[&str]| {
        let mut all = vec!["eval", "--noise", "paper", "--json", out.to_str().unwrap()];
        all.extend_from_slice(args);
        let o = run(&all);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        let r = json(&out);
        assert_eq!(r["solver_output"], "sites", "{args:?}");
        assert!(r["pe_cm"].is_null());
        (
            r["eee_cm"].as_f64().unwrap(),
            r["jerk_km_s3"].as_f64().unwrap(),
        )
    };
    let (per_frame, per_frame_jerk) = eee(&["--solver", "multilateration"]);
    let (live, live_jerk) = eee(&["--solver", "track"]);
    let (lag, _) = eee(&["--solver", "track", "--smoothing", "fixed-lag"]);
    // On the demo walk under the paper's noise: no less accurate live and far smoother; fixed-lag better.
    assert!(live <= per_frame * 1.02, "live {live} vs {per_frame}");
    assert!(
        live_jerk < per_frame_jerk / 3.0,
        "{live_jerk} vs {per_frame_jerk}"
    );
    assert!(lag < 0.85 * per_frame, "fixed-lag {lag} vs {per_frame}");
    // Overrides change it; unknown or contradictory ones are refused with the reason.
    let (loose, _) = eee(&[
        "--solver",
        "track",
        "--tracker",
        "site_accel=40,root_accel=20",
    ]);
    assert!(loose != live);
    for (bad, says) in [
        ("speed=3", "unknown tracker setting `speed`"),
        ("gate=1", "must exceed `huber`"),
        ("root_accel=-1", "root_accel"),
    ] {
        let o = run(&["eval", "--solver", "track", "--tracker", bad]);
        assert!(
            !o.status.success() && stderr(&o).contains(says),
            "{bad}: {}",
            stderr(&o)
        );
    }
    if cfg!(feature = "wip-runtime") {
        let o = run(&["eval", "--solver", "wip", "--fusion-measure", "radar"]);
        assert!(
            !o.status.success()
                && stderr(&o).contains("invalid value 'radar' for '--fusion-measure")
                && stderr(&o).contains("[possible values: track, multilateration]"),
            "{}",
            stderr(&o)
        );
    }
}

#[test]
fn eval_takes_any_anchor_triangle_and_a_wide_area_that_keeps_the_clips_path() {
    let dir = tempfile::tempdir().unwrap();
    // The demo's figure of eight, drifting 0.5 m/s along +X: a take that travels.
    let mut bvh = demo_bvh(8.0);
    let x = bvh.joints[0].first_channel; // the root's Xposition
    for (f, frame) in bvh.values.chunks_mut(bvh.channel_count).enumerate() {
        frame[x] += 0.5 * f as f64 * bvh.frame_time;
    }
    let walk = dir.path().join("walk.bvh");
    bvh.write(&walk).unwrap();
    let out = dir.path().join("r.json");
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--motion",
            walk.to_str().unwrap(),
            "--solver",
            "multilateration",
            "--json",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let o = run(&args);
        (
            o.status.success(),
            stderr(&o),
            o.status.success().then(|| json(&out)),
        )
    };
    let (ok, err, standard) = eval(&[]);
    assert!(ok, "{err}");
    let standard = standard.unwrap();
    assert_eq!(standard["area"], "standard");
    let (ok, err, wide) = eval(&["--area", "wide"]);
    assert!(ok, "{err}");
    let wide = wide.unwrap();
    assert_eq!(wide["area"], "wide");
    // Centred, the take's 4 m of drift spans ±2 m about the centroid; started there, it walks 4 m away
    // (on top of the figure of eight's own extent: about 1 m mean, 2.7 m at most, when centred).
    let far = |r: &serde_json::Value| r["pelvis_from_anchors_max_m"].as_f64().unwrap();
    let mean = |r: &serde_json::Value| r["pelvis_from_anchors_mean_m"].as_f64().unwrap();
    assert!(
        mean(&wide) > 2.0 * mean(&standard),
        "wide {wide}\nstandard {standard}"
    );
    assert!(
        far(&wide) > far(&standard) + 0.5,
        "wide {wide}\nstandard {standard}"
    );
    assert!(far(&standard) >= mean(&standard) && mean(&standard) > 0.0);
    // A scalene triangle works; a malformed, a degenerate or a doubly given one is refused, saying why.
    let (ok, err, scalene) = eval(&["--anchors", "6,1.5,4"]);
    assert!(ok, "{err}");
    assert!(scalene.unwrap()["eee_cm"].as_f64().unwrap() > 0.0);
    // A further anchor, lifted: every solver accepts the larger frames.
    let (ok, err, lifted) = eval(&["--extra-anchor", "3,2,3"]);
    assert!(ok, "{err}");
    assert!(lifted.unwrap()["eee_cm"].as_f64().unwrap() > 0.0);
    for (bad, why) in [
        (vec!["--extra-anchor", "1,2"], "three numbers `X,Y,Z`"),
        (vec!["--extra-anchor", "0,0.1,0"], "at least 0.2 m apart"),
        (vec!["--anchors", "1,2"], "three numbers"),
        (vec!["--anchors", "3,x,2"], "three numbers"),
        (vec!["--anchors", "3,6,0"], "one line"),
        (vec!["--anchors", "0.1,0,3"], "at least 0.2 m apart"),
        (
            vec!["--anchors", "3,0,3", "--anchor-spacing", "4"],
            "cannot be used with",
        ),
        (vec!["--area", "huge"], "`standard` or `wide`"),
    ] {
        let (ok, err, _) = eval(&bad);
        assert!(!ok && err.contains(why), "{bad:?}: {err}");
    }
}

#[test]
fn survey_and_assign_fill_in_a_setup_from_the_simulator_and_keep_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let setup = dir.path().join("studio.toml");
    let original = "# my studio\n[anchors]\nanchor_o = { id = \"anchor_o\" }   # by the door\nanchor_x = { id = \"anchor_x\" }\nanchor_z = { id = \"anchor_z\" }\n\n[[subject]]\nname = \"performer\"\nlayout = \"feet\"\n";
    std::fs::write(&setup, original).unwrap();
    let s = setup.to_str().unwrap();

    // Assignment needs the anchors' positions first, and says so.
    let o = run(&["assign", "--source", "sim://demo?speed=5", "--out", s]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("anchor `anchor_o` needs `position = [x, y, z]`"),
        "{}",
        stderr(&o)
    );

    // Survey: the simulator's anchors range each other; positions written, the comments kept.
    let o = run(&[
        "survey",
        "--source",
        "sim://demo?anchor_ranges=1&speed=5",
        "--out",
        s,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The simulator's performer walks meanwhile, and the six tags' ranges join the survey: they refine
    // it, or find no offsets in the three anchors' own ranges, which then keep their triangle.
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("refined by a walk: 6 tags") || out.contains("a walk of 6 tags across"),
        "{out}"
    );
    let text = std::fs::read_to_string(&setup).unwrap();
    assert!(
        text.contains("# my studio") && text.contains("# by the door"),
        "{text}"
    );
    let doc: toml::Table = text.parse().unwrap();
    let position = |name: &str| -> Vec<f64> {
        doc["anchors"][name]["position"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_float().unwrap())
            .collect()
    };
    assert_eq!(position("anchor_o"), [0.0, 0.0, 0.0]);
    let (x, z) = (position("anchor_x"), position("anchor_z"));
    assert!(
        (x[0] - 3.0).abs() < 0.05 && x[1] == 0.0 && x[2] == 0.0,
        "{x:?}"
    );
    assert!(
        z[0].abs() < 0.05 && z[1] == 0.0 && (z[2] - 3.0).abs() < 0.05,
        "{z:?}"
    );
    // A command that cannot finish says why and leaves the file as it was.
    let fails_leaving_the_file = |args: &[&str], why: &str| {
        let o = run(args);
        assert!(!o.status.success(), "{args:?}");
        assert!(stderr(&o).contains(why), "{args:?}: {}", stderr(&o));
        assert_eq!(std::fs::read_to_string(&setup).unwrap(), text);
    };
    // No anchor–anchor ranges, nothing to survey.
    fails_leaving_the_file(
        &[
            "survey",
            "--source",
            "sim://demo?speed=5",
            "--out",
            s,
            "--seconds",
            "2",
        ],
        "anchors `anchor_o` and `anchor_x`: 0 range samples",
    );
    // An assignment less sure than asked.
    fails_leaving_the_file(
        &[
            "assign",
            "--source",
            "sim://demo?speed=5",
            "--out",
            s,
            "--min-confidence",
            "1",
        ],
        "below --min-confidence 1",
    );
    // Taken as it is, the assignment is right and the subject's sites are written.
    let o = run(&[
        "assign",
        "--source",
        "sim://demo?speed=5",
        "--out",
        s,
        "--min-confidence",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let setup_now = wip_mocap::device::setup::CaptureSetup::read(
        &setup,
        &wip_mocap::skeleton::LayoutRegistry::default(),
    )
    .unwrap();
    assert_eq!(
        setup_now.subjects[0].site_ids,
        ["pelvis", "head", "l_wrist", "r_wrist", "l_foot", "r_foot"]
    );

    // The measurements behind the README's figures run and say what they measured.
    let o = run(&[
        "survey",
        "--simulate",
        "--trials",
        "5",
        "--extra-anchor",
        "3,2,3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("5 simulated takes of 10 s, paper noise, 4 anchors")
            && out.contains("anchor_3"),
        "{out}"
    );
    // Three anchors keep their own triangle where the walk calls for no offsets in it (radios without
    // antenna delays, the paper's noise) and are refined where it does (the realistic model's delays); a
    // lifted fourth anchor is always refined.
    for (extra, refined, kept) in [
        (&[][..], 0, 2),
        (&["--noise", "realistic"][..], 2, 0),
        (&["--extra-anchor", "3,2,3"][..], 2, 0),
    ] {
        let mut args = vec!["survey", "--simulate", "--trials", "2", "--walk"];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.contains(&format!("walks that refined the survey: {refined} (too short: 0; three anchors kept, no offsets in their ranges: {kept})")),
            "{extra:?}: {out}"
        );
    }
    let o = run(&["assign", "--simulate"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout)
            .contains("1 takes of 10 s (paper noise, seed 0): 1 right")
    );
}

#[test]
fn check_passes_a_right_setup_and_names_a_swapped_pair() {
    use wip_mocap::pipeline::eval::{EvalConfig, Placement};
    use wip_mocap::recording::RecordingWriter;
    use wip_mocap::sim::{NoiseModel, rng::Rng, simulate};
    use wip_mocap::skeleton::{Anchors, SensorLayout};
    let dir = tempfile::tempdir().unwrap();
    // A simulated standing check, recorded as a take whose node names are the devices' ids.
    let cfg = EvalConfig {
        layout: SensorLayout::feet(),
        anchors: Anchors::square(3.0),
        placement: Placement::Centred,
        noise: NoiseModel::parse("paper").unwrap(),
        seed: 2,
        pair_timeout_s: 0.2,
    };
    let clip = cfg.place(&wip_mocap::pipeline::calibrate::standing_clip(
        5.0,
        30.0,
        &mut Rng::new(8),
    ));
    let take = dir.path().join("standing.csv");
    let ids: Vec<String> = ["T1", "T2", "T3", "T4", "T5", "T6", "A0", "A1", "A2"]
        .map(String::from)
        .to_vec();
    let mut w = RecordingWriter::new(
        std::fs::File::create(&take).unwrap(),
        ids.clone(),
        0,
        None,
        &[],
    )
    .unwrap();
    for s in simulate(&clip, &cfg.sim_config()) {
        w.write(&s).unwrap();
    }
    w.finish().unwrap();
    let setup = |sites: [&str; 6]| {
        let path = dir.path().join("setup.toml");
        std::fs::write(
            &path,
            format!(
                "[anchors]\nanchor_o = {{ id = \"A0\", position = [0.0, 0.0, 0.0] }}\nanchor_x = {{ id = \"A1\", position = [3.0, 0.0, 0.0] }}\nanchor_z = {{ id = \"A2\", position = [0.0, 0.0, 3.0] }}\n[[subject]]\nname = \"p\"\nlayout = \"feet\"\nsites = {{ pelvis = \"{}\", head = \"{}\", l_wrist = \"{}\", r_wrist = \"{}\", l_foot = \"{}\", r_foot = \"{}\" }}\n",
                sites[0], sites[1], sites[2], sites[3], sites[4], sites[5]
            ),
        )
        .unwrap();
        path
    };
    let uri = format!("replay://{}?speed=max", take.display());
    let right = setup(["T1", "T2", "T3", "T4", "T5", "T6"]);
    let o = run(&[
        "check",
        "--source",
        &uri,
        "--setup",
        right.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("the tags sit where the setup says"), "{out}");
    // Head and pelvis exchanged in the setup: named, and the command fails.
    let wrong = setup(["T2", "T1", "T3", "T4", "T5", "T6"]);
    let o = run(&[
        "check",
        "--source",
        &uri,
        "--setup",
        wrong.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(!o.status.success(), "{out}");
    assert!(out.contains("head and pelvis look swapped"), "{out}");
    // The simulated measurement runs and prints its table.
    let o = run(&["check", "--simulate", "--trials", "3", "--fault", "moved"]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.contains("| Moved | 3 of 3 | 3 of 3 |"), "{out}");
}
