//! Robust statistics the calibrations share.

/// The median of `v` (reordered; the upper of the two middle values for an even count), 0 for none.
pub(crate) fn median_of(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// 1.4826 × the median absolute deviation from the median: the σ of Gaussian samples, unmoved by a few
/// gross ones (0 for none).
pub(crate) fn robust_sigma(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    let median = median_of(&mut s);
    let mut dev: Vec<f64> = s.iter().map(|x| (x - median).abs()).collect();
    1.4826 * median_of(&mut dev)
}
