//! Every parser against random and mutated input: it answers with a value or an error, never a panic, and
//! its errors name the place (file and line where the format has lines). Each property starts from a valid
//! input the project makes itself (the demo walk, a recording, a CDP packet, an NLink frame, the example
//! capture setup, the test model, the humanoid rig) and damages it: flipped bytes, cuts, insertions and
//! huge numbers. `PROPTEST_CASES=10000 cargo test --test hostile_input` runs them longer.

use proptest::prelude::*;
use wip_mocap::device::cdp::{self, build};
use wip_mocap::device::nlink::{self, NLinkDecoder};
use wip_mocap::device::setup::CaptureSetup;
use wip_mocap::device::{SourceSpec, text};
use wip_mocap::motion::Bvh;
use wip_mocap::motion::demo::demo_bvh;
use wip_mocap::recording::{MAGIC, RecordingWriter, read_recording};
use wip_mocap::rig::RigSkeleton;
use wip_mocap::sim::RangeSample;
use wip_mocap::skeleton::{Anchors, LayoutRegistry};

/// One damage to a valid input.
#[derive(Clone, Debug)]
enum Damage {
    /// Overwrite the byte at this fraction of the length.
    Flip(f64, u8),
    /// Keep only this fraction.
    Cut(f64),
    /// Insert these bytes at this fraction.
    Insert(f64, Vec<u8>),
    /// Replace the first number at or after this fraction by a huge, negative or non-finite one.
    Number(f64, &'static str),
}

fn damage() -> impl Strategy<Value = Damage> {
    let huge = prop::sample::select(vec![
        "1e300",
        "-1e300",
        "18446744073709551615",
        "1000000000000000000",
        "NaN",
        "inf",
        "-0",
        "99999999999",
    ]);
    prop_oneof![
        (0.0..1.0f64, any::<u8>()).prop_map(|(at, b)| Damage::Flip(at, b)),
        (0.0..1.0f64).prop_map(Damage::Cut),
        (0.0..1.0f64, prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, b)| Damage::Insert(at, b)),
        (0.0..1.0f64, huge).prop_map(|(at, n)| Damage::Number(at, n)),
    ]
}

fn apply(input: &[u8], damages: &[Damage]) -> Vec<u8> {
    let mut v = input.to_vec();
    for d in damages {
        let at = |f: f64, len: usize| ((f * len as f64) as usize).min(len);
        match d {
            Damage::Flip(f, b) if !v.is_empty() => {
                let i = at(*f, v.len() - 1);
                v[i] = *b;
            }
            Damage::Flip(..) => {}
            Damage::Cut(f) => v.truncate(at(*f, v.len())),
            Damage::Insert(f, bytes) => {
                let i = at(*f, v.len());
                v.splice(i..i, bytes.iter().copied());
            }
            Damage::Number(f, n) => {
                let start = at(*f, v.len());
                if let Some(i) = (start..v.len()).find(|&i| v[i].is_ascii_digit()) {
                    let end = (i..v.len())
                        .find(|&j| !(v[j].is_ascii_digit() || v[j] == b'.'))
                        .unwrap_or(v.len());
                    v.splice(i..end, n.bytes());
                }
            }
        }
    }
    v
}

fn damaged(input: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(damage(), 1..4).prop_map(move |d| apply(&input, &d))
}

fn demo_text() -> Vec<u8> {
    demo_bvh(0.5).to_text().into_bytes()
}

fn recording_text() -> Vec<u8> {
    let anchors = Anchors::square(3.0);
    let nodes: Vec<String> = ["pelvis", "head"]
        .iter()
        .map(|s| s.to_string())
        .chain(anchors.names.iter().cloned())
        .collect();
    let mut w = RecordingWriter::new(Vec::new(), nodes, 2, Some(&anchors), &[]).unwrap();
    for k in 0..20 {
        w.write(&RangeSample {
            t: f64::from(k) / 30.0,
            node_a: (k % 2) as u16,
            node_b: 2 + (k % 3) as u16,
            distance_m: 1.5 + f64::from(k) * 0.01,
            quality: 0.9,
        })
        .unwrap();
    }
    w.finish().unwrap()
}

fn cdp_packet() -> Vec<u8> {
    let mut p = build::header(7, 0x0100);
    build::distance_v2(&mut p, 0x0001, 0x0002, 610, 40_000);
    build::distance_v1(&mut p, 0x0001, 1500, -8500);
    build::twr_v1(&mut p, 0x0002, 0x0101, 2250);
    p
}

/// The line number an error message names after `origin:`, if any.
fn line_of(message: &str, origin: &str) -> Option<usize> {
    message
        .strip_prefix(&format!("{origin}:"))?
        .split(':')
        .next()?
        .parse()
        .ok()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(
        std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
    ))]

    #[test]
    fn bvh_never_panics_and_names_the_file(bytes in damaged(demo_text())) {
        let text = String::from_utf8_lossy(&bytes);
        if let Err(e) = Bvh::parse(&text, "walk.bvh") {
            prop_assert!(e.to_string().contains("walk.bvh"), "{e}");
        }
    }

    #[test]
    fn recordings_never_panic_and_name_file_and_line(bytes in damaged(recording_text())) {
        match read_recording(&bytes[..], "r.csv") {
            Ok(rec) => prop_assert!(rec
                .samples
                .iter()
                .all(|s| s.distance_m.is_finite() && s.distance_m >= 0.0 && s.t.is_finite())),
            Err(e) => {
                let m = e.to_string();
                let lines = bytes.split(|&b| b == b'\n').count();
                prop_assert!(line_of(&m, "r.csv").is_some_and(|l| l <= lines), "{m}");
            }
        }
    }

    #[test]
    fn random_recordings_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let mut text = format!("{MAGIC}\n").into_bytes();
        text.extend(bytes);
        let _ = read_recording(&text[..], "r.csv");
    }

    #[test]
    fn cdp_packets_never_panic(bytes in damaged(cdp_packet())) {
        if let Ok(p) = cdp::parse_packet(&bytes) {
            prop_assert!(p.ranges.iter().all(|r| r.distance_m.is_finite()));
        }
    }

    #[test]
    fn random_cdp_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let _ = cdp::parse_packet(&bytes);
    }

    #[test]
    fn nlink_streams_never_panic_and_resynchronise(
        garbage in damaged(nlink::build::node_frame3(1, 0, 5, &[(2, 1, 1500, 160, 170), (2, 2, 2300, 150, 160)]))
    ) {
        // Garbage can open with a false header that claims a long frame: the valid frames after it are
        // read once the stream has gone on past that length, as a live port's does.
        let good = nlink::build::node_frame3(1, 0, 9, &[(2, 1, 1234, 160, 170)]);
        let mut stream = garbage;
        while stream.len() < 2 * 4096 {
            stream.extend_from_slice(&good);
        }
        let mut rows = Vec::new();
        let mut d = NLinkDecoder::new();
        // Fed in uneven pieces, as a serial port delivers them.
        for chunk in stream.chunks(7) {
            d.push(chunk, |r| rows.push(r));
        }
        prop_assert!(
            rows.iter().any(|r| r.nodes.iter().any(|n| n.distance_m == 1.234)),
            "the valid frames after the garbage are read"
        );
    }

    #[test]
    fn text_lines_never_panic(line in ".{0,300}") {
        if let Ok(s) = text::parse_line(&line, 0.0, "self") {
            prop_assert!(s.distance_m.is_finite() && s.distance_m >= 0.0);
        }
    }

    #[test]
    fn source_uris_never_panic(uri in "[a-z]{0,7}(://)?[ -~]{0,60}") {
        let _ = SourceSpec::parse(&uri);
    }

    #[test]
    fn capture_setups_never_panic_and_name_the_file(
        bytes in damaged(include_bytes!("../assets/config/setup.example.toml").to_vec())
    ) {
        let text = String::from_utf8_lossy(&bytes);
        if let Err(e) = CaptureSetup::parse(&text, "setup.toml", &LayoutRegistry::default()) {
            prop_assert!(e.to_string().starts_with("setup.toml:"), "{e}");
        }
    }

    #[test]
    fn onnx_models_never_panic(
        bytes in damaged(std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/wip/tiny_h.onnx")).unwrap())
    ) {
        let _ = wip_mocap::solve::wip::contract::Contract::from_bytes(&bytes, "m.onnx");
    }

    #[test]
    fn gltf_rigs_never_panic(bytes in damaged(wip_mocap::rig::generate::humanoid().to_glb().unwrap())) {
        let _ = RigSkeleton::from_gltf(&bytes, "rig.glb");
    }
}
