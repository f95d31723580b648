//! Text lines from DIY DW1000/DW3000 boards.
//!
//! Two line formats are accepted:
//! - the project's own: `a,b,distance_m[,quality]` — device labels without commas or spaces, metres,
//!   quality in [0, 1];
//! - the Arduino DW1000 library's ranging output: `from: 1786\t Range: 1.23 m\t RX power: -80.45 dBm` — the
//!   pair is (the board itself, `from`), and the board's own id comes from the source URI (`self=`).
//!
//! Lines are validated one by one; at high rates they arrive corrupted or merged, so a bad line is counted
//! and skipped and the next newline resynchronises.

use super::DeviceSample;

/// Longest line accepted; anything longer is garbage (two merged lines at most are ~120 bytes).
pub const MAX_LINE: usize = 256;

/// Why a line was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("rejected line `{line}`: {reason}")]
pub struct LineError {
    /// The line (truncated to 80 characters).
    pub line: String,
    /// What is wrong.
    pub reason: String,
}

fn reject(line: &str, reason: impl Into<String>) -> LineError {
    LineError {
        line: line.chars().take(80).collect(),
        reason: reason.into(),
    }
}

fn label_ok(s: &str) -> bool {
    !s.is_empty() && s.len() <= 32 && s.chars().all(|c| c.is_ascii_graphic() && c != ',')
}

/// Parses one line (without its newline) into a sample at time `t`; `self_id` names the reporting board for
/// the Arduino format.
pub fn parse_line(line: &str, t: f64, self_id: &str) -> Result<DeviceSample, LineError> {
    let l = line.trim();
    if let Some(rest) = l.strip_prefix("from:") {
        let mut from = None;
        let mut range = None;
        let mut power = None;
        for part in rest.split('\t').map(str::trim) {
            if let Some(r) = part.strip_prefix("Range:") {
                let v = r.trim().trim_end_matches('m').trim();
                range = Some(
                    v.parse::<f64>()
                        .map_err(|_| reject(l, format!("range `{v}` is not a number")))?,
                );
            } else if let Some(p) = part.strip_prefix("RX power:") {
                let v = p.trim().trim_end_matches("dBm").trim();
                power = v.parse::<f32>().ok().filter(|p| p.is_finite());
            } else if from.is_none() {
                from = Some(part.to_string());
            }
        }
        let from = from
            .filter(|f| label_ok(f))
            .ok_or_else(|| reject(l, "no valid `from:` device"))?;
        let d = range.ok_or_else(|| reject(l, "no `Range:`"))?;
        if !d.is_finite() || d < 0.0 {
            return Err(reject(l, format!("range {d} is not a valid distance")));
        }
        return Ok(DeviceSample {
            t,
            a: self_id.to_string(),
            b: from,
            distance_m: d,
            quality: 1.0,
            rssi_dbm: power,
        });
    }
    let f: Vec<&str> = l.split(',').map(str::trim).collect();
    if !(3..=4).contains(&f.len()) {
        return Err(reject(
            l,
            format!(
                "expected `a,b,distance_m[,quality]`, found {} fields",
                f.len()
            ),
        ));
    }
    if !label_ok(f[0]) || !label_ok(f[1]) || f[0] == f[1] {
        return Err(reject(
            l,
            "device labels must be distinct, non-empty and without spaces",
        ));
    }
    let d: f64 = f[2]
        .parse()
        .map_err(|_| reject(l, format!("distance `{}` is not a number", f[2])))?;
    if !d.is_finite() || d < 0.0 {
        return Err(reject(l, format!("distance {d} is not a valid distance")));
    }
    let q = match f.get(3) {
        Some(q) => {
            let v: f32 = q
                .parse()
                .map_err(|_| reject(l, format!("quality `{q}` is not a number")))?;
            if !(0.0..=1.0).contains(&v) {
                return Err(reject(l, format!("quality {v} is outside 0..1")));
            }
            v
        }
        None => 1.0,
    };
    Ok(DeviceSample {
        t,
        a: f[0].to_string(),
        b: f[1].to_string(),
        distance_m: d,
        quality: q,
        rssi_dbm: None,
    })
}

/// Splits a byte stream into lines, dropping over-long and non-UTF-8 lines (counted in `rejected`).
#[derive(Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflowed: bool,
    /// Lines dropped before parsing (too long or not UTF-8).
    pub rejected: u64,
}

impl LineSplitter {
    /// Feeds bytes; each complete line (without `\r\n`) goes to `on_line`.
    pub fn push(&mut self, bytes: &[u8], mut on_line: impl FnMut(&str)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflowed {
                    self.rejected += 1;
                } else if let Ok(s) = std::str::from_utf8(&self.buf) {
                    let s = s.trim_end_matches('\r');
                    if !s.trim().is_empty() {
                        on_line(s);
                    }
                } else {
                    self.rejected += 1;
                }
                self.buf.clear();
                self.overflowed = false;
            } else if self.buf.len() >= MAX_LINE {
                self.overflowed = true;
            } else {
                self.buf.push(b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_formats_parse_and_bad_lines_say_why() {
        let s = parse_line("T1,A0,2.345,0.8", 1.0, "x").unwrap();
        assert_eq!(
            (s.a.as_str(), s.b.as_str(), s.distance_m, s.quality),
            ("T1", "A0", 2.345, 0.8)
        );
        let s = parse_line(
            "from: 1786\t Range: 1.23 m\t RX power: -80.45 dBm",
            2.0,
            "anchor1",
        )
        .unwrap();
        assert_eq!(
            (s.a.as_str(), s.b.as_str(), s.distance_m, s.rssi_dbm),
            ("anchor1", "1786", 1.23, Some(-80.45))
        );
        for (bad, why) in [
            ("T1,A0", "fields"),
            ("T1,A0,abc", "not a number"),
            ("T1,A0,-1", "not a valid distance"),
            ("T1,A0,NaN", "not a valid distance"),
            ("T1,T1,1.0", "distinct"),
            ("T1,A0,1.0,7", "outside 0..1"),
            ("from: 1786\t Range: x m", "not a number"),
            ("T1,A0,1.0T2,A1,2.0", "found 5 fields"),
        ] {
            let e = parse_line(bad, 0.0, "x").unwrap_err();
            assert!(e.to_string().contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn the_splitter_handles_crlf_chunks_long_and_binary_lines() {
        let mut sp = LineSplitter::default();
        let mut lines = Vec::new();
        let mut stream = b"a,b,1\r\nc,d,2\n".to_vec();
        stream.extend(std::iter::repeat_n(b'x', 1000));
        stream.extend(b"\n\xff\xfe\n\ne,f,3\n");
        for c in stream.chunks(5) {
            sp.push(c, |l| lines.push(l.to_string()));
        }
        assert_eq!(lines, vec!["a,b,1", "c,d,2", "e,f,3"]);
        assert_eq!(sp.rejected, 2);
    }
}
