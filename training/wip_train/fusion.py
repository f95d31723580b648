"""Measured-site fusion, the Rust runtime's output stage (`plugin/solve/site_fusion.rs`), in torch.

The runtime combines each raw pose's sensor sites with where that frame's ranges put them (least squares
over all valid ranges, weighted by the frame's range residual) before smoothing. Training *through* it
(`fusion_sigma_m` in the config) puts the losses on the fused pose, so the network learns what the ranges
do not already give. The arithmetic follows the Rust code step by step; `tests/test_fusion.py` holds the
two to the same cases.

All in normalised units (head-pelvis distance = 1) except `sigma_m` and the 1 mm residual floor, which are
metres and are divided by each window's `scale` (metres per unit).
"""

import torch

from .model import refine_sites, trilaterate
from .skeleton import LAYOUTS, SMPL24_PARENTS

SITE_SITE_WEIGHT = 0.5
LS_STEPS = 4
MIN_RESIDUAL_M = 1e-3


def site_limbs(parents, sites):
    """Per site (site 0, the root, has none): (chain, below) as `SiteLimb::of_layout` builds them — the site,
    then its ancestors up to the limb's fixed first joint (last), and the joints below the site."""
    children = {j: [c for c in range(len(parents)) if parents[c] == j] for j in range(len(parents))}
    limbs = [([], [])]
    for site in sites[1:]:
        chain, j = [site], site
        while parents[j] is not None and parents[j] >= 0:
            p = parents[j]
            chain.append(p)
            g = parents[p]
            first = len(children[p]) > 1 or p in sites or g is None or g < 0 or len(children[g]) > 1
            if first:
                break
            j = p
        below, stack = [], list(children[site])
        while stack:
            c = stack.pop()
            if c in sites:
                continue
            below.append(c)
            stack.extend(children[c])
        limbs.append((chain, below))
    return limbs


def measure_sites(meas, mask):
    """Least-squares site positions [B,T,S,3] and their information [B,T,S,3,3] (1/unit²; zero for a site
    without all three anchor ranges) from a measurement [B,T,M,M] and its mask; also the residual [B,T]."""
    ns = meas.shape[-1] - 3
    pos, avail = trilaterate(meas, mask)
    usable = mask * avail.unsqueeze(-1) * avail.unsqueeze(-2)
    pos = refine_sites(pos, meas, usable, LS_STEPS)
    w = torch.ones(meas.shape[-1], dtype=meas.dtype, device=meas.device)
    w[:ns] = SITE_SITE_WEIGHT
    eye = torch.eye(ns, meas.shape[-1], dtype=meas.dtype, device=meas.device)
    w = w * (1 - eye) * usable[..., :ns, :]  # [B,T,S,M]
    diff = pos[..., :ns, None, :] - pos[..., None, :, :]
    dist = torch.sqrt((diff * diff).sum(-1) + 1e-12)
    resid2 = (w * (dist - meas[..., :ns, :]) ** 2).sum((-1, -2)) / w.sum((-1, -2)).clamp(min=1e-9)
    unit = diff / dist.unsqueeze(-1)
    normal = torch.einsum("...ij,...ijk,...ijl->...ikl", w, unit, unit)
    return pos[..., :ns, :], normal, resid2


def fuse(pose, meas, mask, scale, sigma_m: float, sites, limbs, body: int):
    """The fused pose [B,T,N,3]: `pose` (normalised, anchor frame) with each site combined with its
    measurement, the root's correction moving the first `body` nodes, the others' spreading along `limbs`."""
    m, normal, resid2 = measure_sites(meas, mask)
    scale = scale.reshape(-1, *([1] * (resid2.dim() - 1)))
    floor = (MIN_RESIDUAL_M / scale) ** 2
    info = normal / torch.maximum(resid2, floor)[..., None, None, None]
    prior = (1.0 / (sigma_m / scale) ** 2)[..., None, None, None]
    eye = torch.eye(3, dtype=pose.dtype, device=pose.device)
    net = pose[..., sites, :]
    a = info + prior * eye
    b = (info @ m.unsqueeze(-1)).squeeze(-1) + prior[..., 0] * net
    target = torch.linalg.solve(a, b.unsqueeze(-1)).squeeze(-1)  # [B,T,S,3]
    # A site without a measurement (zero information) is not corrected: it moves with the body, as in Rust.
    placed = (normal.abs().sum((-1, -2)) > 0).unsqueeze(-1).to(pose.dtype)
    out = pose.clone()
    out[..., :body, :] = out[..., :body, :] + (target[..., :1, :] - net[..., :1, :]) * placed[..., :1, :]
    for k in range(1, len(sites)):
        chain, below = limbs[k]
        delta = (target[..., k, :] - out[..., sites[k], :]) * placed[..., k, :]
        if not chain:
            out[..., sites[k], :] = out[..., sites[k], :] + delta
            continue
        bones = [(out[..., chain[i], :] - out[..., chain[i + 1], :]).norm(dim=-1) for i in range(len(chain) - 1)]
        total = sum(bones).clamp(min=1e-9)
        from_root = total
        moved = out.clone()
        for i, joint in enumerate(chain[:-1]):
            moved[..., joint, :] = out[..., joint, :] + (from_root / total).unsqueeze(-1) * delta
            from_root = from_root - bones[i]
        for joint in below:
            moved[..., joint, :] = out[..., joint, :] + delta
        out = moved
    return out


def fuse_for(cfg, pose, meas, mask, scale):
    """`fuse` with a WiP-H config's layout and `fusion_sigma_m` (the SMPL-24 body is the first 24 nodes)."""
    sites = LAYOUTS[cfg["layout"]]
    return fuse(pose, meas, mask, scale, cfg["fusion_sigma_m"], sites, site_limbs(SMPL24_PARENTS, sites), 24)
