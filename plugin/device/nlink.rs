//! Nooploop LinkTrack NLink frames: a streaming decoder for NodeFrame3 (`0x55 0x05`) and NodeFrame5
//! (`0x55 0x08`).
//!
//! A frame starts with `0x55`, a function mark and a `u16` LE total length, and ends with a checksum (the
//! sum of all preceding bytes mod 256). Distances are signed 24-bit millimetres; RSSI in dBm is the byte
//! divided by −2. The decoder takes bytes in any chunking, verifies every checksum, and resynchronises on
//! the next `0x55` after garbage, counting each bad stretch once.
//!
//! Device ids: LinkTrack numbers anchors, tags and consoles separately, so ids are written with the role:
//! `A3` (anchor 3), `T1` (tag 1), `C0` (console); other roles (distributed-mode nodes) are `N<id>`.

use super::DeviceSample;

/// One node entry of a row.
#[derive(Clone, Debug, PartialEq)]
pub struct NLinkNode {
    /// Role byte (1 anchor, 2 tag, 3 console, …).
    pub role: u8,
    /// Node id.
    pub id: u32,
    /// Distance to the reporting node, metres (may be negative in a corrupted frame; such entries are dropped).
    pub distance_m: f64,
    /// First-path RSSI, dBm.
    pub fp_rssi_dbm: f32,
    /// Received RSSI, dBm.
    pub rx_rssi_dbm: f32,
}

/// One decoded frame: the reporting node's row of the distance matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct NLinkRow {
    /// Role of the reporting node.
    pub role: u8,
    /// Id of the reporting node.
    pub id: u32,
    /// Local time, ms.
    pub local_time_ms: u32,
    /// System time, ms.
    pub system_time_ms: u32,
    /// Supply voltage, volts.
    pub voltage_v: f32,
    /// The other nodes it ranged.
    pub nodes: Vec<NLinkNode>,
}

/// A node id with its role, as the capture setup names it.
pub fn device_id(role: u8, id: u32) -> String {
    match role {
        1 => format!("A{id}"),
        2 => format!("T{id}"),
        3 => format!("C{id}"),
        _ => format!("N{id}"),
    }
}

impl NLinkRow {
    /// The row's ranges as samples (negative distances dropped) at time `t`.
    pub fn samples(&self, t: f64) -> impl Iterator<Item = DeviceSample> + '_ {
        let me = device_id(self.role, self.id);
        self.nodes
            .iter()
            .filter(|n| n.distance_m >= 0.0)
            .map(move |n| DeviceSample {
                t,
                a: me.clone(),
                b: device_id(n.role, n.id),
                distance_m: n.distance_m,
                quality: 1.0,
                rssi_dbm: Some(n.rx_rssi_dbm),
            })
    }
}

fn i24(b: &[u8]) -> i32 {
    ((b[0] as i32) | ((b[1] as i32) << 8) | ((b[2] as i32) << 16)) << 8 >> 8
}
fn u32le(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Largest frame accepted (a 255-node NodeFrame5 is 2,575 bytes).
const MAX_FRAME: usize = 2600;

/// Decodes a frame whose checksum was verified; `None` when its layout is inconsistent.
fn decode(f: &[u8]) -> Option<NLinkRow> {
    let (head, per_node, id_len) = match f[1] {
        0x05 => (21usize, 7usize, 1usize),
        0x08 => (24, 10, 4),
        _ => return None,
    };
    if f.len() < head + 1 {
        return None;
    }
    let (id_at, lt_at) = (5, 5 + id_len);
    let id = if id_len == 1 {
        f[id_at] as u32
    } else {
        u32le(&f[id_at..])
    };
    let count = f[head - 1] as usize;
    if f.len() != head + per_node * count + 1 {
        return None;
    }
    let volt_at = head - 3;
    let mut nodes = Vec::with_capacity(count);
    for k in 0..count {
        let n = &f[head + k * per_node..head + (k + 1) * per_node];
        let nid = if id_len == 1 {
            n[1] as u32
        } else {
            u32le(&n[1..])
        };
        let d = &n[1 + id_len..];
        nodes.push(NLinkNode {
            role: n[0],
            id: nid,
            distance_m: i24(d) as f64 / 1000.0,
            fp_rssi_dbm: d[3] as f32 / -2.0,
            rx_rssi_dbm: d[4] as f32 / -2.0,
        });
    }
    Some(NLinkRow {
        role: f[4],
        id,
        local_time_ms: u32le(&f[lt_at..]),
        system_time_ms: u32le(&f[lt_at + 4..]),
        voltage_v: u16::from_le_bytes([f[volt_at], f[volt_at + 1]]) as f32 / 1000.0,
        nodes,
    })
}

/// Streaming NLink decoder.
#[derive(Debug, Default)]
pub struct NLinkDecoder {
    buf: Vec<u8>,
    in_garbage: bool,
    /// Frames decoded.
    pub frames: u64,
    /// Bad stretches skipped (garbage, bad checksums, inconsistent frames), each counted once.
    pub malformed: u64,
}

impl NLinkDecoder {
    /// A new decoder.
    pub fn new() -> Self {
        Self::default()
    }

    fn garbage(&mut self) {
        if !self.in_garbage {
            self.malformed += 1;
            self.in_garbage = true;
        }
    }

    /// Feeds bytes; every complete, valid frame is passed to `on_row`.
    pub fn push(&mut self, bytes: &[u8], mut on_row: impl FnMut(NLinkRow)) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            let b = &self.buf[start..];
            let Some(p) = b.iter().position(|&x| x == 0x55) else {
                if !b.is_empty() {
                    self.garbage();
                }
                start = self.buf.len();
                break;
            };
            if p > 0 {
                self.garbage();
                start += p;
                continue;
            }
            if b.len() < 4 {
                break;
            }
            let len = u16::from_le_bytes([b[2], b[3]]) as usize;
            if !matches!(b[1], 0x05 | 0x08) || !(22..=MAX_FRAME).contains(&len) {
                self.garbage();
                start += 1;
                continue;
            }
            if b.len() < len {
                break;
            }
            let sum = b[..len - 1].iter().fold(0u8, |s, &x| s.wrapping_add(x));
            match (sum == b[len - 1]).then(|| decode(&b[..len])).flatten() {
                Some(row) => {
                    self.frames += 1;
                    self.in_garbage = false;
                    start += len;
                    on_row(row);
                }
                None => {
                    self.garbage();
                    start += 1;
                }
            }
        }
        self.buf.drain(..start);
    }
}

/// Test and tooling helper: builds NLink frames byte by byte (independently of the decoder).
pub mod build {
    /// A NodeFrame3 from `(role, id)` of the reporter and `(role, id, distance_mm, fp, rx)` entries.
    pub fn node_frame3(
        role: u8,
        id: u8,
        local_ms: u32,
        nodes: &[(u8, u8, i32, u8, u8)],
    ) -> Vec<u8> {
        let mut f = vec![0x55, 0x05, 0, 0, role, id];
        f.extend_from_slice(&local_ms.to_le_bytes());
        f.extend_from_slice(&(local_ms + 1000).to_le_bytes());
        f.extend_from_slice(&[0; 4]);
        f.extend_from_slice(&5000u16.to_le_bytes());
        f.push(nodes.len() as u8);
        for &(r, i, mm, fp, rx) in nodes {
            f.extend_from_slice(&[r, i]);
            f.extend_from_slice(&mm.to_le_bytes()[..3]);
            f.extend_from_slice(&[fp, rx]);
        }
        finish(f)
    }

    /// A NodeFrame5 (32-bit ids).
    pub fn node_frame5(
        role: u8,
        id: u32,
        local_ms: u32,
        nodes: &[(u8, u32, i32, u8, u8)],
    ) -> Vec<u8> {
        let mut f = vec![0x55, 0x08, 0, 0, role];
        f.extend_from_slice(&id.to_le_bytes());
        f.extend_from_slice(&local_ms.to_le_bytes());
        f.extend_from_slice(&(local_ms + 1000).to_le_bytes());
        f.extend_from_slice(&[0; 4]);
        f.extend_from_slice(&5000u16.to_le_bytes());
        f.push(nodes.len() as u8);
        for &(r, i, mm, fp, rx) in nodes {
            f.push(r);
            f.extend_from_slice(&i.to_le_bytes());
            f.extend_from_slice(&mm.to_le_bytes()[..3]);
            f.extend_from_slice(&[fp, rx]);
        }
        finish(f)
    }

    fn finish(mut f: Vec<u8>) -> Vec<u8> {
        let len = (f.len() + 1) as u16;
        f[2..4].copy_from_slice(&len.to_le_bytes());
        let sum = f.iter().fold(0u8, |s, &x| s.wrapping_add(x));
        f.push(sum);
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PUBLISHED: &str = "55 05 32 00 02 01 f8 11 07 00 6f d0 6e 00 00 00 01 02 5a 13 04 01 00 22 0b 00 b5 9f 01 01 a3 17 00 b6 a0 01 02 88 1c 00 aa 9f 01 03 e6 14 00 b8 a0 9a";

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    #[test]
    fn the_published_test_frame_decodes_to_its_values() {
        let mut d = NLinkDecoder::new();
        let mut rows = Vec::new();
        d.push(&hex(PUBLISHED), |r| rows.push(r));
        assert_eq!(rows.len(), 1);
        let r = &rows[0];
        assert_eq!(
            (r.role, r.id, r.local_time_ms, r.system_time_ms),
            (2, 1, 463_352, 7_262_319)
        );
        assert!((r.voltage_v - 4.954).abs() < 1e-6);
        let d: Vec<f64> = r.nodes.iter().map(|n| n.distance_m).collect();
        assert_eq!(d, vec![2.850, 6.051, 7.304, 5.350]);
        assert_eq!(
            (r.nodes[0].fp_rssi_dbm, r.nodes[0].rx_rssi_dbm),
            (-90.5, -79.5)
        );
        let s: Vec<DeviceSample> = r.samples(0.0).collect();
        assert_eq!((s[0].a.as_str(), s[0].b.as_str()), ("T1", "A0"));
    }

    #[test]
    fn any_chunking_garbage_and_bad_checksums_resynchronise() {
        let good = hex(PUBLISHED);
        let mut bad = good.clone();
        *bad.last_mut().unwrap() ^= 0xFF;
        let mut stream = vec![0x00, 0x55, 0x13, 0x55];
        stream.extend(&good);
        stream.extend(&bad);
        stream.extend(&good);
        stream.extend([0xde, 0xad, 0xbe, 0xef]);
        let f5 = build::node_frame5(
            2,
            70_000,
            5,
            &[(1, 1_000_000, 1500, 180, 160), (1, 2, -3, 180, 160)],
        );
        stream.extend(&f5);
        for chunk in [1usize, 3, 7, 64, 4096] {
            let mut d = NLinkDecoder::new();
            let mut rows = Vec::new();
            for c in stream.chunks(chunk) {
                d.push(c, |r| rows.push(r));
            }
            assert_eq!(rows.len(), 3, "chunk {chunk}");
            assert_eq!(rows[2].id, 70_000);
            assert_eq!(rows[2].nodes[0].id, 1_000_000);
            assert_eq!(
                rows[2].samples(0.0).count(),
                1,
                "the negative distance is dropped"
            );
            assert_eq!(
                d.malformed, 3,
                "leading garbage, bad checksum, dead beef: chunk {chunk}"
            );
        }
    }

    #[test]
    fn random_bytes_never_panic_and_the_buffer_stays_small() {
        let mut rng = crate::sim::rng::Rng::new(11);
        let mut d = NLinkDecoder::new();
        let frame = build::node_frame3(2, 4, 10, &[(1, 0, 1000, 180, 160)]);
        let mut ok = 0;
        for k in 0..20_000 {
            let n = (rng.uniform() * 64.0) as usize;
            let mut chunk: Vec<u8> = (0..n)
                .map(|_| {
                    if rng.chance(0.1) {
                        0x55
                    } else {
                        rng.next_u64() as u8
                    }
                })
                .collect();
            if k % 10 == 0 {
                chunk.extend(&frame);
            }
            d.push(&chunk, |_| ok += 1);
            assert!(d.buf.len() <= MAX_FRAME + 64);
        }
        assert!(
            ok >= 1900,
            "most embedded frames survive random neighbours: {ok}"
        );
    }
}
