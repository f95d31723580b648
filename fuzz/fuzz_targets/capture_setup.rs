//! Capture setup TOML files: errors name the file (and the line where there is one).
#![no_main]
use libfuzzer_sys::fuzz_target;
use wip_mocap::device::setup::CaptureSetup;
use wip_mocap::skeleton::LayoutRegistry;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Err(e) = CaptureSetup::parse(&text, "fuzz.toml", &LayoutRegistry::default()) {
        assert!(e.to_string().starts_with("fuzz.toml:"), "{e}");
    }
});
