//! Evaluation metrics, as defined in `docs/metrics.md`.
//!
//! Positions are metres, frame-major (`p[f * joints + j]`); results are in metres (or m/s³, m/s) and the
//! callers convert for reports. Each function takes the joint subset it averages over, so a solver that
//! reconstructs only some joints is measured on what it produced.
//!
//! - PE: mean ‖p̂ⱼ − pⱼ‖ after moving p̂ so its root sits on the true root, per frame.
//! - EEE: PE over the end-effectors.
//! - GTE: mean ‖p̂_root − p_root‖, no alignment.
//! - GSE: mean over frames of the mean over pairs i < j of |‖p̂ᵢ − p̂ⱼ‖ − ‖pᵢ − pⱼ‖|.
//! - jerk: mean ‖p(t+3) − 3p(t+2) + 3p(t+1) − p(t)‖·fps³ over joints and t, global motion kept; AJE is the
//!   absolute difference of the predicted and true mean jerks.
//! - foot contact: a foot is in contact when its ankle and foot joints both move slower than 0.2 m/s and lie
//!   within 0.1 m of the floor; accuracy is the share of (frame, foot) where prediction and truth agree.
//! - foot skate: mean horizontal speed of the predicted foot over frames where the true foot is in contact.
//! - CEV(3) and TIS: Euclidean-ness of a PWD matrix.

use crate::linalg::symmetric_eigen;
use crate::skeleton::smpl;
use glam::DVec3;

/// A frame-major block of joint positions.
#[derive(Clone, Copy, Debug)]
pub struct Track<'a> {
    /// Positions, `frames × joints`.
    pub positions: &'a [DVec3],
    /// Joints per frame.
    pub joints: usize,
}

impl<'a> Track<'a> {
    /// Wraps a frame-major slice.
    pub fn new(positions: &'a [DVec3], joints: usize) -> Self {
        assert!(
            joints > 0 && positions.len().is_multiple_of(joints),
            "track length is not a multiple of the joint count"
        );
        Self { positions, joints }
    }
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.positions.len() / self.joints
    }
    /// Joint `j` at frame `f`.
    pub fn at(&self, f: usize, j: usize) -> DVec3 {
        self.positions[f * self.joints + j]
    }
}

fn mean(sum: f64, n: usize) -> f64 {
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

/// Positional error over `joints` after root alignment.
pub fn pe(pred: Track, truth: Track, joints: &[usize], root: usize) -> f64 {
    let mut s = 0.0;
    for f in 0..truth.frames() {
        let shift = truth.at(f, root) - pred.at(f, root);
        for &j in joints {
            s += (pred.at(f, j) + shift - truth.at(f, j)).length();
        }
    }
    mean(s, truth.frames() * joints.len())
}

/// Global translation error of the root.
pub fn gte(pred: Track, truth: Track, root: usize) -> f64 {
    let s: f64 = (0..truth.frames())
        .map(|f| (pred.at(f, root) - truth.at(f, root)).length())
        .sum();
    mean(s, truth.frames())
}

/// Geometric structure error over the pairs of `joints`.
pub fn gse(pred: Track, truth: Track, joints: &[usize]) -> f64 {
    let mut s = 0.0;
    for f in 0..truth.frames() {
        let mut fs = 0.0;
        let mut n = 0;
        for (a, &i) in joints.iter().enumerate() {
            for &j in &joints[a + 1..] {
                fs += ((pred.at(f, i) - pred.at(f, j)).length()
                    - (truth.at(f, i) - truth.at(f, j)).length())
                .abs();
                n += 1;
            }
        }
        s += mean(fs, n);
    }
    mean(s, truth.frames())
}

/// Mean jerk magnitude (m/s³) over `joints`; `None` with fewer than four frames.
pub fn jerk(track: Track, joints: &[usize], fps: f64) -> Option<f64> {
    let n = track.frames();
    if n < 4 || joints.is_empty() {
        return None;
    }
    let mut s = 0.0;
    for f in 0..n - 3 {
        for &j in joints {
            let d = track.at(f + 3, j) - 3.0 * track.at(f + 2, j) + 3.0 * track.at(f + 1, j)
                - track.at(f, j);
            s += d.length();
        }
    }
    Some(s / ((n - 3) * joints.len()) as f64 * fps.powi(3))
}

fn speed(track: Track, f: usize, j: usize, fps: f64) -> f64 {
    let n = track.frames();
    if n < 2 {
        return 0.0;
    }
    let (a, b) = if f + 1 < n { (f, f + 1) } else { (f - 1, f) };
    (track.at(b, j) - track.at(a, j)).length() * fps
}

/// Contact state of the left and right foot of an SMPL-24 track at frame `f`.
pub fn foot_contacts(track: Track, f: usize, fps: f64) -> [bool; 2] {
    let c = |ankle: usize, foot: usize| {
        speed(track, f, ankle, fps) < 0.2
            && speed(track, f, foot, fps) < 0.2
            && track.at(f, ankle).y < 0.1
            && track.at(f, foot).y < 0.1
    };
    [
        c(smpl::L_ANKLE, smpl::L_FOOT),
        c(smpl::R_ANKLE, smpl::R_FOOT),
    ]
}

/// Foot contact accuracy of SMPL-24 tracks (both feet).
pub fn foot_contact_accuracy(pred: Track, truth: Track, fps: f64) -> f64 {
    let n = truth.frames();
    let mut agree = 0;
    for f in 0..n {
        let (p, t) = (foot_contacts(pred, f, fps), foot_contacts(truth, f, fps));
        agree += (p[0] == t[0]) as usize + (p[1] == t[1]) as usize;
    }
    mean(agree as f64, 2 * n)
}

/// Foot skate (m/s): mean horizontal speed of the predicted foot joints over the frames where the true
/// foot is in contact. `None` when the truth never touches the floor.
pub fn foot_skate(pred: Track, truth: Track, fps: f64) -> Option<f64> {
    let n = truth.frames();
    let mut s = 0.0;
    let mut k = 0;
    for f in 0..n.saturating_sub(1) {
        let t = foot_contacts(truth, f, fps);
        for (side, foot) in [(0, smpl::L_FOOT), (1, smpl::R_FOOT)] {
            if t[side] {
                let d = pred.at(f + 1, foot) - pred.at(f, foot);
                s += DVec3::new(d.x, 0.0, d.z).length() * fps;
                k += 1;
            }
        }
    }
    (k > 0).then(|| s / k as f64)
}

/// CEV(3) of an `n × n` distance matrix: share of the Gram matrix's absolute eigenvalue mass in the top three.
pub fn cev3(d: &[f64], n: usize) -> f64 {
    let sq: Vec<f64> = d.iter().map(|x| x * x).collect();
    let row: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| sq[i * n + j]).sum::<f64>() / n as f64)
        .collect();
    let all = row.iter().sum::<f64>() / n as f64;
    let b: Vec<f64> = (0..n * n)
        .map(|k| -0.5 * (sq[k] - row[k / n] - row[k % n] + all))
        .collect();
    let (vals, _) = symmetric_eigen(&b, n);
    let total: f64 = vals.iter().map(|v| v.abs()).sum();
    if total == 0.0 {
        return 1.0;
    }
    vals.iter().take(3).sum::<f64>() / total
}

/// TIS of an `n × n` distance matrix: share of ordered triples of distinct indices that satisfy the
/// triangle inequality `Dᵢⱼ + Dⱼₖ ≥ Dᵢₖ`.
pub fn tis(d: &[f64], n: usize) -> f64 {
    let mut ok = 0usize;
    let mut all = 0usize;
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                if i != j && j != k && i != k {
                    all += 1;
                    ok += (d[i * n + j] + d[j * n + k] - d[i * n + k] >= 0.0) as usize;
                }
            }
        }
    }
    mean(ok as f64, all)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(frames: &[Vec<DVec3>]) -> Vec<DVec3> {
        frames.iter().flatten().copied().collect()
    }

    #[test]
    fn pe_ignores_root_translation_and_gte_does_not() {
        let truth = track(&[vec![DVec3::ZERO, DVec3::X], vec![DVec3::ZERO, DVec3::Y]]);
        let shifted: Vec<DVec3> = truth
            .iter()
            .map(|p| *p + DVec3::new(0.0, 0.0, 2.0))
            .collect();
        let (p, t) = (Track::new(&shifted, 2), Track::new(&truth, 2));
        assert!(pe(p, t, &[0, 1], 0).abs() < 1e-12);
        assert!((gte(p, t, 0) - 2.0).abs() < 1e-12);
        assert!(gse(p, t, &[0, 1]).abs() < 1e-12);
        // A joint 0.3 off in one frame and right in the other: PE over that joint = 0.15.
        let mut bent = truth.clone();
        bent[1] += DVec3::new(0.0, 0.3, 0.0);
        assert!((pe(Track::new(&bent, 2), t, &[1], 0) - 0.15).abs() < 1e-12);
        // GSE: the pair's length changes from 1 to √1.09 in frame 0 only.
        assert!(
            (gse(Track::new(&bent, 2), t, &[0, 1]) - (1.09f64.sqrt() - 1.0) / 2.0).abs() < 1e-12
        );
    }

    #[test]
    fn jerk_of_a_cubic_is_six_times_its_leading_coefficient() {
        let fps = 10.0;
        let pts: Vec<DVec3> = (0..20)
            .map(|f| {
                let t = f as f64 / fps;
                DVec3::new(2.0 * t * t * t, 0.0, 0.0)
            })
            .collect();
        let j = jerk(Track::new(&pts, 1), &[0], fps).unwrap();
        assert!((j - 12.0).abs() < 1e-9, "{j}");
        let still = vec![DVec3::ONE; 20];
        assert_eq!(jerk(Track::new(&still, 1), &[0], fps), Some(0.0));
        assert_eq!(jerk(Track::new(&pts[..3], 1), &[0], fps), None);
    }

    fn feet(frames: usize, l: impl Fn(usize) -> DVec3, r: impl Fn(usize) -> DVec3) -> Vec<DVec3> {
        let mut v = vec![DVec3::new(0.0, 1.0, 0.0); frames * 24];
        for f in 0..frames {
            v[f * 24 + smpl::L_ANKLE] = l(f) + DVec3::new(0.0, 0.05, 0.0);
            v[f * 24 + smpl::L_FOOT] = l(f);
            v[f * 24 + smpl::R_ANKLE] = r(f) + DVec3::new(0.0, 0.05, 0.0);
            v[f * 24 + smpl::R_FOOT] = r(f);
        }
        v
    }

    #[test]
    fn contacts_and_skate_on_known_feet() {
        let fps = 30.0;
        // Left foot planted; right foot lifted 0.3 m: truth has one contact per frame.
        let truth = feet(10, |_| DVec3::ZERO, |_| DVec3::new(0.2, 0.3, 0.0));
        // Prediction: left foot slides at 0.06 m/s (still "in contact"), right foot on the floor.
        let pred = feet(
            10,
            |f| DVec3::new(0.002 * f as f64, 0.0, 0.0),
            |_| DVec3::new(0.2, 0.0, 0.0),
        );
        let (p, t) = (Track::new(&pred, 24), Track::new(&truth, 24));
        assert!((foot_contact_accuracy(p, t, fps) - 0.5).abs() < 1e-12);
        assert!((foot_skate(p, t, fps).unwrap() - 0.06).abs() < 1e-9);
        assert!((foot_contact_accuracy(t, t, fps) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn cev_and_tis_on_euclidean_and_broken_matrices() {
        let pts = [DVec3::ZERO, DVec3::X, DVec3::Y, DVec3::Z, DVec3::ONE];
        let n = pts.len();
        let d: Vec<f64> = (0..n * n)
            .map(|k| (pts[k / n] - pts[k % n]).length())
            .collect();
        assert!((cev3(&d, n) - 1.0).abs() < 1e-9);
        assert_eq!(tis(&d, n), 1.0);
        let mut bad = d.clone();
        bad[1] = 5.0; // d(0,1) = 5 > d(0,2) + d(2,1) = 2.41
        bad[n] = 5.0;
        assert!(tis(&bad, n) < 1.0);
        assert!(cev3(&bad, n) < 0.99);
        // Exact TIS: with d01 = d10 = 5, the triples (0,k,1) and (1,k,0) fail for every k with d0k + dk1 < 5.
        let fails = (2..n).filter(|&k| d[k] + d[k * n + 1] < 5.0).count() * 2;
        assert!((tis(&bad, n) - (1.0 - fails as f64 / 60.0)).abs() < 1e-12);
    }
}
