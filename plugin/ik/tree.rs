//! FABRIK with several end-effectors on a joint tree (a spine with arms, a quadruped's legs).
//!
//! Backward pass: every effector is pinned on its target and each branch walks towards the root; a
//! sub-base (a joint where branches meet) goes to the centroid of the positions its branches propose.
//! Forward pass: the root is pinned and every bone is re-placed outwards with its length and its limit.
//! Joints on no path to an effector keep their direction and move with their parent.

use super::{Budget, JointLimit};
use glam::Vec3;

/// A tree of joints with fixed bone lengths.
#[derive(Clone, Debug, PartialEq)]
pub struct Tree {
    /// Joint positions, world space; parents come before their children.
    pub joints: Vec<Vec3>,
    /// Parent of each joint (`None` only for joint 0, the root).
    pub parents: Vec<Option<usize>>,
    /// Length of the bone from each joint's parent to it (0 for the root).
    pub lengths: Vec<f32>,
    /// `limits[j]` constrains the bone parent(j) → j relative to the bone into parent(j).
    pub limits: Vec<JointLimit>,
    /// Direction of the bone into the root (outside the tree), for the limits of the root's children.
    pub root_dir: Vec3,
}

/// What a tree solve did.
#[derive(Clone, Debug, PartialEq)]
pub struct TreeReport {
    /// Iterations used.
    pub iterations: usize,
    /// Final distance of each effector from its target, in the order given.
    pub errors: Vec<f32>,
}

impl Tree {
    /// A tree through `joints` with `parents` (joint 0 the root, parents before children), all free.
    pub fn new(joints: Vec<Vec3>, parents: Vec<Option<usize>>) -> Result<Self, String> {
        if joints.len() != parents.len() || joints.is_empty() {
            return Err("a tree needs one parent entry per joint".into());
        }
        for (j, p) in parents.iter().enumerate() {
            match (j, p) {
                (0, None) => {}
                (0, Some(_)) => return Err("joint 0 is the root and has no parent".into()),
                (_, Some(p)) if *p < j => {}
                (_, _) => {
                    return Err(format!(
                        "joint {j}: the parent must be an earlier joint, got {p:?}"
                    ));
                }
            }
        }
        let lengths = (0..joints.len())
            .map(|j| parents[j].map_or(0.0, |p| (joints[j] - joints[p]).length()))
            .collect();
        let n = joints.len();
        Ok(Self {
            joints,
            parents,
            lengths,
            limits: vec![JointLimit::Free; n],
            root_dir: Vec3::Y,
        })
    }

    fn incoming(&self, j: usize) -> Vec3 {
        match self.parents[j] {
            None => self.root_dir,
            Some(p) => (self.joints[j] - self.joints[p]).normalize_or(self.root_dir),
        }
    }

    /// Re-places every bone from the root outwards with its length and limit.
    pub fn enforce(&mut self) {
        for j in 1..self.joints.len() {
            let p = self.parents[j].expect("non-root joints have parents");
            let inc = self.incoming(p);
            let dir = (self.joints[j] - self.joints[p]).normalize_or(inc);
            let dir = self.limits[j].constrain(inc, dir);
            self.joints[j] = self.joints[p] + dir * self.lengths[j];
        }
    }

    /// True when every bone has its length (within `eps`) and every limit holds.
    pub fn is_valid(&self, eps: f32) -> bool {
        (1..self.joints.len()).all(|j| {
            let p = self.parents[j].expect("non-root joints have parents");
            let d = self.joints[j] - self.joints[p];
            (d.length() - self.lengths[j]).abs() <= eps
                && self.limits[j].allows(self.incoming(p), d.normalize_or_zero(), 1e-3)
        })
    }
}

/// Solves `tree` so each `(joint, target)` effector reaches its target, in place (warm start from the
/// current pose; deterministic). Unreachable targets pull their branches straight towards them.
pub fn solve(tree: &mut Tree, targets: &[(usize, Vec3)], budget: Budget) -> TreeReport {
    let n = tree.joints.len();
    // Which joints lie on a path from the root to an effector.
    let mut active = vec![false; n];
    for &(e, _) in targets {
        let mut j = Some(e);
        while let Some(k) = j {
            active[k] = true;
            j = tree.parents[k];
        }
    }
    let root = tree.joints[0];
    let errors = |t: &Tree| -> Vec<f32> {
        targets
            .iter()
            .map(|&(e, goal)| (t.joints[e] - goal).length())
            .collect()
    };
    let mut iterations = 0;
    let mut err = errors(tree);
    let mut last_worst = f32::INFINITY;
    while iterations < budget.max_iterations
        && err.iter().cloned().fold(0.0, f32::max) > budget.tolerance
    {
        // Backward: children before parents; a joint's proposal is the centroid of its active children's.
        let mut proposal: Vec<Option<Vec3>> = vec![None; n];
        for &(e, goal) in targets {
            proposal[e] = Some(goal);
        }
        let mut sum = vec![Vec3::ZERO; n];
        let mut count = vec![0u32; n];
        for j in (1..n).rev() {
            if !active[j] {
                continue;
            }
            if proposal[j].is_none() && count[j] > 0 {
                proposal[j] = Some(sum[j] / count[j] as f32);
            }
            let pj = proposal[j].unwrap_or(tree.joints[j]);
            let p = tree.parents[j].expect("non-root joints have parents");
            let dir = (tree.joints[p] - pj).normalize_or(-tree.root_dir);
            sum[p] += pj + dir * tree.lengths[j];
            count[p] += 1;
        }
        for j in 1..n {
            if active[j] {
                tree.joints[j] = proposal[j]
                    .or_else(|| (count[j] > 0).then(|| sum[j] / count[j] as f32))
                    .unwrap_or(tree.joints[j]);
            }
        }
        // Forward: the root stays put; inactive joints keep their direction from their parent.
        let before = tree.joints.clone();
        tree.joints[0] = root;
        for j in 1..n {
            let p = tree.parents[j].expect("non-root joints have parents");
            let inc = tree.incoming(p);
            let raw = if active[j] {
                tree.joints[j] - tree.joints[p]
            } else {
                before[j] - before[p]
            };
            let dir = tree.limits[j].constrain(inc, raw.normalize_or(inc));
            tree.joints[j] = tree.joints[p] + dir * tree.lengths[j];
        }
        iterations += 1;
        err = errors(tree);
        let worst = err.iter().cloned().fold(0.0, f32::max);
        if (last_worst - worst).abs() < 1e-7 {
            break; // converged on a compromise (targets out of reach together)
        }
        last_worst = worst;
    }
    TreeReport {
        iterations,
        errors: err,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pelvis → spine → chest, then two 2-bone arms from the chest (joints 3–4 left, 5–6 right).
    fn torso() -> Tree {
        Tree::new(
            vec![
                Vec3::ZERO,
                Vec3::new(0.0, 0.25, 0.0),
                Vec3::new(0.0, 0.5, 0.0),
                Vec3::new(0.3, 0.5, 0.0),
                Vec3::new(0.6, 0.5, 0.0),
                Vec3::new(-0.3, 0.5, 0.0),
                Vec3::new(-0.6, 0.5, 0.0),
            ],
            vec![None, Some(0), Some(1), Some(2), Some(3), Some(2), Some(5)],
        )
        .unwrap()
    }

    #[test]
    fn two_reachable_hands_are_met_within_a_millimetre() {
        let budget = Budget {
            max_iterations: 200,
            tolerance: 1e-4,
        };
        for (l, r) in [
            (Vec3::new(0.4, 0.8, 0.2), Vec3::new(-0.4, 0.3, 0.2)),
            (Vec3::new(0.5, 0.2, 0.1), Vec3::new(-0.2, 0.6, 0.4)),
            (Vec3::new(0.3, 0.9, -0.2), Vec3::new(-0.5, 0.7, -0.1)),
        ] {
            let mut t = torso();
            let r_ = solve(&mut t, &[(4, l), (6, r)], budget);
            assert!(r_.errors.iter().all(|e| *e < 1e-3), "{r_:?}");
            assert!(t.is_valid(1e-4));
            assert_eq!(t.joints[0], Vec3::ZERO);
        }
    }

    #[test]
    fn targets_out_of_reach_together_meet_at_a_compromise_and_keep_lengths() {
        let mut t = torso();
        // Hands 3 m apart: the arms (0.6 m each) cannot span it from one chest.
        let r = solve(
            &mut t,
            &[
                (4, Vec3::new(1.5, 0.5, 0.0)),
                (6, Vec3::new(-1.5, 0.5, 0.0)),
            ],
            Budget::default(),
        );
        assert!(t.is_valid(1e-4));
        assert!((r.errors[0] - r.errors[1]).abs() < 0.05, "{r:?}");
        // Both arms straighten towards their targets.
        assert!((t.joints[4] - t.joints[2]).length() > 0.59);
        assert!((t.joints[6] - t.joints[2]).length() > 0.59);
    }

    #[test]
    fn limits_hold_after_every_solve_and_inactive_branches_follow() {
        let mut t = torso();
        for j in 1..t.joints.len() {
            t.limits[j] = JointLimit::Cone { max: 1.2 };
        }
        t.limits[1] = JointLimit::Free;
        t.limits[2] = JointLimit::Cone { max: 0.4 };
        let mut rng = crate::sim::rng::Rng::new(9);
        for _ in 0..50 {
            let goal = Vec3::new(
                rng.uniform() as f32 - 0.5,
                rng.uniform() as f32,
                rng.uniform() as f32 - 0.5,
            ) * 1.5;
            solve(&mut t, &[(4, goal)], Budget::default());
            assert!(t.is_valid(1e-3), "{:?}", t.joints);
        }
        assert!(Tree::new(vec![Vec3::ZERO, Vec3::X], vec![None, Some(3)]).is_err());
    }
}
