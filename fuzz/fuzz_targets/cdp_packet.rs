//! Ciholas CDP datagrams: a parsed packet carries only finite ranges.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = wip_mocap::device::cdp::parse_packet(data) {
        assert!(p.ranges.iter().all(|r| r.distance_m.is_finite()));
    }
});
