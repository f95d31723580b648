//! Placing one node from its ranges to the three ground anchors.
//!
//! With the anchors at `o = (0,0,0)`, `x = (a,0,0)` and `z = (b_x, 0, b_z)` on the floor, the three sphere
//! equations give `x` and `z` in closed form and `y² = d_o² − x² − z²`. The two roots ±y mirror each other
//! through the floor; gravity picks `+y` (tags are worn above the floor). Noise can make `y²` negative for
//! a tag near the floor: it is then clamped to 0.

use crate::skeleton::Anchors;
use glam::DVec3;

/// The position of a node from its distances to anchors `o`, `x`, `z`. `None` when the anchors are
/// degenerate (collinear) or a distance is not finite.
pub fn trilaterate(anchors: &Anchors, d_o: f64, d_x: f64, d_z: f64) -> Option<DVec3> {
    let a = anchors.positions[1].x;
    let (bx, bz) = (anchors.positions[2].x, anchors.positions[2].z);
    if a.abs() < 1e-6 || bz.abs() < 1e-6 || ![d_o, d_x, d_z].iter().all(|d| d.is_finite()) {
        return None;
    }
    let x = (d_o * d_o - d_x * d_x + a * a) / (2.0 * a);
    let z = (d_o * d_o - d_z * d_z + bx * bx + bz * bz - 2.0 * bx * x) / (2.0 * bz);
    let y = (d_o * d_o - x * x - z * z).max(0.0).sqrt();
    Some(DVec3::new(x, y, z))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_point_above_the_floor_for_skewed_anchors() {
        let anchors = Anchors::new(4.0, DVec3::new(0.5, 0.0, 2.5));
        let p = DVec3::new(1.3, 1.1, 0.7);
        let d: Vec<f64> = anchors
            .positions
            .iter()
            .map(|a| (p - *a).length())
            .collect();
        let q = trilaterate(&anchors, d[0], d[1], d[2]).unwrap();
        assert!((p - q).length() < 1e-9, "{q:?}");
        // The mirror image below the floor has the same ranges; gravity keeps the upper one.
        let below = DVec3::new(1.3, -1.1, 0.7);
        let d: Vec<f64> = anchors
            .positions
            .iter()
            .map(|a| (below - *a).length())
            .collect();
        assert!(trilaterate(&anchors, d[0], d[1], d[2]).unwrap().y > 0.0);
        assert!(trilaterate(&anchors, f64::NAN, 1.0, 1.0).is_none());
    }
}
