//! Our FABRIK and CCD against the `k` crate's Jacobian IK (the reference) on planar serial chains of
//! revolute joints: both must reach the same reachable targets, and on two-bone chains (one solution per
//! bend side) they must agree on the elbow whenever they bend the same way. (One-sided hinges are the
//! analytic two-bone solver's job: FABRIK can stall on such a hinge's boundary on a two-bone chain.)

use glam::Vec3;
use k::nalgebra as na;
use k::{InverseKinematicsSolver, JacobianIkSolver, JointType, NodeBuilder};
use wip_mocap::ik::{Budget, Chain, JointLimit, ccd, fabrik};

/// glam ↔ nalgebra, written once (k works in nalgebra 0.30).
fn to_na(v: Vec3) -> na::Vector3<f32> {
    na::Vector3::new(v.x, v.y, v.z)
}

fn to_glam(v: &na::Vector3<f32>) -> Vec3 {
    Vec3::new(v.x, v.y, v.z)
}

/// A k chain in the XY plane: revolute joints about Z, each link along its joint's local +X.
fn k_chain(lengths: &[f32]) -> k::SerialChain<f32> {
    let mut nodes: Vec<k::Node<f32>> = Vec::new();
    for (i, _) in lengths.iter().enumerate() {
        let offset = if i == 0 { 0.0 } else { lengths[i - 1] };
        nodes.push(
            NodeBuilder::new()
                .name(&format!("j{i}"))
                .joint_type(JointType::Rotational {
                    axis: na::Vector3::z_axis(),
                })
                .translation(na::Translation3::from(to_na(Vec3::new(offset, 0.0, 0.0))))
                .finalize()
                .into(),
        );
    }
    nodes.push(
        NodeBuilder::new()
            .name("tip")
            .joint_type(JointType::Fixed)
            .translation(na::Translation3::new(*lengths.last().unwrap(), 0.0, 0.0))
            .finalize()
            .into(),
    );
    for w in nodes.windows(2) {
        w[1].set_parent(&w[0]);
    }
    k::SerialChain::new_unchecked(k::Chain::from_root(nodes.remove(0)))
}

fn k_joint_positions(arm: &k::SerialChain<f32>) -> Vec<Vec3> {
    arm.update_transforms()
        .iter()
        .map(|iso| to_glam(&iso.translation.vector))
        .collect()
}

/// A small deterministic generator (the tests must not depend on a crate's RNG stream).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32) / (1u64 << 24) as f32
    }
}

#[test]
fn fabrik_and_ccd_reach_what_k_reaches_and_agree_on_two_bone_elbows() {
    let mut rng = Lcg(7);
    let solver = JacobianIkSolver::new(1e-4, 1.0, 0.5, 500);
    let constraints = k::Constraints {
        rotation_x: false,
        rotation_y: false,
        rotation_z: false,
        position_z: false,
        ..Default::default()
    };
    let budget = Budget {
        max_iterations: 300,
        tolerance: 1e-4,
    };
    let (mut compared, mut elbows) = (0, 0);
    for case in 0..60 {
        let bones = 2 + case % 2;
        let lengths: Vec<f32> = (0..bones).map(|_| 0.2 + 0.3 * rng.next()).collect();
        let arm = k_chain(&lengths);
        let start = vec![0.3f32; bones];
        arm.set_joint_positions(&start).unwrap();
        let initial = k_joint_positions(&arm);
        // A reachable target in the plane, away from the singular extremes.
        let reach: f32 = lengths.iter().sum();
        let r = reach * (0.35 + 0.55 * rng.next());
        let a = std::f32::consts::PI * (rng.next() - 0.5);
        let target = Vec3::new(r * a.cos(), r * a.sin(), 0.0);
        let goal = na::Isometry3::from_parts(
            na::Translation3::from(to_na(target)),
            na::UnitQuaternion::identity(),
        );
        if solver
            .solve_with_constraints(&arm, &goal, &constraints)
            .is_err()
        {
            continue; // k did not converge from this start: nothing to compare against
        }
        let k_pos = k_joint_positions(&arm);
        assert!((*k_pos.last().unwrap() - target).length() < 1e-3);

        // Our chain: the same joints, hinged about +Z like k's (either bend side allowed, as in k).
        let joints: Vec<Vec3> = initial[..=bones].to_vec();
        let mut chain = Chain::new(joints);
        chain.root_dir = Vec3::X;
        for i in 0..bones {
            chain.limits[i] = JointLimit::Hinge {
                axis: Vec3::Z,
                min: -std::f32::consts::PI,
                max: std::f32::consts::PI,
            };
        }
        for (name, solve) in [
            ("fabrik", fabrik::solve as fn(&mut Chain, Vec3, Budget) -> _),
            ("ccd", ccd::solve),
        ] {
            let mut c = chain.clone();
            let rep = solve(&mut c, target, budget);
            assert!(rep.error < 1e-3, "{name}, case {case}: {rep:?}");
            assert!(c.is_valid(1e-3), "{name}: limits or lengths broken");
            assert!(
                c.joints.iter().all(|p| p.z.abs() < 1e-4),
                "{name} left the plane"
            );
            let bend = |p: &[Vec3]| (p[1] - p[0]).cross(p[2] - p[1]).z;
            if bones == 2 && bend(&k_pos) * bend(&c.joints) > 0.0 {
                // Bent the same way: the two-bone solution is unique.
                let d = (c.joints[1] - k_pos[1]).length();
                assert!(
                    d < 2e-3,
                    "{name}, case {case}: elbow {} vs k's {} ({d} m)",
                    c.joints[1],
                    k_pos[1]
                );
                elbows += 1;
            }
        }
        compared += 1;
    }
    eprintln!("compared {compared} cases with k, {elbows} elbow comparisons");
    assert!(compared >= 40, "k converged on only {compared} of 60 cases");
    assert!(elbows >= 15, "only {elbows} elbow comparisons");
}
