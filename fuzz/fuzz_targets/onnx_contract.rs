//! WiP model files: the protobuf reader and the contract check, before any inference session.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = wip_mocap::solve::wip::contract::Contract::from_bytes(data, "fuzz.onnx");
});
