//! FABRIK (forward and backward reaching IK) on a serial chain, limits applied in every forward pass.

use super::{Budget, Chain, SolveReport};
use glam::Vec3;

/// Solves `chain` towards `target` in place. Unreachable targets straighten the chain towards them.
pub fn solve(chain: &mut Chain, target: Vec3, budget: Budget) -> SolveReport {
    solve_with_pole(chain, target, None, budget)
}

/// Turns each interior joint about the line through its neighbours towards `pole` (an elbow or knee
/// hint). Rotating about that line keeps both bone lengths, so only the bend plane changes.
pub fn apply_pole(chain: &mut Chain, pole: Vec3) {
    for i in 1..chain.joints.len() - 1 {
        let (a, b) = (chain.joints[i - 1], chain.joints[i + 1]);
        let Some(axis) = (b - a).try_normalize() else {
            continue;
        };
        let flat = |p: Vec3| {
            let v = p - a;
            v - axis * v.dot(axis)
        };
        let (from, to) = (flat(chain.joints[i]), flat(pole));
        if from.length_squared() < 1e-12 || to.length_squared() < 1e-12 {
            continue;
        }
        let angle = from.cross(to).dot(axis).atan2(from.dot(to));
        chain.joints[i] = a + glam::Quat::from_axis_angle(axis, angle) * (chain.joints[i] - a);
    }
}

/// [`solve`] with an optional pole: after every pass the bend planes turn towards it, then the limits
/// are applied (limits win over the pole).
pub fn solve_with_pole(
    chain: &mut Chain,
    target: Vec3,
    pole: Option<Vec3>,
    budget: Budget,
) -> SolveReport {
    let root = chain.joints[0];
    let n = chain.joints.len();
    if (target - root).length() >= chain.reach() {
        let dir = (target - root).normalize_or(chain.root_dir);
        for i in 1..n {
            chain.joints[i] = chain.joints[i - 1] + dir * chain.lengths[i - 1];
        }
        chain.enforce();
        return SolveReport {
            iterations: 1,
            error: (chain.tip() - target).length(),
            reached: false,
        };
    }
    let mut iterations = 0;
    let mut error = (chain.tip() - target).length();
    while iterations < budget.max_iterations && error > budget.tolerance {
        // Backward: pin the tip on the target and walk to the root, keeping each bend inside its limit
        // as seen from the child's side (so a one-sided hinge never flips to its forbidden side).
        chain.joints[n - 1] = target;
        for i in (0..n - 1).rev() {
            let mut dir = (chain.joints[i] - chain.joints[i + 1]).normalize_or(-chain.root_dir);
            if i + 2 < n {
                let out = (chain.joints[i + 2] - chain.joints[i + 1]).normalize_or(-dir);
                dir = -chain.limits[i + 1].constrain_incoming(out, -dir);
            }
            chain.joints[i] = chain.joints[i + 1] + dir * chain.lengths[i];
        }
        // Forward: pin the root and walk out, applying each joint's limit.
        chain.joints[0] = root;
        chain.enforce();
        if let Some(p) = pole {
            apply_pole(chain, p);
            chain.enforce();
        }
        iterations += 1;
        error = (chain.tip() - target).length();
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

    // On these 300 seeded chains FABRIK takes a median of 3 sweeps and at most 50 (a nearly straight chain
    // reaching for a target close to its root converges slowest); the bounds leave room for a change of
    // seed, not for a solver that stops converging (the cap is 100).
    const MEDIAN_ITERATIONS: usize = 6;
    const WORST_ITERATIONS: usize = 75;

    #[test]
    fn reachable_targets_are_met_within_a_millimetre() {
        let mut rng = Rng::new(1);
        let budget = Budget {
            max_iterations: 100,
            tolerance: 1e-4,
        };
        let mut iterations = Vec::new();
        for _ in 0..300 {
            let bones = 2 + (rng.uniform() * 5.0) as usize;
            let mut c = random_chain(&mut rng, bones);
            let target = reachable_target(&mut rng, &c, 0.9);
            let r = solve(&mut c, target, budget);
            // Reached means within the budget's 0.1 mm, before the iteration cap.
            assert!(
                r.reached && r.error <= budget.tolerance,
                "error {} after {} iterations",
                r.error,
                r.iterations
            );
            assert!(c.is_valid(1e-4));
            assert_eq!(c.joints[0], Vec3::ZERO);
            iterations.push(r.iterations);
        }
        // FABRIK converges linearly on targets well inside reach (90 % of the chain's length at most):
        // most take a handful of sweeps, and none comes near the cap.
        iterations.sort_unstable();
        let (median, worst) = (
            iterations[iterations.len() / 2],
            iterations[iterations.len() - 1],
        );
        assert!(
            median <= MEDIAN_ITERATIONS && worst <= WORST_ITERATIONS,
            "median {median}, worst {worst}"
        );
    }

    #[test]
    fn a_pole_picks_the_bend_side_and_the_target_is_still_met() {
        for side in [1.0f32, -1.0] {
            let mut c = Chain::new(vec![
                Vec3::ZERO,
                Vec3::new(0.0, -0.4, 0.01),
                Vec3::new(0.0, -0.8, 0.0),
            ]);
            let target = Vec3::new(0.2, -0.6, 0.0);
            let pole = Vec3::new(0.0, -0.4, side);
            let r = solve_with_pole(
                &mut c,
                target,
                Some(pole),
                Budget {
                    max_iterations: 100,
                    tolerance: 1e-4,
                },
            );
            assert!(r.error < 1e-3, "{r:?}");
            assert!(c.is_valid(1e-4));
            assert!(
                c.joints[1].z * side > 0.05,
                "knee at {} for pole side {side}",
                c.joints[1]
            );
        }
    }

    #[test]
    fn unreachable_targets_straighten_the_chain_towards_them() {
        let mut rng = Rng::new(2);
        let mut c = random_chain(&mut rng, 4);
        let target = Vec3::new(3.0, 1.0, -2.0) * c.reach();
        let r = solve(&mut c, target, Budget::default());
        assert!(!r.reached);
        let dir = target.normalize();
        for (i, p) in c.joints.iter().enumerate() {
            let along: f32 = c.lengths[..i].iter().sum();
            assert!((*p - dir * along).length() < 1e-4, "joint {i} off the line");
        }
    }

    #[test]
    fn limits_are_never_exceeded() {
        let mut rng = Rng::new(3);
        for _ in 0..300 {
            let mut c = random_chain(&mut rng, 4);
            for i in 0..c.limits.len() {
                c.limits[i] = if rng.chance(0.5) {
                    JointLimit::Cone {
                        max: rng.range(0.2, 1.2) as f32,
                    }
                } else {
                    let axis = Vec3::new(
                        rng.range(-1.0, 1.0) as f32,
                        rng.range(-1.0, 1.0) as f32,
                        rng.range(-1.0, 1.0) as f32,
                    )
                    .normalize();
                    JointLimit::Hinge {
                        axis,
                        min: -(rng.range(0.0, 1.0) as f32),
                        max: rng.range(0.0, 1.5) as f32,
                    }
                };
            }
            c.enforce();
            assert!(c.is_valid(1e-4), "enforce makes any pose valid");
            let target = random_target(&mut rng, 1.2 * c.reach());
            solve(&mut c, target, Budget::default());
            assert!(
                c.is_valid(1e-4),
                "a solve never returns a pose outside the limits"
            );
        }
    }
}
