//! BVH (Biovision Hierarchy) reading and writing.
//!
//! The reader accepts any hierarchy, 3 or 6 channels (or any subset of the six) on any joint in any order,
//! End Sites, CRLF line ends and tabs, joint names with spaces. Every error names the file and line.
//!
//! Translation channels: a joint with position channels takes them as its local translation (they replace
//! the OFFSET), which is what exporters that write 6 channels on every joint do. One exception keeps other
//! exporters right: when a joint's position channels are all zero over the whole clip while its OFFSET is
//! not, they are read as a delta on top of the OFFSET. For the root either reading differs only by a
//! constant shift of the whole clip, which floor placement in [`crate::motion::clip`] removes.

use super::MotionError;
use glam::{DQuat, DVec3};
use std::fmt::Write as _;
use std::path::Path;

/// One channel of a BVH joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// Translation along the parent's X.
    Xposition,
    /// Translation along the parent's Y.
    Yposition,
    /// Translation along the parent's Z.
    Zposition,
    /// Rotation about X, degrees.
    Xrotation,
    /// Rotation about Y, degrees.
    Yrotation,
    /// Rotation about Z, degrees.
    Zrotation,
}

impl Channel {
    fn parse(s: &str) -> Option<Self> {
        Some(match s.to_ascii_lowercase().as_str() {
            "xposition" => Self::Xposition,
            "yposition" => Self::Yposition,
            "zposition" => Self::Zposition,
            "xrotation" => Self::Xrotation,
            "yrotation" => Self::Yrotation,
            "zrotation" => Self::Zrotation,
            _ => return None,
        })
    }

    /// The channel's name as BVH writes it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Xposition => "Xposition",
            Self::Yposition => "Yposition",
            Self::Zposition => "Zposition",
            Self::Xrotation => "Xrotation",
            Self::Yrotation => "Yrotation",
            Self::Zrotation => "Zrotation",
        }
    }

    fn is_position(self) -> bool {
        matches!(self, Self::Xposition | Self::Yposition | Self::Zposition)
    }
}

/// A joint (or End Site) of a BVH hierarchy.
#[derive(Clone, Debug, PartialEq)]
pub struct BvhJoint {
    /// The joint's name; an End Site is named `<parent>.end`.
    pub name: String,
    /// Parent joint index, `None` for a root.
    pub parent: Option<usize>,
    /// OFFSET from the parent, in file units.
    pub offset: DVec3,
    /// Channels in file order (empty for End Sites).
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a frame's values.
    pub first_channel: usize,
    /// True for an End Site.
    pub end_site: bool,
}

/// The longest frame time a file may declare, seconds.
pub const MAX_FRAME_TIME_S: f64 = 1.0;

/// A parsed BVH file: hierarchy plus raw channel values.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// Joints in file order (parents before children), End Sites included.
    pub joints: Vec<BvhJoint>,
    /// Seconds per frame (> 0).
    pub frame_time: f64,
    /// Channel values, frame-major: `values[f * channel_count + c]`.
    pub values: Vec<f64>,
    /// Channels per frame (sum over joints).
    pub channel_count: usize,
}

/// Per-frame local transforms of every joint of a hierarchy.
#[derive(Clone, Debug)]
pub struct LocalPose {
    /// Local rotation of each joint.
    pub rotations: Vec<DQuat>,
    /// Local translation of each joint (from the parent's origin, in the parent's frame).
    pub translations: Vec<DVec3>,
}

struct Lines<'a> {
    lines: Vec<(usize, &'a str)>,
    pos: usize,
    path: &'a str,
}

impl<'a> Lines<'a> {
    fn err(&self, line: usize, msg: impl Into<String>) -> MotionError {
        MotionError::Parse {
            path: self.path.into(),
            line,
            message: msg.into(),
        }
    }
    fn next(&mut self) -> Option<(usize, &'a str)> {
        let l = self.lines.get(self.pos).copied();
        self.pos += 1;
        l
    }
    fn last_line(&self) -> usize {
        self.lines.last().map(|l| l.0).unwrap_or(0)
    }
    fn expect(&mut self, what: &str) -> Result<(usize, &'a str), MotionError> {
        let last = self.last_line();
        self.next()
            .ok_or_else(|| self.err(last, format!("file ends early: expected {what}")))
    }
}

fn parse_f64(lines: &Lines, line: usize, tok: &str, what: &str) -> Result<f64, MotionError> {
    let v: f64 = tok
        .parse()
        .map_err(|_| lines.err(line, format!("{what}: `{tok}` is not a number")))?;
    if !v.is_finite() {
        return Err(lines.err(line, format!("{what}: `{tok}` is not a finite number")));
    }
    Ok(v)
}

fn parse_offset(lines: &Lines, line: usize, text: &str) -> Result<DVec3, MotionError> {
    let toks: Vec<&str> = text.split_whitespace().collect();
    if toks.len() != 4 || !toks[0].eq_ignore_ascii_case("OFFSET") {
        return Err(lines.err(
            line,
            format!("expected `OFFSET x y z`, found `{}`", text.trim()),
        ));
    }
    Ok(DVec3::new(
        parse_f64(lines, line, toks[1], "OFFSET")?,
        parse_f64(lines, line, toks[2], "OFFSET")?,
        parse_f64(lines, line, toks[3], "OFFSET")?,
    ))
}

impl Bvh {
    /// Reads a BVH file; errors name the file and line.
    pub fn read(path: &Path) -> Result<Self, MotionError> {
        let bytes = std::fs::read(path).map_err(|e| MotionError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let text = String::from_utf8_lossy(&bytes);
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses BVH text; `origin` names the source in errors (a path, or e.g. `<demo>`).
    pub fn parse(text: &str, origin: &str) -> Result<Self, MotionError> {
        let lines: Vec<(usize, &str)> = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r').trim()))
            .filter(|(_, l)| !l.is_empty())
            .collect();
        let mut ls = Lines {
            lines,
            pos: 0,
            path: origin,
        };
        let (n, first) = ls.expect("HIERARCHY")?;
        if !first
            .trim_start_matches('\u{feff}')
            .eq_ignore_ascii_case("HIERARCHY")
        {
            return Err(ls.err(
                n,
                format!("expected `HIERARCHY`, found `{first}`: not a BVH file"),
            ));
        }
        let mut joints: Vec<BvhJoint> = Vec::new();
        let mut channel_count = 0usize;
        // Stack of open joints; `None` marks an End Site block.
        let mut stack: Vec<Option<usize>> = Vec::new();
        loop {
            let (n, line) = ls.expect("a joint or `MOTION`")?;
            let mut words = line.split_whitespace();
            let kw = words.next().unwrap_or("").to_ascii_uppercase();
            match kw.as_str() {
                "ROOT" | "JOINT" => {
                    if kw == "ROOT" && !stack.is_empty() {
                        return Err(ls.err(n, "ROOT inside another joint"));
                    }
                    if kw == "JOINT" && stack.last().copied().flatten().is_none() {
                        return Err(ls.err(n, "JOINT outside of a ROOT or inside an End Site"));
                    }
                    let name = line[kw.len()..].trim().to_string();
                    if name.is_empty() {
                        return Err(ls.err(n, format!("{kw} without a name")));
                    }
                    if joints.iter().any(|j| j.name == name) {
                        return Err(ls.err(n, format!("joint `{name}` is declared twice")));
                    }
                    let (bn, b) = ls.expect("`{`")?;
                    if b != "{" {
                        return Err(
                            ls.err(bn, format!("expected `{{` after {kw} {name}, found `{b}`"))
                        );
                    }
                    let (on, o) = ls.expect("OFFSET")?;
                    let offset = parse_offset(&ls, on, o)?;
                    let (cn, c) = ls.expect("CHANNELS")?;
                    let toks: Vec<&str> = c.split_whitespace().collect();
                    if toks.is_empty() || !toks[0].eq_ignore_ascii_case("CHANNELS") {
                        return Err(ls.err(
                            cn,
                            format!("expected `CHANNELS n ...` for joint `{name}`, found `{c}`"),
                        ));
                    }
                    let count: usize =
                        toks.get(1).and_then(|t| t.parse().ok()).ok_or_else(|| {
                            ls.err(cn, format!("CHANNELS of `{name}` lacks a channel count"))
                        })?;
                    if count > 6 || toks.len() - 2 != count {
                        return Err(ls.err(
                            cn,
                            format!(
                                "joint `{name}` declares {count} channels but lists {}",
                                toks.len() - 2
                            ),
                        ));
                    }
                    let mut channels = Vec::with_capacity(count);
                    for t in &toks[2..] {
                        let ch = Channel::parse(t).ok_or_else(|| {
                            ls.err(cn, format!("unknown channel `{t}` on joint `{name}`"))
                        })?;
                        if channels.contains(&ch) {
                            return Err(
                                ls.err(cn, format!("channel `{t}` repeated on joint `{name}`"))
                            );
                        }
                        channels.push(ch);
                    }
                    let parent = stack.last().copied().flatten();
                    joints.push(BvhJoint {
                        name,
                        parent,
                        offset,
                        channels,
                        first_channel: channel_count,
                        end_site: false,
                    });
                    channel_count += count;
                    stack.push(Some(joints.len() - 1));
                }
                "END" => {
                    let parent = stack
                        .last()
                        .copied()
                        .flatten()
                        .ok_or_else(|| ls.err(n, "End Site outside of a joint"))?;
                    let (bn, b) = ls.expect("`{`")?;
                    if b != "{" {
                        return Err(
                            ls.err(bn, format!("expected `{{` after End Site, found `{b}`"))
                        );
                    }
                    let (on, o) = ls.expect("OFFSET")?;
                    let offset = parse_offset(&ls, on, o)?;
                    let name = format!("{}.end", joints[parent].name);
                    joints.push(BvhJoint {
                        name,
                        parent: Some(parent),
                        offset,
                        channels: vec![],
                        first_channel: channel_count,
                        end_site: true,
                    });
                    stack.push(None);
                }
                "}" => {
                    if stack.pop().is_none() {
                        return Err(ls.err(n, "unbalanced `}`"));
                    }
                }
                "MOTION" => {
                    if !stack.is_empty() {
                        return Err(ls.err(n, "MOTION before the hierarchy's braces are closed"));
                    }
                    break;
                }
                _ => return Err(ls.err(n, format!("unexpected `{line}` in HIERARCHY"))),
            }
        }
        if joints.iter().all(|j| j.end_site) {
            return Err(ls.err(1, "the hierarchy has no joints"));
        }
        let (fl, f) = ls.expect("`Frames: n`")?;
        let frames: usize = f
            .strip_prefix("Frames:")
            .or_else(|| f.strip_prefix("Frames"))
            .and_then(|r| r.trim().parse().ok())
            .ok_or_else(|| ls.err(fl, format!("expected `Frames: n`, found `{f}`")))?;
        let (tl, t) = ls.expect("`Frame Time: s`")?;
        let ft = t
            .strip_prefix("Frame Time:")
            .ok_or_else(|| ls.err(tl, format!("expected `Frame Time: s`, found `{t}`")))?;
        let frame_time = parse_f64(&ls, tl, ft.trim(), "Frame Time")?;
        if frame_time <= 0.0 {
            return Err(ls.err(
                tl,
                format!("Frame Time must be positive, found {frame_time}"),
            ));
        }
        // Slower than one frame a second is not motion capture, and a huge frame time would make any
        // resampling allocate the take's whole duration at the target rate.
        if frame_time > MAX_FRAME_TIME_S {
            return Err(ls.err(
                tl,
                format!(
                    "Frame Time must be at most {MAX_FRAME_TIME_S} s (1 fps), found {frame_time}"
                ),
            ));
        }
        // The header's count is a claim: reserve no more than the text can hold (each value takes at
        // least two bytes), so a forged `Frames:` becomes the truncation error below, not an allocation.
        let room = text.len() / (2 * channel_count.max(1)) + 1;
        let mut values = Vec::with_capacity(frames.min(room).saturating_mul(channel_count));
        for k in 0..frames {
            let (ln, l) = ls.next().ok_or_else(|| {
                ls.err(
                    ls.last_line(),
                    format!("truncated: the header declares {frames} frames but only {k} follow"),
                )
            })?;
            let before = values.len();
            for tok in l.split_whitespace() {
                values.push(parse_f64(&ls, ln, tok, &format!("frame {k}"))?);
            }
            let got = values.len() - before;
            if got != channel_count {
                return Err(ls.err(
                    ln,
                    format!(
                        "frame {k} has {got} values, the hierarchy has {channel_count} channels"
                    ),
                ));
            }
        }
        if let Some((ln, _)) = ls.next() {
            return Err(ls.err(
                ln,
                format!("more frame lines than the {frames} the header declares"),
            ));
        }
        Ok(Self {
            joints,
            frame_time,
            values,
            channel_count,
        })
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.values
            .len()
            .checked_div(self.channel_count)
            .unwrap_or(0)
    }

    /// Writes the file as BVH text (round-trips through [`Bvh::parse`]).
    pub fn to_text(&self) -> String {
        let mut s = String::from("HIERARCHY\n");
        let children = |p: usize| {
            self.joints
                .iter()
                .enumerate()
                .filter(move |(_, j)| j.parent == Some(p))
                .map(|(i, _)| i)
        };
        fn write_joint(
            b: &Bvh,
            s: &mut String,
            i: usize,
            depth: usize,
            children: &dyn Fn(usize) -> Vec<usize>,
        ) {
            let ind = "  ".repeat(depth);
            let j = &b.joints[i];
            let o = j.offset;
            if j.end_site {
                let _ = writeln!(
                    s,
                    "{ind}End Site\n{ind}{{\n{ind}  OFFSET {} {} {}\n{ind}}}",
                    o.x, o.y, o.z
                );
                return;
            }
            let kw = if j.parent.is_none() { "ROOT" } else { "JOINT" };
            let _ = writeln!(
                s,
                "{ind}{kw} {}\n{ind}{{\n{ind}  OFFSET {} {} {}",
                j.name, o.x, o.y, o.z
            );
            let chans: Vec<&str> = j.channels.iter().map(|c| c.name()).collect();
            let _ = writeln!(s, "{ind}  CHANNELS {} {}", chans.len(), chans.join(" "));
            for c in children(i) {
                write_joint(b, s, c, depth + 1, children);
            }
            let _ = writeln!(s, "{ind}}}");
        }
        let ch = |p: usize| children(p).collect::<Vec<_>>();
        for (i, j) in self.joints.iter().enumerate() {
            if j.parent.is_none() {
                write_joint(self, &mut s, i, 0, &ch);
            }
        }
        let _ = writeln!(
            s,
            "MOTION\nFrames: {}\nFrame Time: {}",
            self.frame_count(),
            self.frame_time
        );
        for f in 0..self.frame_count() {
            let row = &self.values[f * self.channel_count..(f + 1) * self.channel_count];
            let mut first = true;
            for v in row {
                if !first {
                    s.push(' ');
                }
                first = false;
                // Shortest representation that parses back to the same f64.
                let _ = write!(s, "{v}");
            }
            s.push('\n');
        }
        s
    }

    /// Writes the file to disk.
    pub fn write(&self, path: &Path) -> Result<(), MotionError> {
        std::fs::write(path, self.to_text()).map_err(|e| MotionError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }

    /// Local rotation and translation of every joint at every frame (file units, radians inside quaternions).
    pub fn local_poses(&self) -> Vec<LocalPose> {
        let n = self.joints.len();
        let frames = self.frame_count();
        // Decide once per joint whether position channels replace the offset or add to it (see module docs).
        let additive: Vec<bool> = self
            .joints
            .iter()
            .map(|j| {
                let pos: Vec<usize> = j
                    .channels
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.is_position())
                    .map(|(k, _)| j.first_channel + k)
                    .collect();
                if pos.is_empty() || j.offset.length() == 0.0 {
                    return false;
                }
                (0..frames).all(|f| {
                    pos.iter()
                        .all(|&c| self.values[f * self.channel_count + c].abs() < 1e-9)
                })
            })
            .collect();
        (0..frames)
            .map(|f| {
                let row = &self.values[f * self.channel_count..(f + 1) * self.channel_count];
                let mut rotations = Vec::with_capacity(n);
                let mut translations = Vec::with_capacity(n);
                for (ji, j) in self.joints.iter().enumerate() {
                    let mut q = DQuat::IDENTITY;
                    let mut t = j.offset;
                    let mut has_pos = false;
                    let mut pos = DVec3::ZERO;
                    for (k, ch) in j.channels.iter().enumerate() {
                        let v = row[j.first_channel + k];
                        match ch {
                            Channel::Xposition => {
                                pos.x = v;
                                has_pos = true;
                            }
                            Channel::Yposition => {
                                pos.y = v;
                                has_pos = true;
                            }
                            Channel::Zposition => {
                                pos.z = v;
                                has_pos = true;
                            }
                            Channel::Xrotation => q *= DQuat::from_rotation_x(v.to_radians()),
                            Channel::Yrotation => q *= DQuat::from_rotation_y(v.to_radians()),
                            Channel::Zrotation => q *= DQuat::from_rotation_z(v.to_radians()),
                        }
                    }
                    if has_pos {
                        // A joint with only some position channels keeps the offset on the others.
                        let mut p = j.offset;
                        for ch in &j.channels {
                            match ch {
                                Channel::Xposition => p.x = pos.x,
                                Channel::Yposition => p.y = pos.y,
                                Channel::Zposition => p.z = pos.z,
                                _ => {}
                            }
                        }
                        t = if additive[ji] { j.offset + pos } else { p };
                    }
                    rotations.push(q);
                    translations.push(t);
                }
                LocalPose {
                    rotations,
                    translations,
                }
            })
            .collect()
    }
}

/// World positions of every joint of `joints` for one local pose (forward kinematics).
pub fn forward_kinematics(joints: &[BvhJoint], pose: &LocalPose, out: &mut Vec<DVec3>) {
    out.clear();
    let mut world_rot: Vec<DQuat> = Vec::with_capacity(joints.len());
    for (i, j) in joints.iter().enumerate() {
        let (r, p) = match j.parent {
            None => (pose.rotations[i], pose.translations[i]),
            Some(p) => (
                world_rot[p] * pose.rotations[i],
                out[p] + world_rot[p] * pose.translations[i],
            ),
        };
        world_rot.push(r.normalize());
        out.push(p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = "HIERARCHY\r\nROOT Hips\r\n{\r\n\tOFFSET 0 0 0\r\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\r\n\tJOINT Left Leg\r\n\t{\r\n\t\tOFFSET 10 0 0\r\n\t\tCHANNELS 3 Xrotation Yrotation Zrotation\r\n\t\tEnd Site\r\n\t\t{\r\n\t\t\tOFFSET 0 -40 0\r\n\t\t}\r\n\t}\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.0333333\r\n1 90 0 0 0 0 0 0 0\r\n1 90 0 0 0 90 90 0 0\r\n";

    #[test]
    fn parses_crlf_tabs_spaces_in_names_and_end_sites() {
        let b = Bvh::parse(SAMPLE, "sample").unwrap();
        assert_eq!(b.joints.len(), 3);
        assert_eq!(b.joints[1].name, "Left Leg");
        assert_eq!(b.joints[2].name, "Left Leg.end");
        assert!(b.joints[2].end_site);
        assert_eq!(b.frame_count(), 2);
        assert_eq!(b.channel_count, 9);
    }

    #[test]
    fn forward_kinematics_applies_rotation_orders() {
        let b = Bvh::parse(SAMPLE, "sample").unwrap();
        let poses = b.local_poses();
        let mut out = Vec::new();
        forward_kinematics(&b.joints, &poses[0], &mut out);
        assert!(
            (out[2] - DVec3::new(11.0, 50.0, 0.0)).length() < 1e-9,
            "{:?}",
            out[2]
        );
        // Frame 1: root yaw 90° about Y turns the +X leg offset to -Z; leg X-rotation 90° turns (0,-40,0) to (0,0,-40)
        // in the leg frame, which the root's yaw maps to (-40,0,0).
        forward_kinematics(&b.joints, &poses[1], &mut out);
        assert!(
            (out[1] - DVec3::new(1.0, 90.0, -10.0)).length() < 1e-9,
            "{:?}",
            out[1]
        );
        assert!(
            (out[2] - DVec3::new(-39.0, 90.0, -10.0)).length() < 1e-9,
            "{:?}",
            out[2]
        );
    }

    #[test]
    fn round_trips_through_the_writer() {
        let b = Bvh::parse(SAMPLE, "sample").unwrap();
        let again = Bvh::parse(&b.to_text(), "written").unwrap();
        assert_eq!(b, again);
    }

    fn err_of(text: &str) -> String {
        Bvh::parse(text, "bad.bvh").unwrap_err().to_string()
    }

    #[test]
    fn malformed_files_name_file_and_line() {
        let truncated = SAMPLE.replace("1 90 0 0 0 90 90 0 0\r\n", "");
        assert!(
            err_of(&truncated).contains("truncated"),
            "{}",
            err_of(&truncated)
        );
        let wrong = SAMPLE.replace("1 90 0 0 0 90 90 0 0", "1 90 0 0 0 90 90 0");
        let e = err_of(&wrong);
        assert!(
            e.starts_with("bad.bvh:20:") && e.contains("8 values"),
            "{e}"
        );
        let nan = SAMPLE.replace("1 90 0 0 0 90 90 0 0", "1 90 NaN 0 0 90 90 0 0");
        assert!(
            err_of(&nan).contains("bad.bvh:20:") && err_of(&nan).contains("finite"),
            "{}",
            err_of(&nan)
        );
        let word = SAMPLE.replace("1 90 0 0 0 90 90 0 0", "1 90 abc 0 0 90 90 0 0");
        assert!(err_of(&word).contains("`abc` is not a number"));
        let zero = SAMPLE.replace("Frame Time: 0.0333333", "Frame Time: 0");
        assert!(err_of(&zero).contains("bad.bvh:18:") && err_of(&zero).contains("positive"));
        for slow in ["1e300", "100000", "1.5"] {
            let e =
                err_of(&SAMPLE.replace("Frame Time: 0.0333333", &format!("Frame Time: {slow}")));
            assert!(
                e.contains("bad.bvh:18:") && e.contains("at most 1 s"),
                "{slow}: {e}"
            );
        }
        // A forged frame count is a truncation error at the last line, never an allocation or a panic.
        for frames in [
            "1000000000000000000",
            "18446744073709551615",
            "100000000000",
        ] {
            let e = err_of(&SAMPLE.replace("Frames: 2", &format!("Frames: {frames}")));
            assert!(
                e.contains("bad.bvh:20:") && e.contains("truncated"),
                "{frames}: {e}"
            );
        }
        let e = err_of(&SAMPLE.replace("Frames: 2", "Frames: 99999999999999999999999"));
        assert!(e.contains("bad.bvh:17:") && e.contains("Frames: n"), "{e}");
        let no_motion: String = SAMPLE.split("MOTION").next().unwrap().to_string();
        assert!(err_of(&no_motion).contains("file ends early"));
        assert!(err_of("hello").contains("not a BVH file"));
        assert!(err_of("").contains("file ends early"));
        let chans = SAMPLE.replace(
            "CHANNELS 3 Xrotation Yrotation Zrotation",
            "CHANNELS 4 Xrotation Yrotation Zrotation",
        );
        assert!(err_of(&chans).contains("declares 4 channels but lists 3"));
    }
}
