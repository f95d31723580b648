//! The project's recording format: CSV range samples with a commented header.
//!
//! ```text
//! # wip_mocap recording v1
//! # sites: pelvis,head,l_wrist,r_wrist,l_foot,r_foot
//! # anchors: anchor_o=0,0,0;anchor_x=3,0,0;anchor_z=0,0,3
//! # source: simulate demo noise=paper seed=0
//! t,node_a,node_b,distance_m,quality
//! 0.000000,pelvis,head,0.612345,1.000
//! ```
//!
//! - `t` seconds (f64, the source's clock), nodes by name (a site, an anchor, or — for raw device
//!   recordings without a rig — any device id without commas), `distance_m` metres, `quality` 0–1.
//! - `# sites:` and `# anchors:` are optional (a raw recording has neither); when present, every row's
//!   nodes must be among them. Anchor positions are metres in the world frame; there are three or more, the
//!   first three the reference anchors (origin, +X, +Z side), at least 0.2 m apart.
//! - Further `# key: value` lines are free-form metadata and are kept.
//!
//! Reading never panics: every error names the file and line. A last row cut off before its newline (the
//! recorder was killed while writing it) is dropped and reported in [`Recording::torn_tail`]; every row
//! before it is kept.

use crate::sim::RangeSample;
use crate::skeleton::{Anchors, LayoutRegistry, SensorLayout};
use glam::DVec3;
use std::io::{BufRead, Write};

/// First line of every recording.
pub const MAGIC: &str = "# wip_mocap recording v1";
/// The column header line.
pub const COLUMNS: &str = "t,node_a,node_b,distance_m,quality";

/// A recording in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// Node names; samples index into this table. With a `# sites:` header: sites, then anchors.
    pub nodes: Vec<String>,
    /// Number of body sites at the start of `nodes` (0 for a raw recording).
    pub sites: usize,
    /// The anchors, if the header declares them.
    pub anchors: Option<Anchors>,
    /// Other `# key: value` header lines.
    pub metadata: Vec<(String, String)>,
    /// The samples, in file order.
    pub samples: Vec<RangeSample>,
    /// A last data row cut off before its newline (a recorder killed while writing), which the reader
    /// dropped: its line number and length in bytes. Every complete row before it is kept.
    pub torn_tail: Option<TornTail>,
}

impl Recording {
    /// The registry's layout whose sites are this recording's `# sites:` (in any order), and for each
    /// recorded node its node in that layout's frames (sites in layout order, then the anchors as
    /// recorded). `origin` names the file in errors.
    pub fn layout(
        &self,
        layouts: &LayoutRegistry,
        origin: &str,
    ) -> Result<(SensorLayout, Vec<u16>), String> {
        let recorded: Vec<&str> = self.nodes[..self.sites]
            .iter()
            .map(String::as_str)
            .collect();
        if recorded.is_empty() {
            return Err(format!(
                "{origin}: a raw recording (no `# sites:` header) says nothing of which tag is where; record it with --setup"
            ));
        }
        let mut sorted = recorded.clone();
        sorted.sort_unstable();
        for name in layouts.names() {
            let layout = layouts.get(&name)?;
            let names = layout.site_names();
            let mut theirs: Vec<&str> = names.iter().map(String::as_str).collect();
            theirs.sort_unstable();
            if theirs == sorted {
                let remap = (0..self.nodes.len())
                    .map(|k| match names.iter().position(|n| n == &self.nodes[k]) {
                        Some(site) if k < self.sites => site as u16,
                        _ => k as u16,
                    })
                    .collect();
                return Ok((layout.clone(), remap));
            }
        }
        Err(format!(
            "{origin}: no sensor layout has the sites {} (known layouts: {})",
            recorded.join(", "),
            layouts.names().join(", ")
        ))
    }
}

/// Reads a recording's header only (everything before its first data row): nodes, sites, anchors and
/// metadata, no samples.
pub fn read_recording_header(
    mut input: impl BufRead,
    origin: &str,
) -> Result<Recording, RecordingError> {
    let mut header = Vec::new();
    let mut line = Vec::new();
    loop {
        line.clear();
        let read = input
            .read_until(b'\n', &mut line)
            .map_err(|e| RecordingError {
                path: origin.into(),
                line: 0,
                message: format!("cannot read: {e}"),
            })?;
        header.extend_from_slice(&line);
        if read == 0 || line.trim_ascii() == COLUMNS.as_bytes() {
            break;
        }
    }
    read_recording(header.as_slice(), origin)
}

/// The cut-off last row of a recording (see [`Recording::torn_tail`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TornTail {
    /// Its 1-based line.
    pub line: usize,
    /// Its length in bytes.
    pub bytes: usize,
}

/// A recording error with its location.
#[derive(Debug, thiserror::Error)]
#[error("{path}:{line}: {message}")]
pub struct RecordingError {
    /// File.
    pub path: String,
    /// 1-based line (0 when the file could not be opened).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Writes samples as they come (the header first).
pub struct RecordingWriter<W: Write> {
    out: W,
    nodes: Vec<String>,
}

impl<W: Write> RecordingWriter<W> {
    /// Starts a recording with the given node table (`sites` first), anchors and metadata.
    pub fn new(
        mut out: W,
        nodes: Vec<String>,
        sites: usize,
        anchors: Option<&Anchors>,
        metadata: &[(String, String)],
    ) -> std::io::Result<Self> {
        writeln!(out, "{MAGIC}")?;
        if sites > 0 {
            writeln!(out, "# sites: {}", nodes[..sites].join(","))?;
        }
        if let Some(a) = anchors {
            let parts: Vec<String> = a
                .names
                .iter()
                .zip(&a.positions)
                .map(|(n, p)| format!("{n}={},{},{}", p.x, p.y, p.z))
                .collect();
            writeln!(out, "# anchors: {}", parts.join(";"))?;
        }
        for (k, v) in metadata {
            writeln!(out, "# {k}: {v}")?;
        }
        writeln!(out, "{COLUMNS}")?;
        Ok(Self { out, nodes })
    }

    /// Appends one sample.
    pub fn write(&mut self, s: &RangeSample) -> std::io::Result<()> {
        write_row(
            &mut self.out,
            s.t,
            &self.nodes[s.node_a as usize],
            &self.nodes[s.node_b as usize],
            s.distance_m,
            s.quality,
        )
    }

    /// Flushes what was written so far to the underlying writer.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Writes one data row of the format (the one place that decides its precision). A quality outside 0–1
/// (a device's own scale gone wrong) is saturated into it and NaN written as 0, so every row written reads
/// back: the reader refuses what the format does not allow.
pub fn write_row(
    out: &mut impl Write,
    t: f64,
    a: &str,
    b: &str,
    distance_m: f64,
    quality: f32,
) -> std::io::Result<()> {
    let quality = if quality.is_nan() {
        0.0
    } else {
        quality.clamp(0.0, 1.0)
    };
    writeln!(out, "{t:.6},{a},{b},{distance_m:.6},{quality:.3}")
}

fn parse_anchors(v: &str) -> Result<Anchors, String> {
    let parts: Vec<&str> = v.split(';').map(str::trim).collect();
    if parts.len() < 3 {
        return Err(format!(
            "expected at least three anchors `name=x,y,z` separated by `;`, found {}",
            parts.len()
        ));
    }
    let mut names = Vec::with_capacity(parts.len());
    let mut positions = Vec::with_capacity(parts.len());
    for p in &parts {
        let (n, xyz) = p
            .split_once('=')
            .ok_or_else(|| format!("anchor `{p}` lacks `=`"))?;
        let c: Vec<f64> = xyz
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("anchor `{n}`: `{xyz}` is not x,y,z"))?;
        if c.len() != 3 || c.iter().any(|x| !x.is_finite()) {
            return Err(format!("anchor `{n}`: `{xyz}` is not three finite numbers"));
        }
        names.push(n.trim().to_string());
        positions.push(DVec3::new(c[0], c[1], c[2]));
    }
    let anchors = Anchors { names, positions };
    anchors.validate().map_err(|e| e.to_string())?;
    Ok(anchors)
}

/// Reads a recording from any buffered reader; `origin` names it in errors.
pub fn read_recording(input: impl BufRead, origin: &str) -> Result<Recording, RecordingError> {
    let err = |line: usize, message: String| RecordingError {
        path: origin.into(),
        line,
        message,
    };
    let mut rec = Recording {
        nodes: vec![],
        sites: 0,
        anchors: None,
        metadata: vec![],
        samples: vec![],
        torn_tail: None,
    };
    let mut declared = false;
    let mut seen_columns = false;
    let mut input = input;
    let mut buf = Vec::new();
    for n in 1.. {
        buf.clear();
        let read = input
            .read_until(b'\n', &mut buf)
            .map_err(|e| err(n, format!("cannot read: {e}")))?;
        if read == 0 {
            break;
        }
        // The writer ends every row with a newline: a data row without one was cut off mid-write, and
        // even when it parses its last value may be short. It is dropped, and said so.
        if seen_columns && !buf.ends_with(b"\n") {
            rec.torn_tail = Some(TornTail {
                line: n,
                bytes: buf.len(),
            });
            break;
        }
        let line = std::str::from_utf8(&buf).map_err(|e| {
            err(
                n,
                format!("not UTF-8 text (byte {} of the line)", e.valid_up_to()),
            )
        })?;
        let line = line.trim_end_matches('\n').trim_end_matches('\r');
        if n == 1 {
            if line.trim() != MAGIC {
                return Err(err(
                    1,
                    format!("not a wip_mocap recording: expected `{MAGIC}`"),
                ));
            }
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        if let Some(h) = line.strip_prefix('#') {
            if seen_columns {
                continue;
            }
            let (k, v) = h
                .split_once(':')
                .map(|(k, v)| (k.trim(), v.trim()))
                .unwrap_or((h.trim(), ""));
            match k {
                "sites" => {
                    rec.nodes = v
                        .split(',')
                        .map(|s| s.trim().to_string())
                        .filter(|s| !s.is_empty())
                        .collect();
                    rec.sites = rec.nodes.len();
                    declared = true;
                }
                "anchors" => rec.anchors = Some(parse_anchors(v).map_err(|m| err(n, m))?),
                _ => rec.metadata.push((k.to_string(), v.to_string())),
            }
            continue;
        }
        if !seen_columns {
            if line.trim() != COLUMNS {
                return Err(err(
                    n,
                    format!("expected the column header `{COLUMNS}`, found `{line}`"),
                ));
            }
            seen_columns = true;
            if let Some(a) = &rec.anchors {
                rec.nodes.extend(a.names.iter().cloned());
            }
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 5 {
            return Err(err(n, format!("expected 5 fields, found {}", f.len())));
        }
        let num = |s: &str, what: &str| -> Result<f64, RecordingError> {
            let v: f64 = s
                .parse()
                .map_err(|_| err(n, format!("{what} `{s}` is not a number")))?;
            if !v.is_finite() {
                return Err(err(n, format!("{what} `{s}` is not finite")));
            }
            Ok(v)
        };
        let t = num(f[0], "t")?;
        let d = num(f[3], "distance_m")?;
        if d < 0.0 {
            return Err(err(n, format!("distance_m {d} is negative")));
        }
        let q = num(f[4], "quality")?;
        if !(0.0..=1.0).contains(&q) {
            return Err(err(n, format!("quality {q} is outside 0–1")));
        }
        let mut node = |name: &str| -> Result<u16, RecordingError> {
            if let Some(k) = rec.nodes.iter().position(|x| x == name) {
                return Ok(k as u16);
            }
            if declared || rec.anchors.is_some() {
                return Err(err(
                    n,
                    format!("node `{name}` is not among the header's sites and anchors"),
                ));
            }
            if rec.nodes.len() >= u16::MAX as usize {
                return Err(err(n, "too many distinct nodes".into()));
            }
            rec.nodes.push(name.to_string());
            Ok((rec.nodes.len() - 1) as u16)
        };
        let (a, b) = (node(f[1])?, node(f[2])?);
        if a == b {
            return Err(err(n, format!("node `{}` ranged against itself", f[1])));
        }
        rec.samples.push(RangeSample {
            t,
            node_a: a,
            node_b: b,
            distance_m: d,
            quality: q as f32,
        });
    }
    if !seen_columns {
        return Err(err(
            0,
            format!("no column header `{COLUMNS}`: the file is empty or truncated"),
        ));
    }
    Ok(rec)
}

/// Simulates `clip` under `cfg` (as [`crate::sim::simulate`] does) and writes the ranges as a recording
/// at `path`, with the layout's sites and the anchors in its header and `metadata` after them: a take that
/// `replay://` and `wip-mocap drive --recording` read without a setup. Returns the samples written; errors
/// name the file.
pub fn write_simulated(
    path: &std::path::Path,
    clip: &crate::motion::Clip,
    cfg: &crate::sim::SimConfig,
    metadata: &[(String, String)],
) -> Result<usize, String> {
    let io = |e: std::io::Error| format!("{}: {e}", path.display());
    let samples = crate::sim::simulate(clip, cfg);
    let nodes = crate::pwd::node_names(&cfg.layout.site_names(), &cfg.anchors);
    let file = std::fs::File::create(path).map_err(io)?;
    let mut w = RecordingWriter::new(
        std::io::BufWriter::new(file),
        nodes,
        cfg.layout.sites.len(),
        Some(&cfg.anchors),
        metadata,
    )
    .map_err(io)?;
    for s in &samples {
        w.write(s).map_err(io)?;
    }
    w.finish().map_err(io)?;
    Ok(samples.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_with_lines() {
        let anchors = Anchors::square(3.0);
        let nodes: Vec<String> = ["pelvis", "head"]
            .iter()
            .map(|s| s.to_string())
            .chain(anchors.names.iter().cloned())
            .collect();
        let mut w = RecordingWriter::new(
            Vec::new(),
            nodes.clone(),
            2,
            Some(&anchors),
            &[("source".into(), "test".into())],
        )
        .unwrap();
        let s = RangeSample {
            t: 0.5,
            node_a: 0,
            node_b: 3,
            distance_m: 1.25,
            quality: 0.5,
        };
        w.write(&s).unwrap();
        let bytes = w.finish().unwrap();
        let rec = read_recording(&bytes[..], "r.csv").unwrap();
        assert_eq!(rec.nodes, nodes);
        assert_eq!(rec.sites, 2);
        assert_eq!(rec.anchors, Some(anchors));
        assert_eq!(rec.samples, vec![s]);
        assert_eq!(
            rec.metadata,
            vec![("source".to_string(), "test".to_string())]
        );

        let text = String::from_utf8(bytes).unwrap();
        let bad = text.replace("1.250000", "-1");
        assert!(
            read_recording(bad.as_bytes(), "r.csv")
                .unwrap_err()
                .to_string()
                .starts_with("r.csv:6:")
        );
        // Quality is 0–1: the reader names the line of one outside it; the writer saturates into it.
        for q in ["1.5", "-0.1"] {
            let bad = text.replace("1.250000,0.500", &format!("1.250000,{q}"));
            let e = read_recording(bad.as_bytes(), "r.csv")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("r.csv:6:") && e.contains("quality"), "{e}");
        }
        for (q, written) in [
            (f32::INFINITY, "1.000"),
            (1e30, "1.000"),
            (-2.0, "0.000"),
            (f32::NAN, "0.000"),
        ] {
            let mut row = Vec::new();
            write_row(&mut row, 0.0, "a", "b", 1.0, q).unwrap();
            assert_eq!(
                String::from_utf8(row).unwrap(),
                format!("0.000000,a,b,1.000000,{written}\n")
            );
        }
        let bad = text.replace("anchor_x,", "elbow,");
        assert!(
            read_recording(bad.as_bytes(), "r.csv")
                .unwrap_err()
                .to_string()
                .contains("`elbow`")
        );
        assert!(
            read_recording("hello\n".as_bytes(), "r.csv")
                .unwrap_err()
                .to_string()
                .contains("not a wip_mocap recording")
        );
        assert!(
            read_recording(format!("{MAGIC}\n").as_bytes(), "r.csv")
                .unwrap_err()
                .to_string()
                .contains("truncated")
        );
        // Raw recordings (no rig) take any device ids.
        let raw = format!("{MAGIC}\n{COLUMNS}\n0.1,4E:21:0001,4E:21:0002,2.5,0.9\n");
        let rec = read_recording(raw.as_bytes(), "raw.csv").unwrap();
        assert_eq!(rec.nodes.len(), 2);
    }

    #[test]
    fn further_anchors_round_trip_and_bad_ones_are_refused() {
        let anchors = Anchors::square(3.0)
            .with_extra("wall", DVec3::new(3.0, 2.0, 3.0))
            .unwrap();
        let nodes: Vec<String> = std::iter::once("pelvis".to_string())
            .chain(anchors.names.iter().cloned())
            .collect();
        let mut w =
            RecordingWriter::new(Vec::new(), nodes.clone(), 1, Some(&anchors), &[]).unwrap();
        let s = RangeSample {
            t: 0.5,
            node_a: 0,
            node_b: 4,
            distance_m: 2.5,
            quality: 1.0,
        };
        w.write(&s).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        assert!(text.contains("anchor_z=0,0,3;wall=3,2,3\n"), "{text}");
        let rec = read_recording(text.as_bytes(), "r.csv").unwrap();
        assert_eq!(rec.anchors, Some(anchors));
        assert_eq!(rec.samples, vec![s]);
        let header = "# anchors: anchor_o=0,0,0;anchor_x=3,0,0;anchor_z=0,0,3;wall=3,2,3";
        assert!(text.contains(header));
        for (bad, why) in [
            ("anchor_o=0,0,0;anchor_x=3,0,0", "at least three anchors"),
            (
                "anchor_o=0,0,0;anchor_x=3,0,0;anchor_z=0,0,3;wall=0,0.1,3",
                "`anchor_z` and `wall` are 0.100 m apart",
            ),
            (
                "anchor_o=0,0,0;anchor_x=3,0,0;anchor_z=0,0,3;anchor_x=1,2,3",
                "`anchor_x` is used twice",
            ),
        ] {
            let t = text.replace(header, &format!("# anchors: {bad}"));
            let e = read_recording(t.as_bytes(), "r.csv")
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("r.csv:3:") && e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn a_recording_cut_anywhere_keeps_every_complete_row() {
        let anchors = Anchors::square(3.0);
        let nodes: Vec<String> = std::iter::once("pelvis".to_string())
            .chain(anchors.names.iter().cloned())
            .collect();
        let mut w = RecordingWriter::new(Vec::new(), nodes, 1, Some(&anchors), &[]).unwrap();
        for k in 0..4 {
            w.write(&RangeSample {
                t: 0.1 * f64::from(k),
                node_a: 0,
                node_b: 1 + (k % 3) as u16,
                distance_m: 1.234567,
                quality: 0.5,
            })
            .unwrap();
        }
        let full = w.finish().unwrap();
        let rows_start = full.len() - 4 * "0.000000,pelvis,anchor_o,1.234567,0.500\n".len();
        // Every cut from the start of the rows to the end: the complete rows survive, a partial one is
        // reported with its line and length, never read as a (shortened) value.
        for cut in rows_start..=full.len() {
            let rec = read_recording(&full[..cut], "r.csv").unwrap();
            let row = "0.000000,pelvis,anchor_o,1.234567,0.500\n".len();
            let complete = (cut - rows_start) / row;
            let partial = (cut - rows_start) % row;
            assert_eq!(rec.samples.len(), complete, "cut at {cut}");
            assert!(rec.samples.iter().all(|s| s.distance_m == 1.234567));
            assert_eq!(
                rec.torn_tail,
                (partial > 0).then_some(TornTail {
                    line: 5 + complete,
                    bytes: partial
                }),
                "cut at {cut}"
            );
        }
    }
}
