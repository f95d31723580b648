//! The device layer over real transports: UDP on loopback (unicast and multicast), pseudo-terminals for
//! serial, files for replays. Packets and frames are built byte by byte by the `build` helpers, which share
//! no code with the parsers.

use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};
use wip_mocap::assemble::FrameAssembler;
use wip_mocap::device::cdp::{self, CdpConfig, build};
use wip_mocap::device::recorder::{StopWhen, record};
use wip_mocap::device::replay::cdplog_line;
use wip_mocap::device::setup::{CaptureSetup, Router};
use wip_mocap::device::{DeviceSample, SourceHandle, SourceMessage, SourceStatus, open_source};
use wip_mocap::recording::read_recording;
use wip_mocap::skeleton::LayoutRegistry;

#[path = "../plugin/test_support.rs"]
mod test_support;
use test_support::{Need, current_test, skip};

const RIG: &str = r#"
[anchors]
anchor_o = { id = "00:00:0100", position = [0.0, 0.0, 0.0] }
anchor_x = { id = "00:00:0101", position = [3.0, 0.0, 0.0] }
anchor_z = { id = "00:00:0102", position = [0.0, 0.0, 3.0] }

[[subject]]
name = "performer"
sites = { pelvis = "00:00:0001", head = "00:00:0002", l_wrist = "00:00:0003", r_wrist = "00:00:0004", l_foot = "00:00:0005", r_foot = "00:00:0006" }
"#;

/// Collects messages until `until` holds or `timeout` passes.
/// Polls `done` every millisecond until it holds or `limit` passes; says which.
fn wait_until(limit: Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > limit {
            return false;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    true
}

fn collect(
    h: &SourceHandle,
    timeout: Duration,
    mut until: impl FnMut(&[SourceMessage]) -> bool,
) -> Vec<SourceMessage> {
    let start = Instant::now();
    let mut v = Vec::new();
    while start.elapsed() < timeout && !until(&v) {
        if let Ok(m) = h.rx.recv_timeout(Duration::from_millis(10)) {
            v.push(m);
        }
    }
    v
}

fn samples(v: &[SourceMessage]) -> Vec<DeviceSample> {
    v.iter()
        .filter_map(|m| {
            if let SourceMessage::Sample(s) = m {
                Some(s.clone())
            } else {
                None
            }
        })
        .collect()
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn cdp_over_udp_loopback_assembles_the_sent_distances_with_masks() {
    let port = free_udp_port();
    let h = open_source(&format!("cdp://127.0.0.1:{port}"), 1024).unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    // Pelvis–head 0.61 m (V2), pelvis–anchor_o 1.5 m (V1, responder = header serial), head–anchor_x 2.25 m (TWR).
    let mut p = build::header(1, 0x0100);
    build::distance_v2(&mut p, 0x0001, 0x0002, 610, 40_000);
    build::distance_v1(&mut p, 0x0001, 1500, -8500);
    build::twr_v1(&mut p, 0x0002, 0x0101, 2250);
    tx.send_to(&p, ("127.0.0.1", port)).unwrap();
    let got = samples(&collect(&h, Duration::from_secs(5), |v| {
        samples(v).len() >= 3
    }));
    assert_eq!(got.len(), 3);
    let rig = CaptureSetup::parse(RIG, "rig.toml", &LayoutRegistry::default()).unwrap();
    let mut router = Router::new(&rig);
    let mut asm = FrameAssembler::new(6, rig.anchors.clone(), 0.5);
    for s in &got {
        router.route(s, |_, rs| asm.push(&rs).unwrap());
    }
    let f = asm.frame_at(got[2].t);
    assert_eq!(f.get(0, 1), Some(0.61));
    assert_eq!(f.get(0, 6), Some(1.5));
    assert_eq!(f.get(1, 7), Some(2.25));
    assert_eq!(f.measured_pairs(), 3, "everything else is masked");
    assert!(
        asm.frame_at(got[2].t + 1.0).measured_pairs() == 0,
        "stale after the timeout"
    );
    let c = h.counters.snapshot();
    assert_eq!((c.packets, c.samples, c.malformed), (1, 3, 0));
}

#[test]
fn a_silent_source_is_reported_while_it_is_silent() {
    let port = free_udp_port();
    let mut h = open_source(&format!("cdp://127.0.0.1:{port}"), 1024).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut heard = Vec::new();
    let sum = record(
        &mut h,
        None,
        std::fs::File::create(dir.path().join("silent.csv")).unwrap(),
        &StopWhen {
            seconds: Some(3.5),
            ..Default::default()
        },
        &[],
        |e| heard.push(e.to_string()),
    )
    .unwrap();
    assert_eq!(sum.samples, 0);
    assert!(
        heard
            .iter()
            .any(|e| e.starts_with("no sample for 3 s (0 so far)")),
        "{heard:?}"
    );
    assert_eq!(
        heard.iter().filter(|e| e.starts_with("no sample")).count(),
        1,
        "once per silence: {heard:?}"
    );
}

#[test]
fn cdp_reads_only_the_allowed_senders_and_counts_lost_packets() {
    let port = free_udp_port();
    let h = open_source(&format!("cdp://127.0.0.1:{port}?from=127.0.0.2"), 1024).unwrap();
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let anchor = UdpSocket::bind("127.0.0.2:0").unwrap();
    let packet = |seq: u32| {
        let mut p = build::header(seq, 0x0100);
        build::distance_v2(&mut p, 0x0001, 0x0002, 610, 40_000);
        p
    };
    for seq in 1..=3 {
        stranger.send_to(&packet(seq), ("127.0.0.1", port)).unwrap();
    }
    // The anchor's packets 3 and 4 never arrive; 2 arrives twice and late.
    for seq in [1, 2, 5, 2] {
        anchor.send_to(&packet(seq), ("127.0.0.1", port)).unwrap();
    }
    let got = samples(&collect(&h, Duration::from_secs(5), |v| {
        samples(v).len() >= 4
    }));
    assert_eq!(
        got.len(),
        4,
        "the allowed sender's four packets, nothing of the other's"
    );
    let c = h.counters.snapshot();
    assert_eq!((c.foreign_packets, c.lost_packets, c.packets), (3, 2, 4));
}

#[test]
fn cdp_over_multicast_loopback_when_the_kernel_allows_it() {
    let port = free_udp_port();
    let group: Ipv4Addr = "239.255.76.67".parse().unwrap();
    let cfg = CdpConfig {
        addr: SocketAddrV4::new(group, port),
        iface: Ipv4Addr::LOCALHOST,
        allow_from: Vec::new(),
    };
    let sock = match cdp::bind(&cfg) {
        Ok(s) => s,
        Err(e) => {
            skip(
                Need::Multicast,
                &current_test(),
                &format!("cannot join {group} on loopback here ({e})"),
            );
            return;
        }
    };
    let h = cdp::spawn("multicast", sock, Vec::new(), 1024);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tx.set_multicast_loop_v4(true).unwrap();
    // std has no IP_MULTICAST_IF: send the group's packets out of the loopback interface through libc.
    {
        use std::os::fd::AsRawFd;
        let addr = libc::in_addr {
            s_addr: u32::from(Ipv4Addr::LOCALHOST).to_be(),
        };
        // SAFETY: a valid socket fd and a correctly sized in_addr.
        let rc = unsafe {
            libc::setsockopt(
                tx.as_raw_fd(),
                libc::IPPROTO_IP,
                libc::IP_MULTICAST_IF,
                &addr as *const _ as *const libc::c_void,
                std::mem::size_of::<libc::in_addr>() as u32,
            )
        };
        if rc != 0 {
            skip(
                Need::Multicast,
                &current_test(),
                &format!(
                    "cannot send multicast out of loopback ({})",
                    std::io::Error::last_os_error()
                ),
            );
            return;
        }
    }
    let mut p = build::header(1, 0x0100);
    build::distance_v2(&mut p, 1, 2, 1234, 0);
    let mut got = Vec::new();
    for _ in 0..20 {
        let _ = tx.send_to(&p, (group, port));
        got = samples(&collect(&h, Duration::from_millis(100), |v| {
            !samples(v).is_empty()
        }));
        if !got.is_empty() {
            break;
        }
    }
    if got.is_empty() {
        skip(
            Need::Multicast,
            &current_test(),
            "multicast is not delivered on loopback in this environment",
        );
        return;
    }
    assert_eq!(got[0].distance_m, 1.234);
    assert_eq!(
        (got[0].a.as_str(), got[0].b.as_str()),
        ("00:00:0001", "00:00:0002")
    );
    // Bound to the group, the source never reads a datagram sent to the port by unicast.
    let mut unicast = build::header(2, 0x0100);
    build::distance_v2(&mut unicast, 1, 2, 4321, 0);
    for _ in 0..5 {
        let _ = tx.send_to(&unicast, (Ipv4Addr::LOCALHOST, port));
    }
    let after = samples(&collect(&h, Duration::from_millis(300), |_| false));
    assert!(
        after.iter().all(|s| s.distance_m != 4.321),
        "a unicast datagram reached the multicast source"
    );
}

#[test]
fn garbage_packets_are_counted_exactly_and_never_stop_the_source() {
    let port = free_udp_port();
    let h = open_source(&format!("cdp://127.0.0.1:{port}"), 100_000).unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut rng = wip_mocap::sim::rng::Rng::new(3);
    let mut valid = build::header(0, 0x0100);
    build::distance_v2(&mut valid, 1, 2, 1000, 0);
    build::raw_item(&mut valid, 0x7777, &[1, 2]);
    let mut truncated = valid.clone();
    truncated.truncate(valid.len() - 1); // the last item's declared size now runs past the end
    let mut wrong_size = build::header(0, 1);
    build::raw_item(&mut wrong_size, cdp::DISTANCE_V2, &[0; 8]);
    let garbage_kinds = 4;
    // One packet at a time, each sent again until the source has read it: the counts below are then exact
    // whatever the kernel's buffer and the machine's load (loopback UDP may drop under pressure, and a
    // resend of a dropped datagram is the same packet).
    for k in 0..400u64 {
        let pkt: Vec<u8> = match k % (garbage_kinds + 1) {
            0 => valid.clone(),
            1 => (0..(rng.uniform() * 100.0) as usize)
                .map(|_| rng.next_u64() as u8)
                .collect(),
            2 => truncated.clone(),
            3 => wrong_size.clone(),
            _ => b"LC02 definitely not cdp".to_vec(),
        };
        let mut tries = 0;
        while h.counters.snapshot().packets <= k {
            assert!(
                tries < 1000,
                "packet {k} never reached the source in 1000 sends"
            );
            tx.send_to(&pkt, ("127.0.0.1", port)).unwrap();
            tries += 1;
            wait_until(Duration::from_millis(50), || {
                h.counters.snapshot().packets > k
            });
        }
    }
    let c = h.counters.snapshot();
    assert_eq!(c.packets, 400, "every packet was read once");
    assert_eq!(
        c.malformed, 320,
        "four malformed kinds of every five packets"
    );
    assert_eq!(c.unknown_items, 80);
    assert_eq!(
        c.samples, 160,
        "valid packets, and the range before the cut in truncated ones"
    );
    assert!(h.is_running());
}

#[test]
fn a_flood_of_200k_packets_keeps_memory_bounded_and_counters_consistent() {
    let port = free_udp_port();
    let capacity = 4096;
    let h = open_source(&format!("cdp://127.0.0.1:{port}"), capacity).unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut p = build::header(0, 0x0100);
    build::distance_v2(&mut p, 1, 2, 1000, 0);
    // Nobody reads the channel during the flood: the source must drop the oldest, not grow. The flood is
    // as fast as this machine sends (how fast is for `cargo bench`, not a test); 200,000 packets are 49×
    // the channel's capacity, so the bound is exercised however many the kernel drops.
    let sent = 200_000u64;
    for _ in 0..sent {
        let _ = tx.send_to(&p, ("127.0.0.1", port));
    }
    // The source has read all that reached it once its count stops moving.
    let mut last = u64::MAX;
    while h.counters.snapshot().packets != last {
        last = h.counters.snapshot().packets;
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        h.rx.len() <= capacity,
        "channel holds at most its capacity: {}",
        h.rx.len()
    );
    let kept = h.rx.try_iter().count() as u64;
    let c = h.counters.snapshot();
    eprintln!(
        "flood: sent {sent}, source read {} packets, kept {kept}, dropped {}",
        c.packets, c.dropped_overflow
    );
    // Every message (the decoded samples plus the one `Connected` status) was either kept or counted as dropped.
    assert_eq!(c.samples + 1, kept + c.dropped_overflow);
    assert!(c.packets <= sent);
    // Loopback keeps most of a flood even on a loaded machine; what matters is that far more arrived than
    // the channel holds, or the bound above would be untested.
    assert!(
        c.packets > 4 * capacity as u64,
        "only {} packets arrived",
        c.packets
    );
    assert!(h.is_running(), "the source survives the flood");
}

#[test]
fn record_then_replay_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let motion = dir.path().join("walk.bvh");
    wip_mocap::motion::demo::demo_bvh(3.0)
        .write(&motion)
        .unwrap();
    let uri = format!(
        "sim://{}?noise=realistic&seed=4&speed=max",
        motion.display()
    );
    let layouts = LayoutRegistry::default();
    let rig = wip_mocap::device::SourceSpec::parse(&uri)
        .unwrap()
        .implied_setup(&layouts)
        .unwrap();
    let a = dir.path().join("a.csv");
    let mut src = open_source(&uri, 1 << 20).unwrap();
    let sa = record(
        &mut src,
        Some(&rig),
        std::fs::File::create(&a).unwrap(),
        &StopWhen::default(),
        &[],
        |_| {},
    )
    .unwrap();
    assert_eq!(sa.stopped_by, "source finished");
    assert_eq!(sa.unmapped, 0);
    let rec_a = read_recording(
        std::io::BufReader::new(std::fs::File::open(&a).unwrap()),
        "a.csv",
    )
    .unwrap();
    assert_eq!(rec_a.samples.len() as u64, sa.samples);
    assert!(sa.samples > 2000, "{}", sa.samples);
    // Replaying the recording (as fast as possible keeps the time stamps) and recording it again.
    let b = dir.path().join("b.csv");
    let mut replay = open_source(&format!("replay://{}?speed=max", a.display()), 1 << 20).unwrap();
    let sb = record(
        &mut replay,
        Some(&rig),
        std::fs::File::create(&b).unwrap(),
        &StopWhen::default(),
        &[],
        |_| {},
    )
    .unwrap();
    let rec_b = read_recording(
        std::io::BufReader::new(std::fs::File::open(&b).unwrap()),
        "b.csv",
    )
    .unwrap();
    assert_eq!(sb.samples, sa.samples);
    assert_eq!(rec_a.samples, rec_b.samples);
    assert_eq!(rec_a.nodes, rec_b.nodes);
    // A sample limit is exact.
    let c = dir.path().join("c.csv");
    let mut replay = open_source(&format!("replay://{}?speed=max", a.display()), 1 << 20).unwrap();
    let sc = record(
        &mut replay,
        None,
        std::fs::File::create(&c).unwrap(),
        &StopWhen {
            samples: Some(100),
            ..Default::default()
        },
        &[],
        |_| {},
    )
    .unwrap();
    assert_eq!(sc.samples, 100);
    let rec_c = read_recording(
        std::io::BufReader::new(std::fs::File::open(&c).unwrap()),
        "c.csv",
    )
    .unwrap();
    assert_eq!(rec_c.samples.len(), 100);
    assert_eq!(rec_c.sites, 0, "without a rig the raw ids are recorded");
}

#[test]
fn a_cdp_packet_log_replays_with_bad_lines_counted() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("x.cdplog");
    let mut text = String::from("# captured on loopback\n");
    for k in 0..10 {
        let mut p = build::header(k, 0x0100);
        build::distance_v2(&mut p, 1, 2, 1000 + k, 0);
        text.push_str(&cdplog_line(0.1 * k as f64, &p));
        text.push('\n');
    }
    text.push_str("0.5 zz\nnot a line\n");
    std::fs::write(&log, text).unwrap();
    let h = open_source(&format!("replay://{}?speed=max", log.display()), 1024).unwrap();
    let msgs = collect(&h, Duration::from_secs(5), |v| {
        v.last() == Some(&SourceMessage::Status(SourceStatus::Finished))
    });
    let got = samples(&msgs);
    assert_eq!(got.len(), 10);
    assert_eq!(got[9].distance_m, 1.009);
    assert!((got[9].t - 0.9).abs() < 1e-9);
    assert_eq!(h.counters.snapshot().malformed, 2);
}

#[test]
fn the_simulator_source_paces_in_real_time() {
    let dir = tempfile::tempdir().unwrap();
    let motion = dir.path().join("walk.bvh");
    wip_mocap::motion::demo::demo_bvh(2.0)
        .write(&motion)
        .unwrap();
    let h = open_source(&format!("sim://{}?noise=clean", motion.display()), 1 << 16).unwrap();
    let start = Instant::now();
    let msgs = collect(&h, Duration::from_secs(10), |v| {
        v.last() == Some(&SourceMessage::Status(SourceStatus::Finished))
    });
    let elapsed = start.elapsed().as_secs_f64();
    let got = samples(&msgs);
    assert_eq!(got.len(), 60 * 33 - 33 + 33);
    let span = got.last().unwrap().t - got[0].t;
    assert!(
        (span - 59.0 / 30.0).abs() < 1e-6,
        "time stamps keep the clip's spacing: {span}"
    );
    assert!(elapsed > 1.8, "paced, not instant: {elapsed}");
}

#[cfg(feature = "serial")]
mod serial {
    use super::*;
    use std::io::Write;
    use std::os::fd::FromRawFd;
    use wip_mocap::device::nlink::build as nl;

    /// A pseudo-terminal pair: the master as a file, the slave's path.
    fn pty() -> (std::fs::File, String) {
        let (mut master, mut slave) = (0, 0);
        let mut name = [0 as libc::c_char; 128];
        // SAFETY: openpty writes two fds and a NUL-terminated name into the buffers we own.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                name.as_mut_ptr(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        assert_eq!(rc, 0, "openpty failed");
        // SAFETY: the name buffer was NUL-terminated by openpty.
        let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
            .to_string_lossy()
            .to_string();
        // Raw mode on the slave so binary frames pass unchanged before the source configures it.
        unsafe {
            let mut t: libc::termios = std::mem::zeroed();
            libc::tcgetattr(slave, &mut t);
            libc::cfmakeraw(&mut t);
            libc::tcsetattr(slave, libc::TCSANOW, &t);
            libc::close(slave);
        }
        // SAFETY: the master fd is ours and open.
        (unsafe { std::fs::File::from_raw_fd(master) }, path)
    }

    fn wait_status(
        h: &SourceHandle,
        want: fn(&SourceStatus) -> bool,
        timeout: Duration,
    ) -> Vec<SourceMessage> {
        collect(h, timeout, |v| {
            v.iter()
                .any(|m| matches!(m, SourceMessage::Status(s) if want(s)))
        })
    }

    #[test]
    fn nlink_frames_through_a_pty_at_full_rate() {
        let (mut master, path) = pty();
        let h = open_source(&format!("nlink://{path}"), 1 << 20).unwrap();
        wait_status(
            &h,
            |s| matches!(s, SourceStatus::Connected),
            Duration::from_secs(5),
        );
        std::thread::sleep(Duration::from_millis(100));
        let frames = 5000;
        let nodes: Vec<(u8, u8, i32, u8, u8)> =
            (0..4).map(|k| (1, k, 1000 + k as i32, 180, 160)).collect();
        let mut bytes = Vec::new();
        for k in 0..frames {
            bytes.extend(nl::node_frame3(2, (k % 6) as u8, k, &nodes));
            if k % 100 == 0 {
                bytes.extend([0xAA, 0x55, 0x01]); // garbage between frames
            }
        }
        let writer = std::thread::spawn(move || {
            master.write_all(&bytes).unwrap();
            master
        });
        // A bound on waiting, not a speed target: what is checked is that nothing is lost. Ptys differ in
        // throughput by kernel: on a 6.18 kernel these 5,000 frames took 24 s to arrive (20 s had been ample).
        let got = collect(&h, Duration::from_secs(90), |v| {
            samples(v).len() >= frames as usize * 4
        });
        let _master = writer.join().unwrap();
        let got = samples(&got);
        assert_eq!(got.len(), frames as usize * 4);
        assert_eq!(
            (got[0].a.as_str(), got[0].b.as_str(), got[0].distance_m),
            ("T0", "A0", 1.0)
        );
        let c = h.counters.snapshot();
        assert_eq!(c.packets, frames as u64);
        assert_eq!(c.malformed, 50);
    }

    #[test]
    fn text_lines_through_a_pty_with_corrupted_lines_counted() {
        let (mut master, path) = pty();
        let h = open_source(&format!("serial://{path}?baud=115200&self=B0"), 1 << 20).unwrap();
        wait_status(
            &h,
            |s| matches!(s, SourceStatus::Connected),
            Duration::from_secs(5),
        );
        std::thread::sleep(Duration::from_millis(100));
        let mut text = String::new();
        for k in 0..3000 {
            if k % 2 == 0 {
                text.push_str(&format!("T{},A0,{:.3},0.9\n", k % 5, 1.0 + k as f64 * 1e-3));
            } else {
                text.push_str(&format!(
                    "from: {:X}\t Range: {:.2} m\t RX power: -80.45 dBm\r\n",
                    0x1700 + k % 4,
                    2.0
                ));
            }
            if k % 100 == 0 {
                text.push_str("T1,A0,1.0T2,A1\n");
            }
        }
        let writer = std::thread::spawn(move || {
            master.write_all(text.as_bytes()).unwrap();
            master
        });
        // The limit only ends a hung test: 3000 lines take well under a second, a loaded machine far longer.
        let got = collect(&h, Duration::from_secs(120), |v| samples(v).len() >= 3000);
        let _master = writer.join().unwrap();
        let got = samples(&got);
        assert_eq!(got.len(), 3000);
        assert_eq!(got[1].a, "B0");
        let c = h.counters.snapshot();
        assert_eq!(c.malformed, 30);
    }

    #[test]
    fn unplugging_and_replugging_reconnects_and_reports_it() {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("ttyUWB");
        let (mut master, path) = pty();
        std::os::unix::fs::symlink(&path, &link).unwrap();
        let h = open_source(&format!("nlink://{}", link.display()), 1 << 16).unwrap();
        wait_status(
            &h,
            |s| matches!(s, SourceStatus::Connected),
            Duration::from_secs(5),
        );
        std::thread::sleep(Duration::from_millis(100));
        master
            .write_all(&nl::node_frame3(2, 1, 0, &[(1, 0, 1500, 180, 160)]))
            .unwrap();
        assert_eq!(
            samples(&collect(&h, Duration::from_secs(5), |v| !samples(v).is_empty())).len(),
            1
        );
        drop(master); // unplug
        let down = wait_status(
            &h,
            |s| matches!(s, SourceStatus::Disconnected(_)),
            Duration::from_secs(5),
        );
        assert!(
            down.iter()
                .any(|m| matches!(m, SourceMessage::Status(SourceStatus::Disconnected(_)))),
            "{down:?}"
        );
        let (mut master, path) = pty(); // plug back in, under the same stable path
        std::fs::remove_file(&link).unwrap();
        std::os::unix::fs::symlink(&path, &link).unwrap();
        wait_status(
            &h,
            |s| matches!(s, SourceStatus::Connected),
            Duration::from_secs(5),
        );
        std::thread::sleep(Duration::from_millis(100));
        master
            .write_all(&nl::node_frame3(2, 1, 5, &[(1, 0, 2500, 180, 160)]))
            .unwrap();
        let got = samples(&collect(&h, Duration::from_secs(5), |v| {
            !samples(v).is_empty()
        }));
        assert_eq!(got[0].distance_m, 2.5);
        assert_eq!(h.counters.snapshot().reconnects, 1);
    }
}

#[test]
fn a_replay_pauses_seeks_changes_speed_and_loops() {
    use wip_mocap::recording::RecordingWriter;
    use wip_mocap::sim::RangeSample;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.csv");
    // 4 s of one pair at 50 Hz, distance = recorded time (so each sample says where it was).
    let mut w = RecordingWriter::new(
        std::fs::File::create(&path).unwrap(),
        vec!["a".into(), "b".into()],
        0,
        None,
        &[],
    )
    .unwrap();
    for k in 0..200 {
        let t = k as f64 * 0.02;
        w.write(&RangeSample {
            t,
            node_a: 0,
            node_b: 1,
            distance_m: 1.0 + t,
            quality: 1.0,
        })
        .unwrap();
    }
    w.finish().unwrap();
    let src = open_source(&format!("replay://{}?speed=1", path.display()), 10_000).unwrap();
    let ctrl = src
        .replay
        .clone()
        .expect("a recording's replay has controls");
    assert!((ctrl.duration_s() - 3.98).abs() < 1e-9);
    let next = |limit_ms: u64| -> Option<f64> {
        let end = Instant::now() + Duration::from_millis(limit_ms);
        while Instant::now() < end {
            if let Ok(SourceMessage::Sample(s)) = src.rx.recv_timeout(Duration::from_millis(10)) {
                return Some(s.distance_m - 1.0);
            }
        }
        None
    };
    assert!(next(1000).is_some());
    // Paused: nothing arrives.
    ctrl.set_paused(true);
    std::thread::sleep(Duration::from_millis(50));
    while src.rx.try_recv().is_ok() {}
    assert_eq!(next(300), None, "a paused replay sent a sample");
    // Seek to 3 s and resume: the next sample is the one recorded at 3 s. (Looping from here on, so the end
    // below starts the take over instead of finishing it.)
    ctrl.set_looping(true);
    ctrl.seek(3.0);
    ctrl.set_paused(false);
    let t = next(1000).unwrap();
    assert!((t - 3.0).abs() < 1e-6, "resumed at {t}");
    // Faster: the last second passes in about a quarter of it.
    assert_eq!(ctrl.speed(), None, "the URI's pace until one is set");
    ctrl.set_speed(4.0);
    ctrl.set_speed(-1.0); // ignored
    assert_eq!(ctrl.speed(), Some(4.0));
    let started = Instant::now();
    let mut last = t;
    while let Some(t) = next(1000) {
        last = t;
        if t > 3.9 {
            break;
        }
    }
    assert!(last > 3.9);
    assert!(
        started.elapsed() < Duration::from_millis(700),
        "{:?}",
        started.elapsed()
    );
    // Looping: after the end it starts over instead of finishing.
    assert!(ctrl.is_looping());
    let mut wrapped = false;
    for _ in 0..400 {
        match next(1000) {
            Some(t) if t < 0.5 => {
                wrapped = true;
                break;
            }
            Some(_) => {}
            None => break,
        }
    }
    assert!(wrapped, "the replay did not start over");
}
