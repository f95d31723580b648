//! Ciholas Data Protocol (CDP) over UDP: the packet parser and the UDP source.
//!
//! A packet is a 20-byte header (`u32` mark `0x3230434C` = bytes `"LC02"`, `u32` sequence, `"CDP0002\0"`,
//! `u32` serial of the reporting device) followed by items (`u16` type, `u16` payload size, payload), all
//! little-endian. Range items: `0x0127` DistanceV2, `0x0101` DistanceV1 (legacy; the responder is the header's
//! serial), `0x0112` TWRV1 (deprecated). Unknown items are skipped; items longer than their known layout
//! (newer firmware appends fields) are read by their declared size; an item running past the end of the
//! packet ends parsing and marks the packet malformed.
//!
//! DistanceV2's `u16` quality has no published scale; it is reported as `quality / 65535`.

use super::{DeviceSample, Outbox, SourceHandle, SourceStatus, clock};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};
use std::sync::atomic::Ordering;
use std::time::Duration;

/// The packet mark, bytes `"LC02"` read as a little-endian `u32`.
pub const MARK: u32 = 0x3230_434C;
/// The protocol string at offset 8.
pub const PROTOCOL: &[u8; 8] = b"CDP0002\0";
/// Item type of DistanceV2.
pub const DISTANCE_V2: u16 = 0x0127;
/// Item type of DistanceV1.
pub const DISTANCE_V1: u16 = 0x0101;
/// Item type of TWRV1.
pub const TWR_V1: u16 = 0x0112;

/// A serial number as Ciholas prints it (`%02X:%02X:%04X`).
pub fn serial_string(s: u32) -> String {
    format!(
        "{:02X}:{:02X}:{:04X}",
        s >> 24,
        (s >> 16) & 0xFF,
        s & 0xFFFF
    )
}

/// One range decoded from a packet.
#[derive(Clone, Debug, PartialEq)]
pub struct CdpRange {
    /// First device serial.
    pub a: u32,
    /// Second device serial.
    pub b: u32,
    /// Distance, metres.
    pub distance_m: f64,
    /// Quality in [0, 1].
    pub quality: f32,
    /// First-path power, dBm (DistanceV1 only).
    pub rssi_dbm: Option<f32>,
}

/// A decoded packet.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct CdpPacket {
    /// Header sequence number.
    pub sequence: u32,
    /// Serial of the reporting device.
    pub serial: u32,
    /// The range items, in packet order.
    pub ranges: Vec<CdpRange>,
    /// Items of unknown type that were skipped.
    pub unknown_items: usize,
    /// Range items that were too short for their type or held a negative distance.
    pub bad_items: usize,
    /// True when an item ran past the end of the packet (parsing stopped there).
    pub truncated: bool,
}

/// Why a packet was not CDP at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdpError {
    /// Fewer than 20 bytes.
    #[error("packet of {0} bytes is shorter than the 20-byte CDP header")]
    Short(usize),
    /// Wrong mark or protocol string.
    #[error("not a CDP packet: mark {mark:#010x} / protocol {protocol:?}")]
    NotCdp {
        /// The mark found.
        mark: u32,
        /// The protocol bytes found.
        protocol: [u8; 8],
    },
}

fn u16le(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}
fn u32le(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}
fn u64le(b: &[u8], o: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    u64::from_le_bytes(a)
}

/// Parses one UDP payload.
pub fn parse_packet(b: &[u8]) -> Result<CdpPacket, CdpError> {
    if b.len() < 20 {
        return Err(CdpError::Short(b.len()));
    }
    let mark = u32le(b, 0);
    let mut protocol = [0u8; 8];
    protocol.copy_from_slice(&b[8..16]);
    if mark != MARK || &protocol != PROTOCOL {
        return Err(CdpError::NotCdp { mark, protocol });
    }
    let mut p = CdpPacket {
        sequence: u32le(b, 4),
        serial: u32le(b, 16),
        ..Default::default()
    };
    let mut o = 20;
    while b.len() - o >= 4 {
        let (ty, size) = (u16le(b, o), u16le(b, o + 2) as usize);
        let start = o + 4;
        if start + size > b.len() {
            p.truncated = true;
            break;
        }
        let d = &b[start..start + size];
        match ty {
            DISTANCE_V2 if size >= 24 => {
                let q = u16le(d, 22);
                p.ranges.push(CdpRange {
                    a: u32le(d, 0),
                    b: u32le(d, 4),
                    distance_m: u32le(d, 18) as f64 / 1000.0,
                    quality: q as f32 / u16::MAX as f32,
                    rssi_dbm: None,
                });
            }
            DISTANCE_V1 if size >= 18 => {
                let mm = u32le(d, 4) as i32;
                if mm < 0 {
                    p.bad_items += 1;
                } else {
                    let fp = u16le(d, 8) as i16;
                    p.ranges.push(CdpRange {
                        a: u32le(d, 0),
                        b: p.serial,
                        distance_m: mm as f64 / 1000.0,
                        quality: 1.0,
                        rssi_dbm: Some(fp as f32 / 100.0),
                    });
                }
            }
            TWR_V1 if size >= 26 => {
                p.ranges.push(CdpRange {
                    a: u32le(d, 0),
                    b: u32le(d, 4),
                    distance_m: u64le(d, 18) as f64 / 1000.0,
                    quality: 1.0,
                    rssi_dbm: None,
                });
            }
            DISTANCE_V2 | DISTANCE_V1 | TWR_V1 => p.bad_items += 1,
            _ => p.unknown_items += 1,
        }
        o = start + size;
    }
    Ok(p)
}

/// Decodes a packet into samples on `out`, updating its counters. Returns false when the consumer is gone.
pub fn deliver(out: &Outbox, payload: &[u8], t: f64, sequences: &mut SequenceGaps) -> bool {
    let c = out.counters();
    c.packets.fetch_add(1, Ordering::Relaxed);
    match parse_packet(payload) {
        Ok(p) => {
            c.lost_packets
                .fetch_add(sequences.observe(p.serial, p.sequence), Ordering::Relaxed);
            if p.truncated || p.bad_items > 0 {
                c.malformed.fetch_add(1, Ordering::Relaxed);
            }
            c.unknown_items
                .fetch_add(p.unknown_items as u64, Ordering::Relaxed);
            for r in p.ranges {
                let s = DeviceSample {
                    t,
                    a: serial_string(r.a),
                    b: serial_string(r.b),
                    distance_m: r.distance_m,
                    quality: r.quality,
                    rssi_dbm: r.rssi_dbm,
                };
                if !out.sample(s) {
                    return false;
                }
            }
            true
        }
        Err(_) => {
            c.malformed.fetch_add(1, Ordering::Relaxed);
            !out.stopping()
        }
    }
}

/// Packets lost between each device and us, from the gaps in its header sequence numbers.
#[derive(Clone, Debug, Default)]
pub struct SequenceGaps {
    last: std::collections::HashMap<u32, u32>,
}

impl SequenceGaps {
    /// How many devices' sequences are followed; packets of further serials are not (forged serials must
    /// not grow memory).
    pub const MAX_DEVICES: usize = 1024;
    /// A jump forward by more than this is a restart of the device, not a loss.
    pub const MAX_GAP: u32 = 1 << 16;

    /// Notes packet `sequence` of device `serial`; returns how many of its packets went missing just
    /// before it (0 for the first, a repeat, one that arrives late, or a restart).
    pub fn observe(&mut self, serial: u32, sequence: u32) -> u64 {
        let room = self.last.len() < Self::MAX_DEVICES;
        match self.last.get_mut(&serial) {
            Some(last) => {
                let step = sequence.wrapping_sub(*last);
                if step == 0 || step > u32::MAX / 2 {
                    return 0; // a repeat, or late (reordered)
                }
                *last = sequence;
                if step <= Self::MAX_GAP {
                    u64::from(step - 1)
                } else {
                    0
                }
            }
            None => {
                if room {
                    self.last.insert(serial, sequence);
                }
                0
            }
        }
    }
}

/// Where a CDP source listens.
#[derive(Clone, Debug, PartialEq)]
pub struct CdpConfig {
    /// Group (multicast) or local address (unicast) and port.
    pub addr: SocketAddrV4,
    /// Interface address to join a multicast group on.
    pub iface: Ipv4Addr,
    /// Senders whose packets are read (`from=IP,IP`); empty: any sender. Packets from others are counted
    /// in [`super::SourceCounters::foreign_packets`] and dropped unread.
    pub allow_from: Vec<Ipv4Addr>,
}

/// Opens the UDP socket (binding, and joining the group for a multicast address).
///
/// A multicast socket is bound to the group address itself where the system allows it (Unix), so that
/// it reads only datagrams sent to that group, not every datagram to the port (unicast, or another
/// group some other program joined); elsewhere it binds the port on every address and relies on the
/// group membership and the sender allow-list.
pub fn bind(cfg: &CdpConfig) -> std::io::Result<UdpSocket> {
    let sock = if cfg.addr.ip().is_multicast() {
        let local = if cfg!(unix) {
            cfg.addr
        } else {
            SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, cfg.addr.port())
        };
        let s = UdpSocket::bind(local)?;
        s.join_multicast_v4(cfg.addr.ip(), &cfg.iface)?;
        s
    } else {
        UdpSocket::bind(cfg.addr)?
    };
    sock.set_read_timeout(Some(Duration::from_millis(50)))?;
    Ok(sock)
}

/// Starts a CDP source on an already bound socket (see [`bind`]), reading packets from the senders in
/// `allow_from` (any sender when it is empty).
pub fn spawn(
    name: &str,
    sock: UdpSocket,
    allow_from: Vec<Ipv4Addr>,
    capacity: usize,
) -> SourceHandle {
    SourceHandle::spawn(name, capacity, move |out| {
        out.status(SourceStatus::Connected);
        let mut buf = vec![0u8; 65_536];
        let mut sequences = SequenceGaps::default();
        while !out.stopping() {
            match sock.recv_from(&mut buf) {
                Ok((n, from)) => {
                    let allowed = allow_from.is_empty()
                        || matches!(from.ip(), std::net::IpAddr::V4(ip) if allow_from.contains(&ip));
                    if !allowed {
                        out.counters()
                            .foreign_packets
                            .fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    if !deliver(&out, &buf[..n], clock(), &mut sequences) {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => {
                    if !out.status(SourceStatus::Error(format!("udp receive: {e}"))) {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
    })
}

/// Test and tooling helper: builds CDP packets byte by byte (independently of [`parse_packet`]).
pub mod build {
    /// A packet header for `serial` with `sequence`.
    pub fn header(sequence: u32, serial: u32) -> Vec<u8> {
        let mut v = b"LC02".to_vec();
        v.extend_from_slice(&sequence.to_le_bytes());
        v.extend_from_slice(b"CDP0002\0");
        v.extend_from_slice(&serial.to_le_bytes());
        v
    }

    /// Appends a DistanceV2 item.
    pub fn distance_v2(p: &mut Vec<u8>, a: u32, b: u32, mm: u32, quality: u16) {
        p.extend_from_slice(&0x0127u16.to_le_bytes());
        p.extend_from_slice(&24u16.to_le_bytes());
        p.extend_from_slice(&a.to_le_bytes());
        p.extend_from_slice(&b.to_le_bytes());
        p.extend_from_slice(&[0, 1]);
        p.extend_from_slice(&123_456_789u64.to_le_bytes());
        p.extend_from_slice(&mm.to_le_bytes());
        p.extend_from_slice(&quality.to_le_bytes());
    }

    /// Appends a DistanceV1 item (initiator `a`; the responder is the header's serial).
    pub fn distance_v1(p: &mut Vec<u8>, a: u32, mm: i32, fp_millibel: i16) {
        p.extend_from_slice(&0x0101u16.to_le_bytes());
        p.extend_from_slice(&18u16.to_le_bytes());
        p.extend_from_slice(&a.to_le_bytes());
        p.extend_from_slice(&mm.to_le_bytes());
        p.extend_from_slice(&fp_millibel.to_le_bytes());
        p.extend_from_slice(&(-8000i16).to_le_bytes());
        p.extend_from_slice(&7u16.to_le_bytes());
        p.extend_from_slice(&42u32.to_le_bytes());
    }

    /// Appends a TWRV1 item.
    pub fn twr_v1(p: &mut Vec<u8>, a: u32, b: u32, mm: u64) {
        p.extend_from_slice(&0x0112u16.to_le_bytes());
        p.extend_from_slice(&26u16.to_le_bytes());
        p.extend_from_slice(&a.to_le_bytes());
        p.extend_from_slice(&b.to_le_bytes());
        p.extend_from_slice(&[0, 0]);
        p.extend_from_slice(&1u64.to_le_bytes());
        p.extend_from_slice(&mm.to_le_bytes());
    }

    /// Appends an item of any type with a raw payload.
    pub fn raw_item(p: &mut Vec<u8>, ty: u16, payload: &[u8]) {
        p.extend_from_slice(&ty.to_le_bytes());
        p.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        p.extend_from_slice(payload);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bytes typed from the layout in `docs/protocols.md`, not from [`build`]: an oracle the builder cannot share
    /// a mistake with.
    #[test]
    fn a_packet_typed_byte_by_byte_from_the_layout_decodes() {
        #[rustfmt::skip]
        let packet: [u8; 48] = [
            0x4C, 0x43, 0x30, 0x32,                         // mark "LC02" (0x3230434C little-endian)
            0x2A, 0x00, 0x00, 0x00,                         // sequence 42
            b'C', b'D', b'P', b'0', b'0', b'0', b'2', 0x00, // protocol "CDP0002\0"
            0x78, 0x56, 0x34, 0x12,                         // reporting serial 0x12345678
            0x27, 0x01, 0x18, 0x00,                         // item type 0x0127 (DistanceV2), 24 bytes
            0x01, 0x00, 0x00, 0x00,                         // serial 1
            0xEF, 0xBE, 0x00, 0x00,                         // serial 0xBEEF
            0x00, 0x01,                                     // interfaces
            0, 0, 0, 0, 0, 0, 0, 0,                         // receive time stamp
            0xD2, 0x04, 0x00, 0x00,                         // 1234 mm
            0x00, 0x80,                                     // quality 0x8000 of 0xFFFF
        ];
        let d = parse_packet(&packet).unwrap();
        assert_eq!((d.sequence, d.serial), (42, 0x1234_5678));
        assert_eq!((d.unknown_items, d.bad_items, d.truncated), (0, 0, false));
        assert_eq!(d.ranges.len(), 1);
        let r = &d.ranges[0];
        assert_eq!(
            (r.a, r.b, r.distance_m, r.rssi_dbm),
            (1, 0xBEEF, 1.234, None)
        );
        assert!(
            (r.quality - 32768.0 / 65535.0).abs() < 1e-6,
            "{}",
            r.quality
        );
        // The builder, which the other tests use, writes the same bytes but for its fixed time stamp.
        let mut built = build::header(42, 0x1234_5678);
        build::distance_v2(&mut built, 1, 0xBEEF, 1234, 0x8000);
        built[34..42].fill(0);
        assert_eq!(built[..], packet[..]);
    }

    #[test]
    fn decodes_all_three_range_items_and_skips_unknown_ones() {
        let mut p = build::header(9, 0x4E21_0002);
        build::distance_v2(&mut p, 0x4E21_0001, 0x4E21_0003, 1234, 65535);
        build::raw_item(&mut p, 0x0200, &[1, 2, 3]);
        build::distance_v1(&mut p, 0x4E21_0005, 2500, -9050);
        build::twr_v1(&mut p, 7, 8, 777);
        let d = parse_packet(&p).unwrap();
        assert_eq!(
            (
                d.sequence,
                d.serial,
                d.unknown_items,
                d.bad_items,
                d.truncated
            ),
            (9, 0x4E21_0002, 1, 0, false)
        );
        assert_eq!(d.ranges.len(), 3);
        assert_eq!(
            d.ranges[0],
            CdpRange {
                a: 0x4E21_0001,
                b: 0x4E21_0003,
                distance_m: 1.234,
                quality: 1.0,
                rssi_dbm: None
            }
        );
        assert_eq!(
            (
                d.ranges[1].a,
                d.ranges[1].b,
                d.ranges[1].distance_m,
                d.ranges[1].rssi_dbm
            ),
            (0x4E21_0005, 0x4E21_0002, 2.5, Some(-90.5))
        );
        assert_eq!(d.ranges[2].distance_m, 0.777);
        assert_eq!(serial_string(0x4E21_0001), "4E:21:0001");
    }

    #[test]
    fn longer_items_from_newer_firmware_are_read_by_their_size() {
        let mut p = build::header(1, 1);
        let mut item = Vec::new();
        build::distance_v2(&mut item, 1, 2, 3000, 0);
        let mut payload = item[4..].to_vec();
        payload.extend_from_slice(&[0xAA; 6]);
        build::raw_item(&mut p, DISTANCE_V2, &payload);
        build::twr_v1(&mut p, 3, 4, 1000);
        let d = parse_packet(&p).unwrap();
        assert_eq!(d.ranges.len(), 2);
        assert_eq!(d.ranges[1].distance_m, 1.0);
    }

    #[test]
    fn malformed_packets_are_errors_or_flagged_never_panics() {
        assert_eq!(parse_packet(&[0; 5]), Err(CdpError::Short(5)));
        assert!(matches!(
            parse_packet(&[0; 40]),
            Err(CdpError::NotCdp { .. })
        ));
        let mut p = build::header(1, 1);
        build::distance_v2(&mut p, 1, 2, 3000, 0);
        let cut = &p[..p.len() - 3];
        let d = parse_packet(cut).unwrap();
        assert!(d.truncated && d.ranges.is_empty());
        let mut short = build::header(1, 1);
        build::raw_item(&mut short, DISTANCE_V2, &[0; 10]);
        build::distance_v1(&mut short, 1, -5, 0);
        let d = parse_packet(&short).unwrap();
        assert_eq!((d.bad_items, d.ranges.len()), (2, 0));
        // Random bytes after a valid header.
        let mut rng = crate::sim::rng::Rng::new(5);
        let sane = |d: &CdpPacket, len: usize| {
            // Every item takes at least its 4-byte type/size prefix.
            assert!(d.ranges.len() + d.unknown_items + d.bad_items <= (len - 20) / 4);
            for r in &d.ranges {
                assert!(r.distance_m.is_finite() && r.distance_m >= 0.0, "{r:?}");
                assert!((0.0..=1.0).contains(&r.quality), "{r:?}");
            }
        };
        for _ in 0..2000 {
            let mut p = build::header(1, 1);
            let n = (rng.uniform() * 200.0) as usize;
            p.extend((0..n).map(|_| rng.next_u64() as u8));
            // A valid header always parses, whatever follows it.
            let full = parse_packet(&p).expect("a valid header parses");
            assert_eq!(full.serial, 1);
            sane(&full, p.len());
            let cut = (rng.uniform() * p.len() as f64) as usize;
            match parse_packet(&p[..cut]) {
                Err(CdpError::Short(n)) => assert!(cut < 20 && n == cut),
                Err(e) => panic!("a cut of a valid header: {e}"),
                Ok(d) => {
                    assert!(cut >= 20);
                    sane(&d, cut);
                    // Items are read in order: a prefix's ranges are a prefix of the whole packet's.
                    assert!(d.ranges.len() <= full.ranges.len());
                    assert_eq!(d.ranges[..], full.ranges[..d.ranges.len()]);
                }
            }
        }
    }

    #[test]
    fn sequence_gaps_count_losses_not_repeats_late_packets_wraps_or_restarts() {
        let mut g = SequenceGaps::default();
        let seen: Vec<u64> = [(7, 1), (7, 2), (7, 5), (7, 5), (7, 4), (9, 100), (7, 6)]
            .iter()
            .map(|&(serial, seq)| g.observe(serial, seq))
            .collect();
        assert_eq!(seen, [0, 0, 2, 0, 0, 0, 0]);
        assert_eq!(
            (g.observe(1, u32::MAX), g.observe(1, 1)),
            (0, 1),
            "across the wrap"
        );
        assert_eq!(g.observe(1, 1_000_000), 0, "a device restart is no loss");
        for serial in 0..5_000 {
            g.observe(1_000 + serial, 0);
        }
        assert_eq!(g.last.len(), SequenceGaps::MAX_DEVICES);
    }
}
