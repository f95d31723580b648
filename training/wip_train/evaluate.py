"""Autoregressive evaluation, following the project's metric definitions (docs/metrics.md).

The model's own PWD outputs are fed back as history (no teacher forcing). Clips are cut into segments of
`length` frames that run independently from a cold start (batched), each placed with its mean pelvis over
the centroid of a 3 m anchor square, as `wip-mocap eval` does.

Start-up rule (also part of the ONNX contract, for the Rust runtime): with no history, every history slot
is the seed PWD — body-body entries from the model's `seed_body_pwd` (the training set's mean normalised
body PWD), body-anchor entries from the measured distance of each joint's `nearest_site`, anchor-anchor
entries from the rig — and every measurement slot is the first measurement.

`python -m wip_train.evaluate --ckpt runs/X/best.pt --data ../data/cmu.npz [--split val] [--noise paper|clean]`
`python -m wip_train.evaluate --prior --data ../data/bandai.npz --split val` (the measured prior's site errors)
"""

import argparse
import json

import numpy as np
import torch

from .config import load_checkpoint
from .data import MotionData, paper_noise, pwd_np
from .fusion import fuse_for
from .skeleton import LAYOUTS, end_effector_nodes


def segments_of(data: MotionData, length: int, count: int | None, seed: int):
    """Segments of `length` frames: `count` random ones (fixed seed) or, with None, every clip cut end to end."""
    segs = []
    if count is None:
        for c in data.clips:
            for s in range(0, len(c) - length + 1, length):
                segs.append(c[s : s + length])
        return segs
    rng = np.random.default_rng(seed)
    long_enough = [c for c in data.clips if len(c) >= length]
    for _ in range(count):
        c = long_enough[rng.integers(len(long_enough))]
        s = rng.integers(0, len(c) - length + 1)
        segs.append(c[s : s + length])
    return segs


def seed_history(model, meas, anchors_n, variant):
    """The start-up PWD [B,N,N] (normalised) from the first measurement [B,M,M] (normalised)."""
    b, m = meas.shape[0], meas.shape[1]
    ns = m - 3
    if variant == "si":
        return meas.copy()
    body = model.seed_body_pwd.cpu().numpy()
    nearest = model.nearest_site.cpu().numpy()
    n = 27
    d = np.zeros((b, n, n), dtype=np.float32)
    d[:, :24, :24] = body
    site_anchor = meas[:, :ns, ns:]  # [B, Js, 3]
    d[:, :24, 24:] = site_anchor[:, nearest]
    d[:, 24:, :24] = np.swapaxes(d[:, :24, 24:], 1, 2)
    d[:, 24:, 24:] = pwd_np(anchors_n)
    return d


def anchor_square(spacing: float = 3.0):
    return np.array([[0, 0, 0], [spacing, 0, 0], [0, 0, spacing]], dtype=np.float32)


def measure_segment(seg, sites, anchors, rng, noise: bool, sigma: float = 0.15, window: int = 5):
    """One segment [F,24,3] placed with its mean pelvis over the anchors' centroid; returns the placed joints
    [F,24,3] and the measurement [F,M,M] of its sites and the anchors (eq.-15 noise when `noise`), metres."""
    centroid = anchors.mean(0)
    j = seg - np.array([seg[:, 0, 0].mean() - centroid[0], 0, seg[:, 0, 2].mean() - centroid[2]], dtype=np.float32)
    d = pwd_np(np.concatenate([j[:, sites], np.broadcast_to(anchors, (len(j), 3, 3))], axis=1))
    if noise:
        dn = d + paper_noise(rng, d.shape, sigma, window)
        dn[:, -3:, -3:] = d[:, -3:, -3:]
        d = np.maximum(dn, 0)
    return j, d.astype(np.float32)


@torch.no_grad()
def run_autoregressive(model, cfg, segs, noise: bool, seed: int, spacing: float = 3.0):
    """Runs segments [S,F,24,3] (metres) through the model; returns predicted [S,F,N,3], truth nodes (metres),
    the noisy measurements [S,F,M,M] it was given (metres), and each node's predicted σ [S,F,N] (metres) for a
    model with an uncertainty head (else None)."""
    rng = np.random.default_rng(seed)
    sites = LAYOUTS[cfg["layout"]]
    w = cfg["window"]
    variant = cfg["variant"]
    anchors = anchor_square(spacing)
    truth, meas_all = [], []
    for seg in segs:
        j, d = measure_segment(seg, sites, anchors, rng, noise, cfg["noise_sigma"], cfg["noise_window"])
        body = j if variant == "h" else j[:, sites]
        truth.append(np.concatenate([body, np.broadcast_to(anchors, (len(j), 3, 3))], axis=1))
        meas_all.append(d)
    truth = np.stack(truth)
    meas_all = np.stack(meas_all)
    s_count, frames, m = meas_all.shape[0], meas_all.shape[1], meas_all.shape[2]
    mask = np.ones((s_count, w, m, m), dtype=np.float32)
    preds = np.zeros(truth.shape, dtype=np.float32)
    with_sigma = model.sigma_head is not None
    sigmas = np.zeros(truth.shape[:-1], dtype=np.float32) if with_sigma else None
    scale_sum = np.zeros(s_count)
    hist_pwd = meas_hist = None
    for f in range(frames):
        scale_sum += meas_all[:, f, 0, 1]
        scale = (scale_sum / (f + 1)).astype(np.float32)[:, None, None]
        cur = meas_all[:, f] / scale
        if hist_pwd is None:
            seed_pwd = seed_history(model, cur, anchors[None] / scale, variant)
            hist_pwd = np.repeat(seed_pwd[:, None], w, axis=1)
            meas_hist = np.repeat(cur[:, None], w, axis=1)
        else:
            meas_hist = np.concatenate([meas_hist[:, 1:], cur[:, None]], axis=1)
        out = model(torch.from_numpy(hist_pwd), torch.from_numpy(meas_hist), torch.from_numpy(mask), with_sigma=with_sigma)
        pose, pwd = out[0], out[1]
        if with_sigma:
            sigmas[:, f] = out[2][:, -1].numpy() * scale[:, :, 0]
        if variant == "h" and cfg.get("fusion_sigma_m", 0) > 0:
            # The runtime's output stage (never fed back): the history keeps the network's own PWD.
            pose = fuse_for(cfg, pose[:, -1:], torch.from_numpy(meas_hist[:, -1:]), torch.from_numpy(mask[:, -1:]),
                            torch.from_numpy(scale[:, 0, 0]))
        pose = pose[:, -1].numpy()
        pwd = pwd[:, -1].numpy()
        preds[:, f] = pose * scale
        hist_pwd = np.concatenate([hist_pwd[:, 1:], pwd[:, None]], axis=1)
    return preds, truth, meas_all, sigmas


# |e|/σ of an isotropic 3-D Gaussian is chi-distributed with 3 degrees of freedom: 95 % fall below this.
CHI3_95 = 2.7955


def uncertainty_metrics(pred, sigma, truth, variant: str, layout: str):
    """How well the predicted σ [S,F,N] (metres) describes the world-frame errors of the sites (the nodes
    site fusion weighs): `nll` (mean Gaussian NLL, metres, constant dropped), `z2` (mean ‖e‖²/(3σ²): 1 when
    σ is right on average, above 1 when over-confident), `cover95` (share of errors inside the 95 % radius;
    0.95 when calibrated), `sigma_cm` and `site_err_cm` (means), `corr` (Pearson correlation of σ and ‖e‖
    over site-frames: how well σ ranks the errors)."""
    sites = LAYOUTS[layout] if variant == "h" else list(range(len(LAYOUTS[layout])))
    e = np.linalg.norm(pred[..., sites, :] - truth[..., sites, :], axis=-1).astype(np.float64)
    s = sigma[..., sites].astype(np.float64)
    return {
        "nll": float((3 * np.log(s) + e**2 / (2 * s**2)).mean()),
        "z2": float((e**2 / (3 * s**2)).mean()),
        "cover95": float((e < CHI3_95 * s).mean()),
        "sigma_cm": float(s.mean() * 100),
        "site_err_cm": float(e.mean() * 100),
        "corr": float(np.corrcoef(s.ravel(), e.ravel())[0, 1]),
    }


def metrics(pred, truth, fps: float, variant: str, layout: str):
    """PE/EEE/GTE (cm), jerk (km/s^3), foot contact, over segments [S,F,N,3] in metres."""
    root, ee = 0, end_effector_nodes(variant, layout)
    body = list(range(24)) if variant == "h" else list(range(len(LAYOUTS[layout])))
    aligned = pred[..., body, :] - pred[..., root : root + 1, :] + truth[..., root : root + 1, :]
    err = np.linalg.norm(aligned - truth[..., body, :], axis=-1)
    out = {
        "frames": int(pred.shape[0] * pred.shape[1]),
        "pe_cm": float(err.mean() * 100) if variant == "h" else float("nan"),
        "eee_cm": float(err[..., [body.index(e) for e in ee]].mean() * 100),
        "gte_cm": float(np.linalg.norm(pred[..., root, :] - truth[..., root, :], axis=-1).mean() * 100),
    }

    def jerk(x):
        d = x[:, 3:] - 3 * x[:, 2:-1] + 3 * x[:, 1:-2] - x[:, :-3]
        return float(np.linalg.norm(d, axis=-1).mean() * fps**3 / 1000)

    out["jerk_km_s3"] = jerk(pred[..., body, :])
    out["jerk_truth_km_s3"] = jerk(truth[..., body, :])
    if variant == "h":
        def contact(x):
            v = np.linalg.norm(np.diff(x, axis=1), axis=-1) * fps
            v = np.concatenate([v, v[:, -1:]], axis=1)
            c = [(v[..., a] < 0.2) & (v[..., f] < 0.2) & (x[..., a, 1] < 0.1) & (x[..., f, 1] < 0.1) for a, f in ((7, 10), (8, 11))]
            return np.stack(c, -1)
        out["foot_contact"] = float((contact(pred) == contact(truth)).mean())
    return out


def mds_baseline_eee(meas, truth, layout: str, spacing: float = 3.0):
    """EEE (cm) of the geometric baseline on the same frames and the same noisy measurements: classical MDS
    of the sites, trilateration from the anchors (gravity picks y > 0), rigid fit of the MDS shape onto the
    trilaterated sites with the better of the two mirror images (as `MdsProcrustes` in the Rust core,
    without its previous-frame term)."""
    sites = LAYOUTS[layout]
    ns = len(sites)
    d = meas[..., :ns, :ns].astype(np.float64)
    n = ns
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ (d * d) @ j
    w, v = np.linalg.eigh(b)
    x = v[..., ::-1][..., :3] * np.sqrt(np.maximum(w[..., ::-1][..., :3], 0))[..., None, :]
    do, dx, dz = meas[..., :ns, ns], meas[..., :ns, ns + 1], meas[..., :ns, ns + 2]
    a = spacing
    tx = (do**2 - dx**2 + a * a) / (2 * a)
    tz = (do**2 - dz**2 + a * a) / (2 * a)
    ty = np.sqrt(np.maximum(do**2 - tx**2 - tz**2, 0))
    tri = np.stack([tx, ty, tz], -1)
    best = None
    for mirror in (1.0, -1.0):
        src = x * np.array([mirror, 1, 1])
        cs, ct = src.mean(-2, keepdims=True), tri.mean(-2, keepdims=True)
        h = np.swapaxes(src - cs, -1, -2) @ (tri - ct)
        u, _, vt = np.linalg.svd(h)
        dsign = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
        dm = np.eye(3) * np.ones(dsign.shape + (1, 1))
        dm[..., 2, 2] = dsign
        r = np.swapaxes(vt, -1, -2) @ dm @ np.swapaxes(u, -1, -2)
        placed = (r @ np.swapaxes(src - cs, -1, -2)).swapaxes(-1, -2) + ct
        res = np.linalg.norm(placed - tri, axis=-1).mean(-1)
        if best is None:
            best, best_res = placed, res
        else:
            take = (res < best_res)[..., None, None]
            best = np.where(take, placed, best)
            best_res = np.minimum(res, best_res)
    t = truth[..., sites, :]
    aligned = best - best[..., :1, :] + t[..., :1, :]
    return float(np.linalg.norm(aligned - t, axis=-1)[..., 1:].mean() * 100)


@torch.no_grad()
def prior_site_errors(data, layout="feet", iters=(0, 4), segments=48, length=150, seed=1, spacing=3.0):
    """The measured prior alone, no network: the sites' error (cm) as trilateration places them (iters 0) and
    after `refine_sites` steps, on `segments` random segments with paper noise, placed as
    `run_autoregressive` places them. EEE-style (pelvis site aligned, the other sites) and in the world frame."""
    from .model import refine_sites, trilaterate

    rng = np.random.default_rng(seed)
    sites = LAYOUTS[layout]
    anchors = anchor_square(spacing)
    meas, truth = [], []
    for seg in segments_of(data, length, segments, seed):
        j, d = measure_segment(seg, sites, anchors, rng, noise=True)
        meas.append(d)
        truth.append(j[:, sites])
    meas = torch.tensor(np.stack(meas), dtype=torch.float64)
    truth = torch.tensor(np.stack(truth), dtype=torch.float64)
    mask = torch.ones_like(meas)
    tri, _ = trilaterate(meas, mask)
    out = {}
    for k in iters:
        p = (refine_sites(tri, meas, mask, k) if k else tri)[..., : len(sites), :]
        aligned = p - p[..., :1, :] + truth[..., :1, :]
        out[k] = {"eee_cm": float((aligned - truth).norm(dim=-1)[..., 1:].mean() * 100),
                  "world_cm": float((p - truth).norm(dim=-1).mean() * 100)}
    return out


def evaluate_segments(model, cfg, data, segments=48, length=150, noise=True, seed=0):
    model.eval()
    segs = np.stack(segments_of(data, length, segments, seed))
    pred, truth, _, sigma = run_autoregressive(model, cfg, segs, noise, seed)
    out = metrics(pred, truth, data.fps, cfg["variant"], cfg["layout"])
    if sigma is not None:
        out.update(uncertainty_metrics(pred, sigma, truth, cfg["variant"], cfg["layout"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="Autoregressive evaluation of a WiP checkpoint")
    ap.add_argument("--ckpt", help="the checkpoint to evaluate (not needed with --prior)")
    ap.add_argument("--prior", action="store_true", help="evaluate only the measured prior (trilaterated and least-squares sites)")
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default=None)
    ap.add_argument("--noise", default="paper", choices=["paper", "clean"])
    ap.add_argument("--length", type=int, default=300)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.prior:
        print(json.dumps(prior_site_errors(MotionData(args.data, args.split)), indent=2))
        return
    if not args.ckpt:
        ap.error("--ckpt is required (or --prior)")
    model, cfg = load_checkpoint(args.ckpt)
    data = MotionData(args.data, args.split, min_frames=args.length)
    segs = segments_of(data, args.length, None, 0)
    results = []
    for k in range(0, len(segs), 64):
        pred, truth, meas, sigma = run_autoregressive(model, cfg, np.stack(segs[k : k + 64]), args.noise == "paper", seed=k)
        r = metrics(pred, truth, data.fps, cfg["variant"], cfg["layout"])
        if sigma is not None:
            r.update(uncertainty_metrics(pred, sigma, truth, cfg["variant"], cfg["layout"]))
        if cfg["variant"] == "h":
            r["mds_eee_cm"] = mds_baseline_eee(meas, truth, cfg["layout"])
        results.append((r, pred.shape[0]))
    total = sum(n for _, n in results)
    out = {key: sum(r[key] * n for r, n in results) / total for key in results[0][0] if key != "frames"}
    out["frames"] = sum(r["frames"] for r, _ in results)
    out.update({"segments": len(segs), "segment_frames": args.length, "noise": args.noise, "data": args.data, "split": args.split})
    print(json.dumps(out, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
