//! Source URIs (`cdp://`, `nlink://`, `serial://`, `replay://`, `sim://`).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = wip_mocap::device::SourceSpec::parse(&String::from_utf8_lossy(data));
});
