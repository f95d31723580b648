//! The geometric baseline: classical MDS + Procrustes, placed in the world by the anchors.
//!
//! Per frame:
//! 1. Site–site distances; a masked pair is filled from the subject's previous pose, else from the two
//!    sites' trilaterated positions, else from the shortest path through measured pairs (an upper bound),
//!    else 0.5 m.
//! 2. Classical MDS of the sites (double-centred squared distances, top three eigenpairs) gives the body's
//!    shape up to a rigid motion and a mirror image.
//! 3. Sites with all three anchor ranges are trilaterated ([`super::trilateration`], gravity picks the
//!    side above the floor).
//! 4. The MDS shape is fitted rigidly (Horn) onto the trilaterated sites, once as is and once mirrored; the
//!    fit kept is the one with the lower residual plus half its distance to the previous frame's pose
//!    (Procrustes to the previous frame), which keeps the mirror choice stable under noise.
//! 5. With fewer than three trilaterated sites the shape is fitted to the previous pose instead; with no
//!    previous pose either, it is centred over the anchors and flagged as not world-anchored.
//!
//! It reconstructs the sensor sites only ([`Reconstructs::SitesOnly`]).

use super::trilateration::trilaterate;
use super::{Pose, Reconstructs, SolveError, Solver, SubjectId};
use crate::linalg::{RigidFit, fit_proper, symmetric_eigen};
use crate::pwd::PwdFrame;
use crate::skeleton::{Anchors, SensorLayout};
use glam::DVec3;
use std::collections::HashMap;

#[derive(Clone, Debug, Default)]
struct SubjectState {
    prev: Option<Vec<DVec3>>,
    anchored: bool,
}

/// Classical MDS + Procrustes + anchor trilateration (see the module docs).
#[derive(Clone, Debug)]
pub struct MdsProcrustes {
    layout: SensorLayout,
    anchors: Anchors,
    states: HashMap<SubjectId, SubjectState>,
}

impl MdsProcrustes {
    /// A solver for subjects wearing `layout`, in the frame of `anchors`.
    pub fn new(layout: SensorLayout, anchors: Anchors) -> Self {
        Self {
            layout,
            anchors,
            states: HashMap::new(),
        }
    }
}

/// Classical MDS: `n` points in 3-D whose distances approximate the `n × n` matrix `d`.
pub fn classical_mds(d: &[f64], n: usize) -> Vec<DVec3> {
    let mut b = vec![0.0; n * n];
    let sq: Vec<f64> = d.iter().map(|x| x * x).collect();
    let row_mean: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| sq[i * n + j]).sum::<f64>() / n as f64)
        .collect();
    let total = row_mean.iter().sum::<f64>() / n as f64;
    for i in 0..n {
        for j in 0..n {
            b[i * n + j] = -0.5 * (sq[i * n + j] - row_mean[i] - row_mean[j] + total);
        }
    }
    let (vals, vecs) = symmetric_eigen(&b, n);
    (0..n)
        .map(|i| {
            let c = |k: usize| {
                if k < vals.len() {
                    vecs[k][i] * vals[k].max(0.0).sqrt()
                } else {
                    0.0
                }
            };
            DVec3::new(c(0), c(1), c(2))
        })
        .collect()
}

fn rms(a: &[DVec3], b: &[DVec3]) -> f64 {
    (a.iter()
        .zip(b)
        .map(|(p, q)| (*p - *q).length_squared())
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

impl Solver for MdsProcrustes {
    fn name(&self) -> String {
        "mds".into()
    }

    fn reconstructs(&self) -> Reconstructs {
        Reconstructs::SitesOnly
    }

    fn reset(&mut self, subject: SubjectId) {
        self.states.remove(&subject);
    }

    fn step(&mut self, subject: SubjectId, frame: &PwdFrame) -> Result<Pose, SolveError> {
        let ns = self.layout.sites.len();
        SolveError::check_sites(ns, frame)?;
        let state = self.states.entry(subject).or_default();
        let make_pose = |sites: &[DVec3], confidence: f32, anchored: bool| {
            let known: Vec<Option<DVec3>> = sites.iter().copied().map(Some).collect();
            Pose::of_sites(frame.t, &self.layout, &known, confidence, anchored)
                .expect("MDS places every site")
        };
        let measured = frame.measured_pairs();
        if measured == 0 {
            return match &state.prev {
                Some(prev) => Ok(make_pose(prev, 0.0, state.anchored)),
                None => Err(SolveError::NotEnoughData {
                    subject,
                    measured,
                    t: frame.t,
                }),
            };
        }

        // 3. Trilateration (done first: it also helps fill missing site–site pairs).
        let tri: Vec<Option<DVec3>> = (0..ns)
            .map(|i| {
                let (o, x, z) = (
                    frame.get(i, ns)?,
                    frame.get(i, ns + 1)?,
                    frame.get(i, ns + 2)?,
                );
                trilaterate(&self.anchors, o, x, z)
            })
            .collect();

        // 1. Site–site matrix with the documented fill-in order.
        let mut d = vec![f64::INFINITY; ns * ns];
        let mut filled = 0usize;
        for i in 0..ns {
            d[i * ns + i] = 0.0;
            for j in 0..ns {
                if let Some(v) = frame.get(i, j).filter(|_| i != j) {
                    d[i * ns + j] = v;
                }
            }
        }
        let mut path = d.clone();
        for k in 0..ns {
            for i in 0..ns {
                for j in 0..ns {
                    let via = path[i * ns + k] + path[k * ns + j];
                    if via < path[i * ns + j] {
                        path[i * ns + j] = via;
                    }
                }
            }
        }
        for i in 0..ns {
            for j in 0..ns {
                if d[i * ns + j].is_infinite() {
                    filled += 1;
                    d[i * ns + j] = if let Some(prev) = &state.prev {
                        (prev[i] - prev[j]).length()
                    } else if let (Some(a), Some(b)) = (tri[i], tri[j]) {
                        (a - b).length()
                    } else if path[i * ns + j].is_finite() {
                        path[i * ns + j]
                    } else {
                        0.5
                    };
                }
            }
        }

        // 2. Shape.
        let shape = classical_mds(&d, ns);

        // 4./5. Placement.
        let tri_idx: Vec<usize> = (0..ns).filter(|&i| tri[i].is_some()).collect();
        let (sites, anchored, residual) = if tri_idx.len() >= 3 {
            let src: Vec<DVec3> = tri_idx.iter().map(|&i| shape[i]).collect();
            let dst: Vec<DVec3> = tri_idx.iter().map(|&i| tri[i].unwrap()).collect();
            let w = vec![1.0; src.len()];
            let mut best: Option<(f64, Vec<DVec3>, f64)> = None;
            for reflected in [false, true] {
                let Some(fit) = fit_proper(&src, &dst, &w, reflected) else {
                    continue;
                };
                let placed: Vec<DVec3> = shape.iter().map(|p| fit.apply(*p)).collect();
                let cost = fit.rms
                    + state
                        .prev
                        .as_ref()
                        .map_or(0.0, |prev| 0.5 * rms(&placed, prev));
                if best.as_ref().is_none_or(|b| cost < b.0) {
                    best = Some((cost, placed, fit.rms));
                }
            }
            let (_, placed, r) = best.expect("a rigid fit of at least three points always exists");
            (placed, true, r)
        } else if let Some(prev) = &state.prev {
            let w = vec![1.0; ns];
            let fits: Vec<RigidFit> = [false, true]
                .iter()
                .filter_map(|&r| fit_proper(&shape, prev, &w, r))
                .collect();
            let fit = fits
                .into_iter()
                .min_by(|a, b| a.rms.total_cmp(&b.rms))
                .expect("fit to previous pose");
            (
                shape.iter().map(|p| fit.apply(*p)).collect(),
                state.anchored,
                fit.rms,
            )
        } else {
            let lift = self.anchors.centroid() + DVec3::new(0.0, 1.0, 0.0);
            (shape.iter().map(|p| *p + lift).collect(), false, 0.0)
        };
        if sites.iter().any(|p| !p.is_finite()) {
            // Never hand out NaN: hold the last good pose instead.
            return match &state.prev {
                Some(prev) => Ok(make_pose(prev, 0.0, state.anchored)),
                None => Err(SolveError::NotEnoughData {
                    subject,
                    measured,
                    t: frame.t,
                }),
            };
        }
        let expected = ns * (ns - 1) / 2 + 3 * ns;
        let coverage = measured as f64 / expected as f64;
        let confidence =
            (coverage / (1.0 + residual / 0.05) * if filled > 0 { 0.8 } else { 1.0 }) as f32;
        state.prev = Some(sites.clone());
        state.anchored = anchored;
        Ok(make_pose(&sites, confidence, anchored))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body() -> Vec<DVec3> {
        vec![
            DVec3::new(1.5, 1.0, 1.5),
            DVec3::new(1.52, 1.62, 1.48),
            DVec3::new(1.8, 1.0, 1.6),
            DVec3::new(1.2, 1.05, 1.4),
            DVec3::new(1.6, 0.04, 1.65),
            DVec3::new(1.4, 0.05, 1.45),
        ]
    }

    #[test]
    fn mds_reproduces_distances() {
        let b = body();
        let n = b.len();
        let d: Vec<f64> = (0..n * n).map(|k| (b[k / n] - b[k % n]).length()).collect();
        let x = classical_mds(&d, n);
        for i in 0..n {
            for j in 0..n {
                assert!(((x[i] - x[j]).length() - d[i * n + j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn clean_frame_is_reconstructed_exactly_in_the_world_frame() {
        let anchors = Anchors::square(3.0);
        let mut s = MdsProcrustes::new(SensorLayout::feet(), anchors.clone());
        let b = body();
        let pose = s
            .step(0, &PwdFrame::from_positions(0.0, &b, &anchors))
            .unwrap();
        assert!(pose.world_anchored);
        for (k, &j) in SensorLayout::feet().site_joints().iter().enumerate() {
            assert!(
                (pose.joints[j] - b[k]).length() < 1e-6,
                "site {k}: {:?} vs {:?}",
                pose.joints[j],
                b[k]
            );
            assert!(pose.valid[j]);
        }
        assert_eq!(pose.valid.iter().filter(|v| **v).count(), 6);
        assert!(pose.confidence > 0.99);
    }

    #[test]
    fn masked_pairs_and_empty_frames_are_handled_without_nan() {
        let anchors = Anchors::square(3.0);
        let mut s = MdsProcrustes::new(SensorLayout::feet(), anchors.clone());
        let b = body();
        let empty = PwdFrame::new(0.0, 6, &anchors);
        assert!(matches!(
            s.step(0, &empty),
            Err(SolveError::NotEnoughData { .. })
        ));
        let mut f = PwdFrame::from_positions(0.0, &b, &anchors);
        f.clear(0, 1);
        f.clear(4, 5);
        f.clear(2, 6);
        let pose = s.step(0, &f).unwrap();
        assert!(pose.joints.iter().all(|p| p.is_finite()));
        for (k, &j) in SensorLayout::feet().site_joints().iter().enumerate() {
            assert!((pose.joints[j] - b[k]).length() < 0.05, "site {k}");
        }
        let held = s.step(0, &PwdFrame::new(0.1, 6, &anchors)).unwrap();
        assert_eq!(held.confidence, 0.0);
        assert_eq!(held.joints, pose.joints);
        assert!(matches!(
            s.step(0, &PwdFrame::new(0.1, 5, &anchors)),
            Err(SolveError::WrongShape { .. })
        ));
    }
}
