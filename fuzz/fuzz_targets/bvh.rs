//! BVH motion files: any bytes parse to a clip or an error that names the file, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Err(e) = wip_mocap::motion::Bvh::parse(&text, "fuzz.bvh") {
        assert!(e.to_string().contains("fuzz.bvh"), "{e}");
    }
});
