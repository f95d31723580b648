"""The paper's losses (weights from the paper), plus a direct position term (beyond the paper).

All in normalised units (head-pelvis distance = 1). `pose`, `target`: [B,T,N,3] with the anchors as the
last three nodes; `pwd`: [B,T,N,N] from the PWD head.
- L_pd   = MSE(pwd(P^), D)             1.0
- L_dd   = MSE(D^, D)                  1.0
- L_cons = MSE(pwd(P^), D^)            0.5
- L_refs = MSE(P^_anchors, anchors)    0.5
- R_grav = mean max(0, -y)             0.05
- L_velo = MSE(dP^/dt, dP/dt)          0.1 (stage II)
- L_rig  = MSE of SMPL bone lengths    1.0 (full-body variant)
- L_pos  = MSE(P^, P)                  1.0 (ours: speeds up convergence and fixes the mirror ambiguity)
- L_pe   = mean ‖(P^ − P^_root) − (P − P_root)‖ over the body nodes   0 (ours, off by default)
- L_ee   = the same over the end-effectors (`ee`, node indices)       0 (ours, off by default)

Beside these, `gaussian_nll` trains an uncertainty head: each body node's error as an isotropic 3-D Gaussian
with the predicted σ.

L_pe and L_ee are the PE and EEE metrics themselves (root-aligned, not squared): MSE weighs a few large
errors most, the metrics weigh every frame's error alike.
"""

import torch

from .model import pairwise_distances
from .skeleton import BONES

WEIGHTS = {"pd": 1.0, "dd": 1.0, "cons": 0.5, "refs": 0.5, "grav": 0.05, "velo": 0.1, "rig": 1.0, "pos": 1.0,
           "pe": 0.0, "ee": 0.0}


def losses(pose, pwd, target, stage: int = 1, full_body: bool = True, weights=None, ee=None):
    """Returns (total, dict of terms). `ee`: the end-effector node indices L_ee averages over (node 0 is the
    root); terms whose weight is 0 are not computed."""
    w = dict(WEIGHTS, **(weights or {}))
    d_true = pairwise_distances(target)
    d_pose = pairwise_distances(pose)
    terms = {
        "pd": ((d_pose - d_true) ** 2).mean(),
        "dd": ((pwd - d_true) ** 2).mean(),
        "cons": ((d_pose - pwd) ** 2).mean(),
        "refs": ((pose[..., -3:, :] - target[..., -3:, :]) ** 2).mean(),
        "grav": torch.relu(-pose[..., 1]).mean(),
        "pos": ((pose - target) ** 2).mean(),
    }
    if stage >= 2 and pose.shape[1] > 1:
        terms["velo"] = (((pose[:, 1:] - pose[:, :-1]) - (target[:, 1:] - target[:, :-1])) ** 2).mean()
    if full_body:
        p, c = zip(*BONES)
        lp = (pose[..., list(c), :] - pose[..., list(p), :]).norm(dim=-1)
        lt = (target[..., list(c), :] - target[..., list(p), :]).norm(dim=-1)
        terms["rig"] = ((lp - lt) ** 2).mean()
    if w["pe"] > 0 or w["ee"] > 0:
        body = pose.shape[-2] - 3
        err = ((pose[..., :body, :] - pose[..., :1, :]) - (target[..., :body, :] - target[..., :1, :])).norm(dim=-1)
        if w["pe"] > 0:
            terms["pe"] = err.mean()
        if w["ee"] > 0:
            if not ee:
                raise ValueError("loss weight ee > 0 needs the end-effector indices (ee=...)")
            terms["ee"] = err[..., list(ee)].mean()
    total = sum(w[k] * v for k, v in terms.items())
    return total, terms


def gaussian_nll(pose, sigma, target, body: int):
    """Mean negative log-likelihood (constant dropped) of the body nodes' errors under isotropic 3-D
    Gaussians with the predicted σ [B,T,N]: 3·log σ + ‖P^ − P‖² / (2σ²). The pose is detached: the head
    learns how wrong the pose is, never to move the pose to suit its σ."""
    sq = ((pose[..., :body, :].detach() - target[..., :body, :]) ** 2).sum(-1)
    s = sigma[..., :body]
    return (3.0 * torch.log(s) + sq / (2.0 * s * s)).mean()
