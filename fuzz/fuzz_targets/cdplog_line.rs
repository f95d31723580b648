//! Lines of a raw CDP log (`.cdplog`): a line that parses gives a finite time and a packet that the
//! packet parser then reads without a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let line = String::from_utf8_lossy(data);
    if let Some((t, payload)) = wip_mocap::device::replay::parse_cdplog_line(&line) {
        assert!(t.is_finite());
        let _ = wip_mocap::device::cdp::parse_packet(&payload);
    }
});
