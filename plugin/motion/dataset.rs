//! Training datasets: a tree of BVH files → one `.npz` that Python reads with numpy alone.
//!
//! # Format (`np.load(path)`, no pickle needed)
//!
//! | array | dtype | shape | meaning |
//! |---|---|---|---|
//! | `joints` | `<f4` | (N, K, 3) | node positions of all clips, concatenated; metres, Y up, floor y = 0 |
//! | `clip_start` | `<i8` | (C,) | first row of each clip in `joints` |
//! | `clip_frames` | `<i8` | (C,) | frames of each clip |
//! | `clip_name` | `<U…` | (C,) | file stem |
//! | `clip_source` | `<U…` | (C,) | path relative to the `--motion` directory |
//! | `clip_split` | `<U5` | (C,) | `train` or `val` |
//! | `clip_family` | `<U…` | (C,) | recognised skeleton family (e.g. `bandai-namco`, `cmu-daz`) |
//! | `joint_names` | `<U…` | (K,) | the nodes' names |
//! | `parents` | `<i8` | (K,) | each node's parent (−1 for a root, and for every site of a sensor layout) |
//! | `nodes` | `<U…` | (1,) | what the nodes are: `smpl24` (the SMPL-24 joints, K = 24) or a sensor layout's name (its sites, in the layout's order) |
//! | `fps` | `<f8` | () | frame rate of every clip |
//!
//! Human motion ([`build_dataset`]) is SMPL-24; an animal's ([`build_dataset_of`] with the sites of a
//! `quadruped` layout) keeps only its sensor sites, since no one skeleton fits every animal.
//!
//! The split is by file: files are ordered by a hash of (seed, relative path) and the first
//! `round(val × files)` go to `val`. A file's split therefore depends only on its path and the seed.

use super::MotionError;
use super::clip::{ClipOptions, load_clip};
use crate::skeleton::{SMPL24_NAMES, SMPL24_PARENTS};
use glam::DVec3;
use std::io::Write;
use std::path::{Path, PathBuf};

/// All `.bvh` files under `dir` (recursively, case-insensitive extension), sorted. A file path is returned as is.
pub fn find_bvh_files(path: &Path) -> Result<Vec<PathBuf>, MotionError> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    if !path.is_dir() {
        return Err(MotionError::Io {
            path: path.display().to_string(),
            message: "no such file or directory".into(),
        });
    }
    let mut out = Vec::new();
    // Every directory and file is taken once by its canonical path, so a link back up the tree (or two
    // links to one place) neither loops nor counts a take twice.
    let mut seen_dirs = std::collections::HashSet::new();
    let mut seen_files = std::collections::HashSet::new();
    let mut stack = vec![path.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(canonical) = d.canonicalize() else {
            continue; // a dangling link
        };
        if !seen_dirs.insert(canonical) {
            continue;
        }
        let entries = std::fs::read_dir(&d).map_err(|e| MotionError::Io {
            path: d.display().to_string(),
            message: e.to_string(),
        })?;
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("bvh"))
                && p.canonicalize().is_ok_and(|c| seen_files.insert(c))
            {
                out.push(p);
            }
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(MotionError::Invalid(format!(
            "{}: no .bvh files found",
            path.display()
        )));
    }
    Ok(out)
}

/// FNV-1a, for a split that does not depend on the Rust version's hasher.
fn fnv1a(seed: u64, s: &str) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64 ^ seed.wrapping_mul(0x100_0000_01b3);
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// The paths of `files` (found below `motion` by [`find_bvh_files`]) relative to `motion`, or to its folder
/// for one file: what [`split_files`] hashes, so `dataset build` and `eval --only-split` select the same
/// files.
pub fn relative_paths(motion: &Path, files: &[PathBuf]) -> Vec<String> {
    let base = if motion.is_dir() {
        motion.to_path_buf()
    } else {
        motion.parent().map(Path::to_path_buf).unwrap_or_default()
    };
    files
        .iter()
        .map(|f| f.strip_prefix(&base).unwrap_or(f).display().to_string())
        .collect()
}

/// Which of `rel_paths` go to validation (by the documented hash rule).
pub fn split_files(rel_paths: &[String], val_fraction: f64, seed: u64) -> Vec<bool> {
    let mut order: Vec<usize> = (0..rel_paths.len()).collect();
    order.sort_by_key(|&i| (fnv1a(seed, &rel_paths[i]), i));
    let n_val = (val_fraction.clamp(0.0, 1.0) * rel_paths.len() as f64).round() as usize;
    let mut val = vec![false; rel_paths.len()];
    for &i in order.iter().take(n_val) {
        val[i] = true;
    }
    val
}

/// What [`build_dataset`] did.
#[derive(Debug, Default)]
pub struct DatasetSummary {
    /// Clips written.
    pub clips: usize,
    /// Frames written.
    pub frames: usize,
    /// Clips in the validation split.
    pub val_clips: usize,
    /// Files that failed, with their errors.
    pub skipped: Vec<String>,
}

/// The nodes every frame of a dataset holds (the `nodes`, `joint_names` and `parents` arrays).
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetNodes {
    /// `smpl24`, or the name of the sensor layout whose sites these are.
    pub kind: String,
    /// One name per node.
    pub names: Vec<String>,
    /// Each node's parent, −1 for none.
    pub parents: Vec<i64>,
}

impl DatasetNodes {
    /// The SMPL-24 joints (human motion).
    pub fn smpl24() -> Self {
        Self {
            kind: "smpl24".into(),
            names: SMPL24_NAMES.iter().map(|s| s.to_string()).collect(),
            parents: SMPL24_PARENTS.iter().map(|&p| p as i64).collect(),
        }
    }

    /// The sites of the sensor layout `kind`, named `names` (no parents: sites are not a skeleton).
    pub fn sites(kind: &str, names: Vec<String>) -> Self {
        let parents = vec![-1; names.len()];
        Self {
            kind: kind.into(),
            names,
            parents,
        }
    }
}

/// One file converted for a dataset.
#[derive(Clone, Debug)]
pub struct DatasetClip {
    /// The clip's name (file stem).
    pub name: String,
    /// The recognised skeleton family, or empty.
    pub family: String,
    /// Node positions, frame-major, as many per frame as the dataset's [`DatasetNodes`].
    pub positions: Vec<DVec3>,
}

/// Converts every BVH under `motion` into one `.npz` of SMPL-24 joints at `out`. Bad files are skipped and
/// reported.
pub fn build_dataset(
    motion: &Path,
    out: &Path,
    opts: &ClipOptions,
    val_fraction: f64,
    seed: u64,
    progress: impl FnMut(usize, usize),
) -> Result<DatasetSummary, MotionError> {
    let convert = |f: &Path| {
        load_clip(f, opts).map(|clip| DatasetClip {
            family: clip
                .notes
                .first()
                .and_then(|n| n.strip_prefix("skeleton family: "))
                .unwrap_or("")
                .to_string(),
            name: clip.name,
            positions: clip.joints,
        })
    };
    let fps = opts.fps.unwrap_or(f64::NAN);
    let nodes = DatasetNodes::smpl24();
    build_dataset_of(
        motion,
        out,
        &nodes,
        fps,
        val_fraction,
        seed,
        convert,
        progress,
    )
}

/// Converts every BVH under `motion` into one `.npz` at `out` with `convert`, which turns a file into the
/// positions of `nodes` (at `fps`). A file `convert` fails on, or one whose frames do not hold the nodes, is
/// skipped and reported. The split is by file, as [`split_files`] gives it.
#[allow(clippy::too_many_arguments)]
pub fn build_dataset_of(
    motion: &Path,
    out: &Path,
    nodes: &DatasetNodes,
    fps: f64,
    val_fraction: f64,
    seed: u64,
    mut convert: impl FnMut(&Path) -> Result<DatasetClip, MotionError>,
    mut progress: impl FnMut(usize, usize),
) -> Result<DatasetSummary, MotionError> {
    let files = find_bvh_files(motion)?;
    let rel = relative_paths(motion, &files);
    let val = split_files(&rel, val_fraction, seed);
    let per_frame = nodes.names.len();
    let mut summary = DatasetSummary::default();
    let mut joints: Vec<f32> = Vec::new();
    let (mut starts, mut counts, mut names, mut sources, mut splits, mut families) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for (k, f) in files.iter().enumerate() {
        progress(k, files.len());
        let clip = match convert(f) {
            Ok(clip) if per_frame > 0 && clip.positions.len() % per_frame == 0 => clip,
            Ok(clip) => {
                summary.skipped.push(format!(
                    "{}: {} positions are not whole frames of {per_frame} nodes",
                    f.display(),
                    clip.positions.len()
                ));
                continue;
            }
            Err(e) => {
                summary.skipped.push(e.to_string());
                continue;
            }
        };
        let frames = clip.positions.len() / per_frame;
        starts.push((joints.len() / (3 * per_frame)) as i64);
        counts.push(frames as i64);
        joints.extend(
            clip.positions
                .iter()
                .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]),
        );
        names.push(clip.name);
        sources.push(rel[k].clone());
        splits.push(if val[k] { "val" } else { "train" }.to_string());
        families.push(clip.family);
        summary.clips += 1;
        summary.frames += frames;
        summary.val_clips += val[k] as usize;
    }
    progress(files.len(), files.len());
    if summary.clips == 0 {
        return Err(MotionError::Invalid(format!(
            "{}: none of the {} BVH files could be converted",
            motion.display(),
            files.len()
        )));
    }
    let le_i64 = |v: &[i64]| v.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<_>>();
    let mut npz = NpzWriter::default();
    npz.add(
        "joints",
        "<f4",
        &[summary.frames, per_frame, 3],
        &joints
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<_>>(),
    );
    npz.add("clip_start", "<i8", &[starts.len()], &le_i64(&starts));
    npz.add("clip_frames", "<i8", &[counts.len()], &le_i64(&counts));
    npz.add_strings("clip_name", &names);
    npz.add_strings("clip_source", &sources);
    npz.add_strings("clip_split", &splits);
    npz.add_strings("clip_family", &families);
    npz.add_strings("joint_names", &nodes.names);
    npz.add("parents", "<i8", &[per_frame], &le_i64(&nodes.parents));
    npz.add_strings("nodes", std::slice::from_ref(&nodes.kind));
    npz.add("fps", "<f8", &[], &fps.to_le_bytes());
    let bytes = npz
        .finish()
        .map_err(|m| MotionError::Invalid(format!("{}: {m}", out.display())))?;
    let mut file = std::fs::File::create(out).map_err(|e| MotionError::Io {
        path: out.display().to_string(),
        message: e.to_string(),
    })?;
    file.write_all(&bytes).map_err(|e| MotionError::Io {
        path: out.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(summary)
}

/// A minimal `.npz` writer: NPY v1.0 arrays in an uncompressed ZIP archive.
#[derive(Default)]
pub struct NpzWriter {
    entries: Vec<(String, Vec<u8>)>,
}

impl NpzWriter {
    /// Adds an array with a numpy dtype string, shape and raw little-endian data.
    pub fn add(&mut self, name: &str, dtype: &str, shape: &[usize], data: &[u8]) {
        let shape_s = match shape.len() {
            0 => "()".to_string(),
            1 => format!("({},)", shape[0]),
            _ => format!(
                "({})",
                shape
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut header =
            format!("{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape_s}, }}");
        // Magic (6) + version (2) + length (2) + header, padded with spaces to a multiple of 64, ending in \n.
        let total = 10 + header.len() + 1;
        header.push_str(&" ".repeat((64 - total % 64) % 64));
        header.push('\n');
        let mut npy = Vec::with_capacity(10 + header.len() + data.len());
        npy.extend_from_slice(b"\x93NUMPY\x01\x00");
        npy.extend_from_slice(&(header.len() as u16).to_le_bytes());
        npy.extend_from_slice(header.as_bytes());
        npy.extend_from_slice(data);
        self.entries.push((format!("{name}.npy"), npy));
    }

    /// Adds a 1-D array of fixed-width unicode strings (`<U n`, UTF-32 LE).
    pub fn add_strings(&mut self, name: &str, values: &[String]) {
        let width = values
            .iter()
            .map(|s| s.chars().count())
            .max()
            .unwrap_or(0)
            .max(1);
        let mut data = Vec::with_capacity(values.len() * width * 4);
        for v in values {
            let mut n = 0;
            for c in v.chars() {
                data.extend_from_slice(&(c as u32).to_le_bytes());
                n += 1;
            }
            data.extend(std::iter::repeat_n(0u8, (width - n) * 4));
        }
        self.add(name, &format!("<U{width}"), &[values.len()], &data);
    }

    /// The archive's bytes. Fails beyond the 4 GiB limit of a ZIP without ZIP64.
    pub fn finish(self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        let mut central = Vec::new();
        for (name, data) in &self.entries {
            if data.len() > u32::MAX as usize || out.len() > u32::MAX as usize {
                return Err("dataset larger than 4 GiB: split it into several files".into());
            }
            let crc = crc32(data);
            let offset = out.len() as u32;
            let header = |sig: u32, central: bool| {
                let mut h = Vec::new();
                h.extend_from_slice(&sig.to_le_bytes());
                if central {
                    h.extend_from_slice(&20u16.to_le_bytes()); // version made by
                }
                h.extend_from_slice(&20u16.to_le_bytes()); // version needed
                h.extend_from_slice(&0u16.to_le_bytes()); // flags
                h.extend_from_slice(&0u16.to_le_bytes()); // method: stored
                h.extend_from_slice(&0u16.to_le_bytes()); // time
                h.extend_from_slice(&0x21u16.to_le_bytes()); // date 1980-01-01
                h.extend_from_slice(&crc.to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(name.len() as u16).to_le_bytes());
                h.extend_from_slice(&0u16.to_le_bytes()); // extra length
                if central {
                    h.extend_from_slice(&0u16.to_le_bytes()); // comment length
                    h.extend_from_slice(&0u16.to_le_bytes()); // disk number
                    h.extend_from_slice(&0u16.to_le_bytes()); // internal attributes
                    h.extend_from_slice(&0u32.to_le_bytes()); // external attributes
                    h.extend_from_slice(&offset.to_le_bytes());
                }
                h.extend_from_slice(name.as_bytes());
                h
            };
            out.extend(header(0x0403_4b50, false));
            out.extend_from_slice(data);
            central.extend(header(0x0201_4b50, true));
        }
        let cd_offset = out.len() as u32;
        let cd_len = central.len() as u32;
        out.extend(central);
        out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out.extend_from_slice(&(self.entries.len() as u16).to_le_bytes());
        out.extend_from_slice(&(self.entries.len() as u16).to_le_bytes());
        out.extend_from_slice(&cd_len.to_le_bytes());
        out.extend_from_slice(&cd_offset.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        Ok(out)
    }
}

/// CRC-32 (IEEE 802.3, as ZIP uses).
pub fn crc32(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c = table[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    c ^ 0xFFFF_FFFF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_are_followed_once_and_never_loop() {
        let dir = tempfile::tempdir().unwrap();
        let take = dir.path().join("takes");
        std::fs::create_dir(&take).unwrap();
        std::fs::write(take.join("walk.bvh"), "").unwrap();
        // A link back up the tree, a second link to the same directory, and one to the same file.
        std::os::unix::fs::symlink(dir.path(), take.join("up")).unwrap();
        std::os::unix::fs::symlink(&take, dir.path().join("again")).unwrap();
        std::os::unix::fs::symlink(take.join("walk.bvh"), dir.path().join("same.bvh")).unwrap();
        std::os::unix::fs::symlink(dir.path().join("gone"), dir.path().join("dangling")).unwrap();
        let found = find_bvh_files(dir.path()).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
    }

    #[test]
    fn a_dataset_of_sites_skips_files_whose_frames_do_not_hold_them() {
        let dir = tempfile::tempdir().unwrap();
        for f in ["a.bvh", "b.bvh", "c.bvh"] {
            std::fs::write(dir.path().join(f), "").unwrap();
        }
        let names: Vec<String> = (0..6).map(|k| format!("s{k}")).collect();
        let nodes = DatasetNodes::sites("quadruped", names);
        let out = dir.path().join("d.npz");
        let convert = |f: &Path| {
            let name = f.file_stem().unwrap().to_string_lossy().to_string();
            let n = match name.as_str() {
                "a" => 12,
                "b" => 7,
                _ => return Err(MotionError::Invalid(format!("{}: unreadable", f.display()))),
            };
            Ok(DatasetClip {
                name,
                family: String::new(),
                positions: vec![DVec3::ONE; n],
            })
        };
        let summary =
            build_dataset_of(dir.path(), &out, &nodes, 30.0, 0.0, 0, convert, |_, _| {}).unwrap();
        assert_eq!((summary.clips, summary.frames), (1, 2));
        assert_eq!(summary.skipped.len(), 2, "{:?}", summary.skipped);
        assert!(summary.skipped[0].contains("b.bvh") && summary.skipped[0].contains("6 nodes"));
        assert!(summary.skipped[1].contains("c.bvh: unreadable"));
        let bytes = std::fs::read(&out).unwrap();
        let header = String::from_utf8_lossy(&bytes);
        assert!(header.contains("'shape': (2, 6, 3)") && header.contains("nodes.npy"));
    }

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn npy_headers_are_aligned_and_split_is_stable() {
        let mut w = NpzWriter::default();
        w.add("x", "<f8", &[2], &[0u8; 16]);
        let npy = &w.entries[0].1;
        let hl = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        assert_eq!(npy[10 + hl - 1], b'\n');
        let paths: Vec<String> = (0..100).map(|i| format!("d/f{i}.bvh")).collect();
        let a = split_files(&paths, 0.1, 7);
        assert_eq!(a.iter().filter(|v| **v).count(), 10);
        assert_eq!(a, split_files(&paths, 0.1, 7));
        assert_ne!(a, split_files(&paths, 0.1, 8));
    }
}
