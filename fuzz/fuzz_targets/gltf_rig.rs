//! glTF / GLB character rigs: cycles, singular or non-finite matrices and broken buffers are errors.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = wip_mocap::rig::RigSkeleton::from_gltf(data, "fuzz.glb");
});
