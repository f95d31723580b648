//! Tests on real third-party motion capture from `../shared/data` (never committed into the project).
//!
//! Each test extracts the few files it needs from the archives with the system's `tar` into a temporary
//! directory. When `../shared/data` or an archive is absent a test is skipped through the skip log (see
//! `plugin/test_support.rs`; a failure where `WIP_REQUIRE` names `shared-data`), so `cargo test` works on a
//! fresh machine with the project's own fixtures only. An archive that is present but cannot be read, or a
//! file in it that does not parse, fails the test.

use glam::DVec3;
use std::path::{Path, PathBuf};
use std::process::Command;
use wip_mocap::motion::{Clip, ClipOptions, load_clip};
use wip_mocap::pipeline::eval::{EvalConfig, evaluate_clip};
use wip_mocap::sim::NoiseModel;
use wip_mocap::skeleton::{Anchors, SensorLayout, smpl};
use wip_mocap::solve::MdsProcrustes;

fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    p.is_dir().then_some(p)
}

#[path = "../plugin/test_support.rs"]
mod test_support;
use test_support::{Need, current_test, skip, validate_glb};

/// Extracts `members` of `archive` into a fresh temp dir. `Err` says what is absent (a skip); a present
/// archive that `tar` cannot read panics.
fn extract(archive: &str, members: &[&str]) -> Result<(tempfile::TempDir, Vec<PathBuf>), String> {
    let data = shared_data().ok_or("../shared/data is absent")?;
    let tar = data.join(archive);
    if !tar.is_file() {
        return Err(format!("{} is absent", tar.display()));
    }
    let dir = tempfile::tempdir().expect("a temporary directory");
    let status = Command::new("tar")
        .arg("-xJf")
        .arg(&tar)
        .arg("-C")
        .arg(dir.path())
        .arg("--occurrence=1")
        .args(members)
        .status()
        .unwrap_or_else(|e| panic!("{} is present but `tar` cannot run: {e}", tar.display()));
    assert!(
        status.success(),
        "tar failed on {} (members {members:?}): the archive is present but unreadable",
        tar.display()
    );
    let paths = members.iter().map(|m| dir.path().join(m)).collect();
    Ok((dir, paths))
}

macro_rules! or_skip {
    ($e:expr) => {
        match $e {
            Ok(v) => v,
            Err(why) => {
                skip(Need::SharedData, &current_test(), &why);
                return;
            }
        }
    };
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Anatomical checks that catch wrong units, up axes, left/right swaps and bad joint choices. The ranges
/// are wide on purpose: the CMU `_scaled` files put the subject at about 1.4 m tall.
fn check_plausible(clip: &Clip, what: &str) {
    let n = clip.frame_count();
    assert!(n > 10, "{what}: {n} frames");
    // Heights above the lowest foot of the frame: the CMU playground clips climb.
    let low = |f: usize| {
        clip.frame(f)[smpl::L_FOOT]
            .y
            .min(clip.frame(f)[smpl::R_FOOT].y)
    };
    let head = median(
        (0..n)
            .map(|f| clip.frame(f)[smpl::HEAD].y - low(f))
            .collect(),
    );
    assert!(
        (1.0..2.0).contains(&head),
        "{what}: median head height above the feet {head:.3} m ({:?})",
        clip.notes
    );
    let pelvis = median(
        (0..n)
            .map(|f| clip.frame(f)[smpl::PELVIS].y - low(f))
            .collect(),
    );
    assert!(
        (0.55..1.2).contains(&pelvis),
        "{what}: median pelvis height above the feet {pelvis:.3} m"
    );
    // Forward = (left hip − right hip) × up; the toes must point forward (a left/right swap reverses it).
    let toes: Vec<f64> = (0..n)
        .map(|f| {
            let j = clip.frame(f);
            let fwd = (j[smpl::L_HIP] - j[smpl::R_HIP])
                .cross(DVec3::Y)
                .normalize();
            (j[smpl::L_FOOT] - j[smpl::L_ANKLE]).dot(fwd)
                + (j[smpl::R_FOOT] - j[smpl::R_ANKLE]).dot(fwd)
        })
        .collect();
    assert!(
        median(toes) > 0.05,
        "{what}: toes do not point forward: left/right or axes are wrong"
    );
    let len = |f: usize, a: usize, b: usize| (clip.frame(f)[a] - clip.frame(f)[b]).length();
    for (name, l, r, lo, hi) in [
        (
            "thigh",
            (smpl::L_HIP, smpl::L_KNEE),
            (smpl::R_HIP, smpl::R_KNEE),
            0.24,
            0.55,
        ),
        (
            "shin",
            (smpl::L_KNEE, smpl::L_ANKLE),
            (smpl::R_KNEE, smpl::R_ANKLE),
            0.24,
            0.55,
        ),
        (
            "upper arm",
            (smpl::L_SHOULDER, smpl::L_ELBOW),
            (smpl::R_SHOULDER, smpl::R_ELBOW),
            0.16,
            0.4,
        ),
        (
            "forearm",
            (smpl::L_ELBOW, smpl::L_WRIST),
            (smpl::R_ELBOW, smpl::R_WRIST),
            0.14,
            0.35,
        ),
        (
            "foot",
            (smpl::L_ANKLE, smpl::L_FOOT),
            (smpl::R_ANKLE, smpl::R_FOOT),
            0.06,
            0.22,
        ),
    ] {
        let (a, b) = (len(0, l.0, l.1), len(0, r.0, r.1));
        assert!((lo..hi).contains(&a), "{what}: left {name} {a:.3} m");
        assert!(
            (a - b).abs() < 0.1 * a,
            "{what}: {name} left {a:.3} vs right {b:.3}"
        );
    }
    // The spine fill-in stays between pelvis and neck.
    let f0 = clip.frame(0);
    let chain = [
        smpl::PELVIS,
        smpl::SPINE1,
        smpl::SPINE2,
        smpl::SPINE3,
        smpl::NECK,
        smpl::HEAD,
    ];
    let up: Vec<f64> = chain
        .iter()
        .map(|&j| (f0[j] - f0[smpl::PELVIS]).dot((f0[smpl::NECK] - f0[smpl::PELVIS]).normalize()))
        .collect();
    assert!(
        up.windows(2).all(|w| w[1] > w[0] - 0.02),
        "{what}: spine order {up:?}"
    );
    // Floor: the feet reach y = 0 (by construction) and rarely go below it. (Some CMU conversions have single
    // glitch frames 20 cm under the floor, hence a percentile rather than the minimum.)
    let mut lows: Vec<f64> = (0..n).map(low).collect();
    lows.sort_by(f64::total_cmp);
    assert!(
        lows[n / 100] > -0.05,
        "{what}: in 1 % of frames a foot sinks {:.3} m below the floor",
        lows[n / 100]
    );
}

#[test]
fn every_skeleton_family_maps_to_plausible_smpl() {
    let bandai = [
        "bandai-namco-motiondataset/dataset/Bandai-Namco-Research-Motiondataset-1/data/dataset-1_bye_feminine_001.bvh",
        "bandai-namco-motiondataset/dataset/Bandai-Namco-Research-Motiondataset-2/data/dataset-2_raise-up-both-hands_active_001.bvh",
    ];
    let cmu = [
        "cmu-bvh-sampler/Przestr_motion-capture/data/02/02_01.bvh",
        "cmu-bvh-sampler/Przestr_motion-capture/data/16/16_01.bvh",
        "cmu-bvh-sampler/TMoCo_InverseKinematics/bvh/02_01.bvh",
        "cmu-bvh-sampler/beemsoft_webxr-handtracking-playground/public/shared/bvh/60/60_01_scaled.bvh",
        "cmu-bvh-sampler/yuki-koyama_bvh11/resources/131_01.bvh",
    ];
    let extra = [
        "cmu-extra/IClone_CMU_subject001/All_BVH/subjects/001/001_08.bvh",
        "cmu-extra/acLSTM_CMU_daz/train_data_bvh/martial/08.bvh",
    ];
    let expected_family = [
        "bandai-namco",
        "bandai-namco",
        "cmu-daz",
        "cmu-raw",
        "cmu-motionbuilder",
        "cmu-daz",
        "cmu-3dsmax",
        "reallusion-cc",
        "cmu-daz",
    ];
    let (_a, mut files) = or_skip!(extract("bandai-namco.tar.xz", &bandai));
    let (_b, f2) = or_skip!(extract("cmu-sampler.tar.xz", &cmu));
    let (_c, f3) = or_skip!(extract("cmu-extra.tar.xz", &extra));
    files.extend(f2);
    files.extend(f3);
    for (f, family) in files.iter().zip(expected_family) {
        let clip = load_clip(f, &ClipOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        let what = f.file_name().unwrap().to_string_lossy().to_string();
        eprintln!("{what}: {:?}", clip.notes);
        assert_eq!(
            clip.notes[0],
            format!("skeleton family: {family}"),
            "{what}"
        );
        check_plausible(&clip, &what);
    }
}

#[test]
fn raw_cmu_units_and_bandai_centimetres_are_detected() {
    let (_d, files) = or_skip!(extract(
        "cmu-sampler.tar.xz",
        &[
            "cmu-bvh-sampler/Przestr_motion-capture/data/16/16_01.bvh",
            "cmu-bvh-sampler/beemsoft_webxr-handtracking-playground/public/shared/bvh/60/60_01_scaled.bvh"
        ]
    ));
    let raw = load_clip(&files[0], &ClipOptions::default()).unwrap();
    assert!(
        raw.notes
            .iter()
            .any(|n| n.starts_with("units: CMU units (auto")),
        "{:?}",
        raw.notes
    );
    let scaled = load_clip(&files[1], &ClipOptions::default()).unwrap();
    assert!(
        scaled.notes.iter().any(|n| n.starts_with("units: m (auto")),
        "{:?}",
        scaled.notes
    );
    let (_e, b) = or_skip!(extract(
        "bandai-namco.tar.xz",
        &[
            "bandai-namco-motiondataset/dataset/Bandai-Namco-Research-Motiondataset-1/data/dataset-1_bye_feminine_001.bvh"
        ]
    ));
    let clip = load_clip(&b[0], &ClipOptions::default()).unwrap();
    assert!(
        clip.notes.iter().any(|n| n.starts_with("units: cm (auto")),
        "{:?}",
        clip.notes
    );
    assert_eq!(clip.fps, 30.0);
}

#[test]
fn mds_on_real_motion_is_exact_when_clean_and_worse_with_each_noise_model() {
    let (_d, files) = or_skip!(extract(
        "cmu-sampler.tar.xz",
        &["cmu-bvh-sampler/TMoCo_InverseKinematics/bvh/02_01.bvh"]
    ));
    let clip = load_clip(&files[0], &ClipOptions::default()).unwrap();
    let run = |noise| {
        let cfg = EvalConfig {
            layout: SensorLayout::feet(),
            anchors: Anchors::square(3.0),
            placement: wip_mocap::pipeline::eval::Placement::Centred,
            noise,
            seed: 1,
            pair_timeout_s: 0.2,
        };
        let mut mds = MdsProcrustes::new(cfg.layout.clone(), cfg.anchors.clone());
        evaluate_clip(&clip, &mut mds, 0, &cfg)
    };
    let clean = run(NoiseModel::Clean);
    let paper = run(NoiseModel::paper());
    let realistic = run(NoiseModel::parse("realistic").unwrap());
    eprintln!(
        "EEE clean {:?} paper {:?} realistic {:?}",
        clean.eee, paper.eee, realistic.eee
    );
    assert!(clean.eee.unwrap() < 0.005);
    assert!(paper.eee.unwrap() > 0.05 && realistic.eee.unwrap() > 0.05);
}

#[test]
fn real_files_round_trip_through_the_bvh_writer() {
    let (_d, files) = or_skip!(extract(
        "cmu-sampler.tar.xz",
        &[
            "cmu-bvh-sampler/Przestr_motion-capture/data/02/02_01.bvh",
            "cmu-bvh-sampler/TMoCo_InverseKinematics/bvh/02_01.bvh"
        ]
    ));
    let (_e, b) = or_skip!(extract(
        "bandai-namco.tar.xz",
        &[
            "bandai-namco-motiondataset/dataset/Bandai-Namco-Research-Motiondataset-1/data/dataset-1_bye_feminine_001.bvh"
        ]
    ));
    for f in files.iter().chain(&b) {
        let original = wip_mocap::motion::Bvh::read(f).unwrap();
        let again = wip_mocap::motion::Bvh::parse(&original.to_text(), "written").unwrap();
        assert_eq!(original, again, "{}", f.display());
    }
}

#[test]
fn a_resting_dogs_paws_and_a_dogs_on_a_table_touch_the_floor() {
    // MANN D1_045_KAN01_001: the dog lies for most of the clip (its withers' median height a seventh of
    // its standing one); D1_ex03_KAN02_006: it stands for minutes on a 0.76 m table. The metrics' rule
    // takes the standing body's height and each foot's floor near the frame, so the pipeline's contacts
    // on the true sites agree with it (by a clip-wide floor and the median height: 0.53 and 0.59).
    use wip_mocap::animal::{QuadrupedSetup, standing_withers_height, withers_height};
    use wip_mocap::pipeline::animal::{AnimalOptions, AnimalReport, track};
    let (_dir, clips) = or_skip!(dog_clips(&["D1_045_KAN01_001", "D1_ex03_KAN02_006"]));
    for clip in &clips {
        let setup = QuadrupedSetup::for_clip(clip, "quadruped").unwrap();
        let t = track(clip, &setup, None, &AnimalOptions::default()).unwrap();
        let standing = standing_withers_height(&t.truth);
        assert!((0.35..0.5).contains(&standing), "{standing}");
        assert!(withers_height(&t.truth) <= standing);
        let r = AnimalReport::measure(&clip.name, &t);
        assert!(r.contact_accuracy > 0.75, "{}: {r:?}", clip.name);
    }
}

#[test]
fn a_dog_that_walks_past_the_anchors_keeps_its_paws_on_the_floor() {
    // MANN D1_031_KAN01_001: the dog travels 8 m, 2.5 m past each side of the 3 m anchor square. There
    // the frame's own multilateration puts a paw on the floor tens of centimetres up; the site tracker
    // checks a quadruped's paws against it across the floor only (`StanceSettings::check_height`).
    use wip_mocap::animal::{FOOT_SITES, QuadrupedSetup};
    use wip_mocap::pipeline::animal::{AnimalOptions, AnimalReport, track};
    use wip_mocap::solve::{SiteTracker, StanceSettings, TrackerSettings};
    let (_dir, clips) = or_skip!(dog_clips(&["D1_031_KAN01_001"]));
    let clip = &clips[0];
    let setup = QuadrupedSetup::for_clip(clip, "quadruped").unwrap();
    // Site error, cm, over three seeds, with the paws' stance settings `stance`.
    let run = |stance: StanceSettings| {
        (0..3)
            .map(|seed| {
                let cfg = EvalConfig {
                    layout: setup.layout.clone(),
                    anchors: Anchors::square(3.0),
                    placement: wip_mocap::pipeline::eval::Placement::Centred,
                    noise: NoiseModel::paper(),
                    seed,
                    pair_timeout_s: 0.2,
                };
                let mut tracker = SiteTracker::new(
                    cfg.layout.clone(),
                    cfg.anchors.clone(),
                    TrackerSettings::default(),
                )
                .unwrap()
                .with_feet(&FOOT_SITES, stance)
                .unwrap();
                let t = track(
                    clip,
                    &setup,
                    Some((&mut tracker, &cfg)),
                    &AnimalOptions::default(),
                )
                .unwrap();
                AnimalReport::measure(&clip.name, &t).sensor_error_cm / 3.0
            })
            .sum::<f64>()
    };
    // The dog sits through much of the clip: its median height, as a field take would measure it.
    let stance = StanceSettings::for_height(0.25);
    assert!(!stance.check_height);
    let across = run(stance);
    let full = run(StanceSettings {
        check_height: true,
        ..stance
    });
    assert!(
        across < 0.7 * full,
        "site error {across} cm checked across the floor, {full} cm checked in height too"
    );
}

/// A walking dog clip (MANN D1_047z_KAN01_004: walk and pace) from the dog archive.
fn dog_clip() -> Result<(tempfile::TempDir, Clip), String> {
    let (dir, mut clips) = dog_clips(&["D1_047z_KAN01_004"])?;
    Ok((dir, clips.remove(0)))
}

/// The MANN dog's clips of these names (without `.bvh`) from the dog archive, at 30 fps.
fn dog_clips(names: &[&str]) -> Result<(tempfile::TempDir, Vec<Clip>), String> {
    let members: Vec<String> = names
        .iter()
        .map(|n| format!("dog-mann/MotionCapture/{n}.bvh"))
        .collect();
    let members: Vec<&str> = members.iter().map(String::as_str).collect();
    let (dir, paths) = extract("dog-mann-train.tar.xz", &members)?;
    let clips = paths
        .iter()
        .map(|path| {
            wip_mocap::motion::load_skeleton_clip(
                path,
                wip_mocap::motion::Units::Auto,
                wip_mocap::motion::UpAxis::Auto,
                Some(30.0),
            )
            .unwrap_or_else(|e| panic!("{} is present but does not load: {e}", path.display()))
        })
        .collect();
    Ok((dir, clips))
}

#[test]
fn the_dog_is_a_quadruped_and_its_true_contacts_and_gait_are_found() {
    use wip_mocap::animal::QuadrupedSetup;
    use wip_mocap::pipeline::animal::{AnimalOptions, AnimalReport, track};
    let (_dir, clip) = or_skip!(dog_clip());
    let setup = QuadrupedSetup::for_clip(&clip, "quadruped+tail").unwrap();
    assert_eq!(
        setup.layout.site_names(),
        [
            "Spine1",
            "Head",
            "LeftHand.end",
            "RightHand.end",
            "LeftFoot.end",
            "RightFoot.end",
            "Tail1.end"
        ]
    );
    let t = track(&clip, &setup, None, &AnimalOptions::default()).unwrap();
    let r = AnimalReport::measure(&clip.name, &t);
    // The dog is about 0.4 m at the withers (cm file units detected).
    assert!(
        (0.3..0.6).contains(&t.withers_height),
        "{}",
        t.withers_height
    );
    assert!(r.contact_accuracy > 0.8, "{r:?}");
    // Only the steady runs of one gait are averaged (4 of the clip's 14 cycles).
    assert!(r.cycles_accepted >= 4, "{r:?}");
    // Averaging leaves true sites where they are; locking takes out some of the capture's own skate.
    assert!(
        r.foot_skate_locked_cm_s < 0.6 * r.foot_skate_raw_cm_s,
        "{r:?}"
    );
    assert!(
        r.foot_skate_locked_cm_s < 0.3 * r.foot_skate_averaged_cm_s,
        "{r:?}"
    );
}

#[test]
fn the_dog_drives_the_camel_and_the_fox() {
    use wip_mocap::pipeline::animal::AnimalOptions;
    let (dir, clip) = or_skip!(dog_clip());
    let mut rigs = vec![(
        "camel.glb".to_string(),
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/rigs/camel.glb"
        ))
        .unwrap(),
    )];
    let fox = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/rigs/Fox.glb");
    match std::fs::read(&fox) {
        Ok(b) => rigs.push(("Fox.glb".into(), b)),
        Err(e) => skip(
            Need::SharedData,
            "the_dog_drives_the_camel_and_the_fox (the Fox half)",
            &format!("{}: {e}", fox.display()),
        ),
    }
    for (name, bytes) in rigs {
        let d = wip_mocap::pipeline::drive::drive_quadruped(
            &bytes,
            &name,
            &clip,
            "quadruped",
            None,
            &AnimalOptions::default(),
        )
        .unwrap();
        let r = &d.report;
        eprintln!("{name}: {r:?}");
        assert_eq!(r.frames, clip.frame_count());
        // Dog proportions on other bodies: the feet and head land within 4 % of the rig's height on
        // average (the rest is out of the rig's reach, e.g. where a dog's neck bends further; measured:
        // camel 2.5 %, Fox 3.7 %). The targets are the dog's true sites as captured: gait averaging
        // leaves true sites as they are.
        assert!(
            r.effector_error_cm / 100.0 < 0.04 * r.rig_height_m,
            "{name}: {r:?}"
        );
        assert!(r.bone_length_change_pct < 0.5, "{name}: {r:?}");
        let g = gltf::Gltf::from_slice(&d.glb).unwrap();
        assert_eq!(g.animations().count(), 1);
        let written = dir.path().join(format!("driven-{name}"));
        std::fs::write(&written, &d.glb).unwrap();
        validate_glb("the_dog_drives_the_camel_and_the_fox", &written);
    }
}
