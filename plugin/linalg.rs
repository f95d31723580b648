//! Small dense linear algebra the solvers need: a symmetric eigensolver, a symmetric positive-definite
//! solve and rigid point-set alignment.
//!
//! Matrices here are tiny (a PWD over 6–30 nodes), so cyclic Jacobi is both simple and accurate.

use glam::{DMat3, DQuat, DVec3};

/// Eigen-decomposition of a symmetric `n × n` matrix (row-major). Returns eigenvalues in descending order
/// and the matching unit eigenvectors (`vectors[k]` belongs to `values[k]`).
pub fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    assert_eq!(a.len(), n * n, "symmetric_eigen: matrix is not n × n");
    let mut m = a.to_vec();
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    for _sweep in 0..60 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| m[i * n + j].powi(2))
            .sum();
        let scale: f64 = m.iter().map(|x| x * x).sum::<f64>().max(1e-300);
        if off <= 1e-26 * scale {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = m[p * n + q];
                if apq.abs() < 1e-300 {
                    continue;
                }
                let theta = (m[q * n + q] - m[p * n + p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let mkp = m[k * n + p];
                    let mkq = m[k * n + q];
                    m[k * n + p] = c * mkp - s * mkq;
                    m[k * n + q] = s * mkp + c * mkq;
                }
                for k in 0..n {
                    let mpk = m[p * n + k];
                    let mqk = m[q * n + k];
                    m[p * n + k] = c * mpk - s * mqk;
                    m[q * n + k] = s * mpk + c * mqk;
                }
                for k in 0..n {
                    let vkp = v[k * n + p];
                    let vkq = v[k * n + q];
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&i, &j| m[j * n + j].total_cmp(&m[i * n + i]));
    let values = order.iter().map(|&i| m[i * n + i]).collect();
    let vectors = order
        .iter()
        .map(|&i| (0..n).map(|k| v[k * n + i]).collect())
        .collect();
    (values, vectors)
}

/// A rigid transform with an optional mirror: `p ↦ rotation · (mirror · p) + translation`, where `mirror`
/// flips X when `reflected` is true.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidFit {
    /// Rotation part.
    pub rotation: DQuat,
    /// Translation part.
    pub translation: DVec3,
    /// Whether the source is mirrored (X negated) before rotating.
    pub reflected: bool,
    /// Root-mean-square residual of the fit, in the points' units.
    pub rms: f64,
}

impl RigidFit {
    /// Applies the transform to a point.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        let p = if self.reflected {
            DVec3::new(-p.x, p.y, p.z)
        } else {
            p
        };
        self.rotation * p + self.translation
    }
}

/// Weighted least-squares rotation + translation taking `src` onto `dst` (Horn's quaternion method).
/// With `allow_reflection`, also tries the mirrored source and keeps the better fit.
pub fn fit_rigid(
    src: &[DVec3],
    dst: &[DVec3],
    weights: &[f64],
    allow_reflection: bool,
) -> Option<RigidFit> {
    let proper = fit_proper(src, dst, weights, false)?;
    if !allow_reflection {
        return Some(proper);
    }
    let mirrored = fit_proper(src, dst, weights, true)?;
    Some(if mirrored.rms < proper.rms {
        mirrored
    } else {
        proper
    })
}

/// Fits with a fixed choice of mirroring.
pub fn fit_proper(
    src: &[DVec3],
    dst: &[DVec3],
    weights: &[f64],
    reflected: bool,
) -> Option<RigidFit> {
    let wsum: f64 = weights.iter().sum();
    if src.len() != dst.len() || src.len() != weights.len() || wsum <= 0.0 {
        return None;
    }
    let m = |p: DVec3| {
        if reflected {
            DVec3::new(-p.x, p.y, p.z)
        } else {
            p
        }
    };
    let cs = src
        .iter()
        .zip(weights)
        .fold(DVec3::ZERO, |a, (p, w)| a + m(*p) * *w)
        / wsum;
    let cd = dst
        .iter()
        .zip(weights)
        .fold(DVec3::ZERO, |a, (p, w)| a + *p * *w)
        / wsum;
    let mut s = DMat3::ZERO;
    for ((p, q), w) in src.iter().zip(dst).zip(weights) {
        let a = m(*p) - cs;
        let b = *q - cd;
        // s[i][j] = Σ w a_i b_j  (glam matrices are column-major: col j, row i)
        s += DMat3::from_cols(a * b.x, a * b.y, a * b.z) * *w;
    }
    let e = |i: usize, j: usize| s.col(j)[i];
    let (sxx, sxy, sxz, syx, syy, syz, szx, szy, szz) = (
        e(0, 0),
        e(0, 1),
        e(0, 2),
        e(1, 0),
        e(1, 1),
        e(1, 2),
        e(2, 0),
        e(2, 1),
        e(2, 2),
    );
    let n = [
        sxx + syy + szz,
        syz - szy,
        szx - sxz,
        sxy - syx,
        syz - szy,
        sxx - syy - szz,
        sxy + syx,
        szx + sxz,
        szx - sxz,
        sxy + syx,
        -sxx + syy - szz,
        syz + szy,
        sxy - syx,
        szx + sxz,
        syz + szy,
        -sxx - syy + szz,
    ];
    let (_, vecs) = symmetric_eigen(&n, 4);
    let q = &vecs[0];
    let rotation = DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
    let translation = cd - rotation * cs;
    let mut fit = RigidFit {
        rotation,
        translation,
        reflected,
        rms: 0.0,
    };
    let err: f64 = src
        .iter()
        .zip(dst)
        .zip(weights)
        .map(|((p, q), w)| (fit.apply(*p) - *q).length_squared() * w)
        .sum();
    fit.rms = (err / wsum).sqrt();
    Some(fit)
}

/// Solves `a x = b` for a symmetric positive-definite `n × n` matrix `a` (row-major) by Cholesky
/// factorisation. `None` when `a` is not positive definite (or not finite).
pub fn solve_spd(a: &[f64], b: &[f64], n: usize) -> Option<Vec<f64>> {
    assert!(
        a.len() == n * n && b.len() == n,
        "solve_spd: sizes do not match n = {n}"
    );
    Cholesky::factor(a, n)?.solve(b)
}

/// The Cholesky factor `L` of a symmetric positive-definite matrix (`a = L Lᵀ`), to solve with it for
/// many right-hand sides.
#[derive(Clone, Debug)]
pub struct Cholesky {
    l: Vec<f64>,
    n: usize,
}

impl Cholesky {
    /// Factors the `n × n` row-major `a`; `None` when it is not positive definite (or not finite).
    pub fn factor(a: &[f64], n: usize) -> Option<Self> {
        assert_eq!(a.len(), n * n, "Cholesky::factor: a is not {n} × {n}");
        let mut l = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let dot: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
                if i == j {
                    let d = a[i * n + i] - dot;
                    if !(d > 0.0 && d.is_finite()) {
                        return None;
                    }
                    l[i * n + i] = d.sqrt();
                } else {
                    l[i * n + j] = (a[i * n + j] - dot) / l[j * n + j];
                }
            }
        }
        Some(Self { l, n })
    }

    /// `x` with `a x = b`; `None` when the result is not finite.
    pub fn solve(&self, b: &[f64]) -> Option<Vec<f64>> {
        let (l, n) = (&self.l, self.n);
        assert_eq!(b.len(), n, "Cholesky::solve: b is not of length {n}");
        // L y = b, then Lᵀ x = y.
        let mut y = vec![0.0; n];
        for i in 0..n {
            let dot: f64 = (0..i).map(|k| l[i * n + k] * y[k]).sum();
            y[i] = (b[i] - dot) / l[i * n + i];
        }
        let mut x = vec![0.0; n];
        for i in (0..n).rev() {
            let dot: f64 = (i + 1..n).map(|k| l[k * n + i] * x[k]).sum();
            x[i] = (y[i] - dot) / l[i * n + i];
        }
        x.iter().all(|v| v.is_finite()).then_some(x)
    }
}

/// Squared distance from `p` to the segment `a`–`b` (to `a` where the two ends coincide).
pub fn point_segment_distance_sq(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).length_squared()
}

/// Slerp along the shorter arc: `b` and `-b` are the same rotation, so `b` is flipped into `a`'s hemisphere
/// first (keyframes and averaged cycles may store either sign).
pub fn slerp_short(a: glam::DQuat, b: glam::DQuat, t: f64) -> glam::DQuat {
    if t == 0.0 {
        return a;
    }
    let b = if a.dot(b) < 0.0 { -b } else { b };
    a.slerp(b, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solve_spd_solves_and_refuses_what_is_not_positive_definite() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let x = [1.0, -2.0, 0.5];
        let b: Vec<f64> = (0..3)
            .map(|i| (0..3).map(|j| a[i * 3 + j] * x[j]).sum())
            .collect();
        let got = solve_spd(&a, &b, 3).unwrap();
        for (g, w) in got.iter().zip(x) {
            assert!((g - w).abs() < 1e-12);
        }
        assert_eq!(solve_spd(&[1.0, 2.0, 2.0, 1.0], &[1.0, 1.0], 2), None);
        assert_eq!(solve_spd(&[f64::NAN], &[1.0], 1), None);
    }

    #[test]
    fn eigen_of_a_known_matrix() {
        // [[2,1],[1,2]] has eigenvalues 3 and 1.
        let (vals, vecs) = symmetric_eigen(&[2.0, 1.0, 1.0, 2.0], 2);
        assert!((vals[0] - 3.0).abs() < 1e-12 && (vals[1] - 1.0).abs() < 1e-12);
        assert!((vecs[0][0].abs() - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((vecs[0][0] - vecs[0][1]).abs() < 1e-12);
    }

    #[test]
    fn rigid_fit_recovers_rotation_translation_and_mirror() {
        let pts = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.2, 0.0),
            DVec3::new(0.0, 1.0, 0.3),
            DVec3::new(0.3, 0.1, 1.0),
        ];
        let rot = DQuat::from_euler(glam::EulerRot::YXZ, 0.7, -0.3, 1.1);
        let tr = DVec3::new(1.0, -2.0, 0.5);
        let dst: Vec<DVec3> = pts.iter().map(|p| rot * *p + tr).collect();
        let w = [1.0; 4];
        let fit = fit_rigid(&pts, &dst, &w, true).unwrap();
        assert!(!fit.reflected && fit.rms < 1e-9, "{fit:?}");
        let mirrored: Vec<DVec3> = pts
            .iter()
            .map(|p| rot * DVec3::new(-p.x, p.y, p.z) + tr)
            .collect();
        let fit = fit_rigid(&pts, &mirrored, &w, true).unwrap();
        assert!(fit.reflected && fit.rms < 1e-9, "{fit:?}");
        let no_mirror = fit_rigid(&pts, &mirrored, &w, false).unwrap();
        assert!(no_mirror.rms > 0.1);
    }
}
