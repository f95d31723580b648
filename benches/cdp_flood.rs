//! Benchmark: the CDP source under a loopback flood of mostly garbage, through the capture setup's router.
//!
//! A sender thread sends `WIP_FLOOD_RATE` datagrams per second (default 100,000) for `WIP_FLOOD_SECONDS`
//! (default 5) to `cdp://127.0.0.1:PORT`. One in a hundred is a valid packet from the setup's pelvis tag
//! (its own sequence numbers, one range to an anchor); the others, in turn: random bytes, a valid packet cut
//! short, and a well-formed packet from an invented device (a new serial and new ids each time, a
//! 4,294,967 m range). The main thread drains the source and routes every sample as `record` and the Bevy
//! plugin do.
//!
//! It prints what was sent and what became of it, by kind, the send and decode rates, and the process's
//! resident memory before and after (VmRSS, and the peak VmHWM, from /proc/self/status). The accounting
//! must close: every valid packet sent is either received or counted as lost (in the kernel, by the
//! sequence gaps; or dropped by the source's overflow), but for those lost after the last one received,
//! which leave no gap; the run checks and reports it.
//! `cargo bench --bench cdp_flood`

use std::net::UdpSocket;
use std::time::{Duration, Instant};
use wip_mocap::device::cdp::build;
use wip_mocap::device::setup::{CaptureSetup, MAX_UNKNOWN_IDS, Router};
use wip_mocap::device::{DEFAULT_CAPACITY, SourceMessage, open_source};
use wip_mocap::skeleton::LayoutRegistry;

const SETUP: &str = r#"
[anchors]
anchor_o = { id = "00:00:0101", position = [0.0, 0.0, 0.0] }
anchor_x = { id = "00:00:0102", position = [3.0, 0.0, 0.0] }
anchor_z = { id = "00:00:0103", position = [0.0, 0.0, 3.0] }

[[subject]]
name = "performer"
sites = { pelvis = "00:00:0001", head = "00:00:0002", l_wrist = "00:00:0003", r_wrist = "00:00:0004", l_foot = "00:00:0005", r_foot = "00:00:0006" }
"#;

/// A `/proc/self/status` entry in KiB (0 where the system has none).
fn status_kib(key: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[derive(Default, Debug)]
struct Sent {
    valid: u64,
    random: u64,
    truncated: u64,
    forged: u64,
}

fn main() {
    let rate: u64 = env_or("WIP_FLOOD_RATE", 100_000);
    let seconds: f64 = env_or("WIP_FLOOD_SECONDS", 5.0);
    let setup = CaptureSetup::parse(SETUP, "flood.toml", &LayoutRegistry::default())
        .expect("the bench's setup");
    let mut router = Router::new(&setup);
    let port = UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free port")
        .port();
    let source =
        open_source(&format!("cdp://127.0.0.1:{port}"), DEFAULT_CAPACITY).expect("the CDP source");
    let rss_before = status_kib("VmRSS:");

    let sender = std::thread::spawn(move || {
        let tx = UdpSocket::bind("127.0.0.1:0").expect("a sending socket");
        let mut rng = wip_mocap::sim::rng::Rng::new(7);
        let mut sent = Sent::default();
        let total = (rate as f64 * seconds) as u64;
        let start = Instant::now();
        for i in 0..total {
            // Paced in steps of a millisecond's share.
            if i % (rate / 1000).max(1) == 0 {
                let due = Duration::from_secs_f64(i as f64 / rate as f64);
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            let packet = if i % 100 == 0 {
                let mut p = build::header(sent.valid as u32, 1);
                // The range in mm encodes the packet's number, so each one is recognised on arrival.
                build::distance_v2(&mut p, 1, 0x101, 1000 + sent.valid as u32, 0);
                sent.valid += 1;
                p
            } else {
                match i % 3 {
                    0 => {
                        sent.random += 1;
                        let len = 1 + (rng.next_u64() % 200) as usize;
                        (0..len).map(|_| rng.next_u64() as u8).collect()
                    }
                    1 => {
                        sent.truncated += 1;
                        let mut p = build::header(0, 2);
                        build::distance_v2(&mut p, 2, 0x101, 1500, 0);
                        let cut = 20 + (rng.next_u64() % 20) as usize;
                        p.truncate(cut);
                        p
                    }
                    _ => {
                        sent.forged += 1;
                        let serial = 0x1000 + (rng.next_u64() % 1_000_000_000) as u32;
                        let mut p = build::header(rng.next_u64() as u32, serial);
                        build::distance_v2(&mut p, serial, serial + 1, u32::MAX, 0);
                        p
                    }
                }
            };
            let _ = tx.send_to(&packet, ("127.0.0.1", port));
        }
        (sent, start.elapsed())
    });

    let start = Instant::now();
    let (mut valid_received, mut routed, mut other_samples) = (0u64, 0u64, 0u64);
    // The number of the last valid packet received: losses after it leave no gap to count.
    let mut last_valid: Option<u64> = None;
    let mut quiet_since: Option<Instant> = None;
    loop {
        match source.rx.recv_timeout(Duration::from_millis(20)) {
            Ok(SourceMessage::Sample(s)) => {
                quiet_since = None;
                if s.a == "00:00:0001" && s.b == "00:00:0101" {
                    valid_received += 1;
                    last_valid = Some((s.distance_m * 1000.0).round() as u64 - 1000);
                } else {
                    other_samples += 1;
                }
                router.route(&s, |_, _| routed += 1);
            }
            Ok(SourceMessage::Status(_)) => {}
            Err(_) => {
                // Drained: stop half a second after the sender is done and nothing more arrives.
                if sender.is_finished() {
                    let since = *quiet_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > Duration::from_millis(500) {
                        break;
                    }
                }
            }
        }
    }
    let (sent, send_time) = sender.join().expect("the sender");
    let elapsed = start.elapsed().as_secs_f64();
    let c = source.counters.snapshot();
    let total_sent = sent.valid + sent.random + sent.truncated + sent.forged;
    let rss_after = status_kib("VmRSS:");
    let peak = status_kib("VmHWM:");
    println!(
        "sent         {total_sent} datagrams in {:.2} s ({:.0}/s): {} valid, {} random bytes, {} truncated, {} forged devices",
        send_time.as_secs_f64(),
        total_sent as f64 / send_time.as_secs_f64(),
        sent.valid,
        sent.random,
        sent.truncated,
        sent.forged
    );
    println!(
        "source       {} packets read ({:.0}/s), {} malformed, {} samples, {} dropped by overflow, {} lost in the kernel (sequence gaps)",
        c.packets,
        c.packets as f64 / elapsed,
        c.malformed,
        c.samples,
        c.dropped_overflow,
        c.lost_packets
    );
    println!(
        "router       {valid_received} valid samples received, {routed} routed to the subject, {other_samples} from unknown devices: {} ids named (at most {MAX_UNKNOWN_IDS}), {} sightings of further ids counted",
        router.unknown.len(),
        router.unknown_other
    );
    println!(
        "memory       VmRSS {:.1} MiB before, {:.1} MiB after (+{:.1}); peak VmHWM {:.1} MiB",
        rss_before as f64 / 1024.0,
        rss_after as f64 / 1024.0,
        rss_after.saturating_sub(rss_before) as f64 / 1024.0,
        peak as f64 / 1024.0
    );
    // Valid packets lost after the last one received leave no gap behind them: no receiver can count them.
    let tail = last_valid.map_or(sent.valid, |k| sent.valid - 1 - k);
    let accounted = valid_received + c.lost_packets + c.dropped_overflow + tail;
    println!(
        "accounting   {} valid sent = {valid_received} received + {} lost in the kernel + {} dropped by overflow + {tail} after the last one received: {}",
        sent.valid,
        c.lost_packets,
        c.dropped_overflow,
        if accounted == sent.valid {
            "every valid packet is received or counted"
        } else {
            "NOT CLOSED: valid packets went missing uncounted"
        }
    );
    if accounted != sent.valid {
        std::process::exit(1);
    }
}
