//! CCD (cyclic coordinate descent) on a serial chain, limits applied after every joint update.

use super::{Budget, Chain, SolveReport};
use glam::{Quat, Vec3};

/// Solves `chain` towards `target` in place (one iteration = one sweep from the tip's parent to the root).
pub fn solve(chain: &mut Chain, target: Vec3, budget: Budget) -> SolveReport {
    let n = chain.joints.len();
    let mut iterations = 0;
    let mut error = (chain.tip() - target).length();
    let mut stalled = 0;
    while iterations < budget.max_iterations && error > budget.tolerance {
        for i in (0..n - 1).rev() {
            let pivot = chain.joints[i];
            let to_tip = chain.tip() - pivot;
            let to_target = target - pivot;
            if to_tip.length_squared() < 1e-12 || to_target.length_squared() < 1e-12 {
                continue;
            }
            // Axis and angle by atan2: `from_rotation_arc` loses the small angles of the last millimetres
            // in f32 and CCD then stalls about a millimetre short.
            let axis = to_tip.cross(to_target);
            if axis.length_squared() < 1e-20 {
                continue;
            }
            let angle = axis.length().atan2(to_tip.dot(to_target));
            let q = Quat::from_axis_angle(axis.normalize(), angle);
            for j in i + 1..n {
                chain.joints[j] = pivot + q * (chain.joints[j] - pivot);
            }
            chain.enforce();
        }
        iterations += 1;
        let e = (chain.tip() - target).length();
        // Stalled (unreachable, or blocked by limits): three sweeps without any progress. Slow progress
        // near full extension still counts, so reachable targets are not given up early.
        stalled = if e > budget.tolerance && e >= error - 1e-9 {
            stalled + 1
        } else {
            0
        };
        error = e;
        if stalled >= 3 {
            break;
        }
    }
    SolveReport {
        iterations,
        error,
        reached: error <= budget.tolerance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::JointLimit;
    use crate::ik::test_util::{random_chain, random_target, reachable_target};
    use crate::sim::rng::Rng;

    #[test]
    fn reachable_targets_are_met_within_a_millimetre() {
        let mut rng = Rng::new(4);
        let budget = Budget {
            max_iterations: 300,
            tolerance: 1e-4,
        };
        let mut met = 0;
        let trials = 200;
        for _ in 0..trials {
            let mut c = random_chain(&mut rng, 3);
            let target = reachable_target(&mut rng, &c, 0.85);
            let r = solve(&mut c, target, budget);
            assert!(c.is_valid(1e-4));
            met += (r.error < 1e-3) as usize;
        }
        // CCD can stall in rare configurations; it must converge in the overwhelming majority.
        assert!(met >= trials * 97 / 100, "{met} of {trials}");
    }

    #[test]
    fn limits_are_never_exceeded() {
        let mut rng = Rng::new(5);
        for _ in 0..200 {
            let mut c = random_chain(&mut rng, 4);
            for l in c.limits.iter_mut() {
                *l = JointLimit::Cone {
                    max: rng.range(0.2, 1.0) as f32,
                };
            }
            c.enforce();
            let t = random_target(&mut rng, c.reach());
            solve(&mut c, t, Budget::default());
            assert!(c.is_valid(1e-4));
        }
    }
}
