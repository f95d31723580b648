//! Benchmark: device-layer throughput on one core.
//!
//! - CDP: packets of 8 DistanceV2 items through `cdp::parse_packet`.
//! - NLink: a byte stream of NodeFrame3 rows (8 nodes each) through `NLinkDecoder`, in 4 KiB chunks.
//! - Text: `a,b,d,q` lines through `LineSplitter` + `parse_line`.
//! - Assembler: one sample pushed plus one 9-node frame built (the per-frame cost of a live subject).
//!
//! Each figure is the median of `WIP_BENCH_RUNS` (default 7) runs. `cargo bench --bench parsers`

use std::hint::black_box;
use std::time::Instant;
use wip_mocap::assemble::FrameAssembler;
use wip_mocap::device::cdp::{build, parse_packet};
use wip_mocap::device::nlink::{NLinkDecoder, build as nl};
use wip_mocap::device::text::{LineSplitter, parse_line};
use wip_mocap::sim::RangeSample;
use wip_mocap::skeleton::Anchors;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let runs: usize = std::env::var("WIP_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);

    let mut pkt = build::header(1, 0x0100);
    for k in 0..8 {
        build::distance_v2(&mut pkt, k, k + 1, 1000 + k, 30_000);
    }
    let n = 200_000;
    let cdp = median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                let mut s = 0usize;
                for _ in 0..n {
                    s += parse_packet(black_box(&pkt)).unwrap().ranges.len();
                }
                black_box(s);
                (n * 8) as f64 / t.elapsed().as_secs_f64()
            })
            .collect(),
    );

    let nodes: Vec<(u8, u8, i32, u8, u8)> =
        (0..8).map(|k| (1, k, 1000 + k as i32, 180, 160)).collect();
    let mut stream = Vec::new();
    for k in 0..50_000 {
        stream.extend(nl::node_frame3(2, (k % 6) as u8, k, &nodes));
    }
    let nlink = median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                let mut d = NLinkDecoder::new();
                let mut s = 0usize;
                for c in stream.chunks(4096) {
                    d.push(black_box(c), |r| s += r.samples(0.0).count());
                }
                black_box(s);
                s as f64 / t.elapsed().as_secs_f64()
            })
            .collect(),
    );

    let text: String = (0..200_000)
        .map(|k| {
            format!(
                "T{},A{},{:.3},0.9\n",
                k % 6,
                k % 3,
                1.0 + (k % 100) as f64 * 0.01
            )
        })
        .collect();
    let lines = median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                let mut sp = LineSplitter::default();
                let mut s = 0usize;
                sp.push(black_box(text.as_bytes()), |l| {
                    s += parse_line(l, 0.0, "x").is_ok() as usize
                });
                black_box(s);
                s as f64 / t.elapsed().as_secs_f64()
            })
            .collect(),
    );

    let anchors = Anchors::square(3.0);
    let m = 100_000;
    let asm_us = median(
        (0..runs)
            .map(|_| {
                let mut a = FrameAssembler::new(6, anchors.clone(), 0.2);
                let t = Instant::now();
                for k in 0..m {
                    let s = RangeSample {
                        t: k as f64 * 1e-3,
                        node_a: (k % 6) as u16,
                        node_b: 6 + (k % 3) as u16,
                        distance_m: 2.0,
                        quality: 1.0,
                    };
                    a.push(&s).unwrap();
                    black_box(a.frame_at(k as f64 * 1e-3));
                }
                t.elapsed().as_secs_f64() / m as f64 * 1e6
            })
            .collect(),
    );

    println!("parsers ({runs} runs, medians, one thread):");
    println!("  CDP DistanceV2       {:>12.0} samples/s", cdp);
    println!("  NLink NodeFrame3     {:>12.0} samples/s", nlink);
    println!("  text lines           {:>12.0} samples/s", lines);
    println!("  assembler push+frame {:>12.3} µs", asm_us);
}
