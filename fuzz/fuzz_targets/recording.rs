//! Range recordings: every sample read back is finite and non-negative; errors name the file.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match wip_mocap::recording::read_recording(data, "fuzz.csv") {
        Ok(rec) => assert!(rec
            .samples
            .iter()
            .all(|s| s.distance_m.is_finite() && s.distance_m >= 0.0 && s.t.is_finite())),
        Err(e) => assert!(e.to_string().contains("fuzz.csv"), "{e}"),
    }
});
