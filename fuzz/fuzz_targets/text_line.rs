//! Text range lines from DIY boards: a parsed sample is finite and non-negative.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let line = String::from_utf8_lossy(data);
    if let Ok(s) = wip_mocap::device::text::parse_line(&line, 0.0, "self") {
        assert!(s.distance_m.is_finite() && s.distance_m >= 0.0);
    }
});
