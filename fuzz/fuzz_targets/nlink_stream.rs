//! Nooploop NLink serial streams, fed in uneven pieces as a port delivers them.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut decoder = wip_mocap::device::nlink::NLinkDecoder::new();
    let piece = 1 + data.first().copied().unwrap_or(7) as usize % 31;
    for chunk in data.chunks(piece) {
        decoder.push(chunk, |row| {
            assert!(row.nodes.iter().all(|n| n.distance_m.is_finite()));
        });
    }
});
