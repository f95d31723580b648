"""The reference live loop of the ONNX contract (docs/wip-contract.md), one frame at a time, in numpy
(and torch for the measured prior and the site fusion).

This is the behaviour the Rust runtime (`plugin/solve/wip/`) must reproduce, step for step: sanitising a
measurement (non-finite or negative distances are masked), the running head-pelvis scale, the start-up
seed, the history windows and their measured priors, the site fusion, and the pose smoothing (a One-Euro
filter per joint). `fixture` records its outputs for the Rust parity test.

`StreamRunner(run_fn, meta, anchors)`: `run_fn(prev_pwd, meas_pwd, meas_mask, meas_pos, meas_avail) -> (pose,
pwd)`, or `(pose, pwd, sigma)` for a graph with the version-3 `sigma` output, runs the graph (an onnxruntime session or the PyTorch module); `meta` is the model's metadata dict. Each
frame's measured prior (`meas_pos`, `meas_avail`) is computed once, when the frame arrives, with the settings
of the metadata's `measured_prior` (`model.measured_prior`, in torch).
"""

import json

import numpy as np

import torch

from .fusion import fuse, site_limbs
from .model import DAMPING, LEVENBERG, MIN_HEIGHT, SITE_WEIGHT, measured_prior
from .skeleton import SMPL24_PARENTS


class OneEuro:
    """A One-Euro filter over every joint of a pose (plugin/solve/smoothing.rs does the same arithmetic):
    the cut-off is `min_cutoff` Hz at rest and rises by `beta` Hz per m/s of the joint's filtered speed,
    which is itself low-passed at `dcut` Hz. The first pose passes through."""

    MIN_STEP_S = 1e-4

    def __init__(self, min_cutoff: float, beta: float, dcut: float = 1.0):
        self.min_cutoff, self.beta, self.dcut = min_cutoff, beta, dcut
        self.x = self.v = self.t = None

    @staticmethod
    def alpha(cutoff, dt):
        return 1.0 / (1.0 + 1.0 / (2 * np.pi * cutoff * dt))

    def __call__(self, t: float, raw: np.ndarray) -> np.ndarray:
        """raw [N,3] metres at time t (seconds) -> smoothed [N,3]."""
        if self.x is None or self.x.shape != raw.shape:
            self.x, self.v, self.t = raw.astype(np.float64).copy(), np.zeros_like(raw, dtype=np.float64), t
            return self.x.copy()
        dt = max(t - self.t, self.MIN_STEP_S)
        self.t = t
        self.v = self.v + self.alpha(self.dcut, dt) * ((raw - self.x) / dt - self.v)
        cutoff = self.min_cutoff + self.beta * np.linalg.norm(self.v, axis=-1, keepdims=True)
        self.x = self.x + self.alpha(cutoff, dt) * (raw - self.x)
        return self.x.copy()


def anchor_pwd(anchors: np.ndarray) -> np.ndarray:
    diff = anchors[:, None] - anchors[None]
    return np.sqrt((diff * diff).sum(-1))


class StreamRunner:
    """One subject's live state over a model: feed `step(distances, mask)` one frame at a time."""

    def __init__(self, run_fn, meta: dict, anchors, smoothing=None, fusion_sigma_m=None):
        """`smoothing`: None (off) or (min_cutoff_hz, beta, derivative_cutoff_hz) of a One-Euro filter.
        `fusion_sigma_m`: None (off) or the network σ of the runtime's measured-site fusion (WiP-H only)."""
        self.run_fn = run_fn
        self.variant = meta["variant"]
        self.window = int(meta["window"])
        self.nodes = len(json.loads(meta["node_names"]))
        self.meas_nodes = len(json.loads(meta["measured_nodes"]))
        self.seed_body = np.array(json.loads(meta["seed_body_pwd"]), dtype=np.float64) if self.variant == "wip-h" else None
        self.nearest = json.loads(meta["nearest_site"]) if self.variant == "wip-h" else None
        self.anchors = np.asarray(anchors, dtype=np.float64)
        self.smoother = OneEuro(*smoothing) if smoothing else None
        if fusion_sigma_m is not None and self.variant != "wip-h":
            raise ValueError("site fusion is implemented here for WiP-H only")
        self.fusion_sigma_m = fusion_sigma_m
        if fusion_sigma_m is not None:
            names = json.loads(meta["node_names"])
            self.sites = [names.index(n) for n in json.loads(meta["measured_nodes"])[:-3]]
            self.limbs = site_limbs(SMPL24_PARENTS, self.sites)
        self.prior = json.loads(meta["measured_prior"])
        # `model.measured_prior` has these constants built in; a file stating others cannot be reproduced here.
        p = self.prior
        constants = (p["site_weight"], p["damping"], p["levenberg"], p["min_height"])
        if constants != (SITE_WEIGHT, DAMPING, LEVENBERG, MIN_HEIGHT):
            raise ValueError(f"measured_prior {p} has constants this version does not implement")
        self.scale_sum, self.scale_count = 0.0, 0
        self.prev = self.meas = self.mask = self.pos = self.avail = None
        self.last = None
        self.last_sigma = None  # the model's σ per node of the last run, metres (graphs with `sigma`)

    def _seed(self, cur, cur_mask):
        m = self.meas_nodes
        ns = m - 3
        if self.variant == "wip-si":
            return cur.copy()
        n = self.nodes
        d = np.zeros((n, n))
        nb = n - 3
        d[:nb, :nb] = self.seed_body
        for a in range(3):
            col = cur[:ns, ns + a]
            valid = cur_mask[:ns, ns + a]
            fallback = col[valid].mean() if valid.any() else float(np.linalg.norm(self.anchors[a] - self.anchors.mean(0))) / self.scale()
            for j in range(nb):
                s = self.nearest[j]
                d[j, nb + a] = col[s] if valid[s] else fallback
                d[nb + a, j] = d[j, nb + a]
        d[nb:, nb:] = cur[ns:, ns:]
        return d

    def _fuse(self, pose, cur, cur_mask, s):
        """The runtime's measured-site fusion of one normalised pose [N,3] (`fusion.fuse`)."""
        t = lambda a: torch.from_numpy(np.asarray(a, dtype=np.float64))[None, None]  # noqa: E731
        out = fuse(t(pose), t(cur), t(cur_mask), torch.tensor([s], dtype=torch.float64), self.fusion_sigma_m,
                   self.sites, self.limbs, self.nodes - 3)
        return out[0, 0].numpy()

    def scale(self):
        return self.scale_sum / self.scale_count

    def _prior(self, cur, cur_mask):
        """The measured prior of one normalised measurement [M,M]: positions [M,3], availability [M]."""
        p = self.prior
        with torch.no_grad():
            pos, avail = measured_prior(torch.from_numpy(cur)[None, None], torch.from_numpy(cur_mask)[None, None],
                                        p["refine_steps"], p["partial_sites"], p["root_weight"])
        return pos[0, 0].numpy(), avail[0, 0].numpy()

    def step(self, distances, mask, t: float):
        """distances [M,M] metres, mask [M,M] bool at time t (seconds) -> pose [N,3] in metres (anchor frame),
        or None before the first valid pelvis-head distance. A frame without any valid measured pair holds the
        last pose."""
        m = self.meas_nodes
        ns = m - 3
        d = np.array(distances, dtype=np.float64)
        ok = np.array(mask, dtype=bool) & np.isfinite(d) & (d >= 0)
        ok = ok & ok.T
        d = np.where(ok, d, 0.0)
        rig = anchor_pwd(self.anchors)
        d[ns:, ns:] = rig
        ok[ns:, ns:] = True
        np.fill_diagonal(d, 0.0)
        np.fill_diagonal(ok, True)
        if not ok[:ns].sum() > ns:  # no measured pair at all: hold the last pose, history untouched
            return self.last
        if ok[0, 1] and d[0, 1] > 0:
            self.scale_sum += d[0, 1]
            self.scale_count += 1
        if self.scale_count == 0:
            return None
        s = self.scale()
        cur = (d / s).astype(np.float32)
        cur_mask = ok.astype(np.float32)
        pos, avail = self._prior(cur, cur_mask)
        if self.prev is None:
            seed = self._seed(cur.astype(np.float64), ok).astype(np.float32)
            self.prev = np.repeat(seed[None], self.window, 0)
            self.meas = np.repeat(cur[None], self.window, 0)
            self.mask = np.repeat(cur_mask[None], self.window, 0)
            self.pos = np.repeat(pos[None], self.window, 0)
            self.avail = np.repeat(avail[None], self.window, 0)
        else:
            self.meas = np.concatenate([self.meas[1:], cur[None]], 0)
            self.mask = np.concatenate([self.mask[1:], cur_mask[None]], 0)
            self.pos = np.concatenate([self.pos[1:], pos[None]], 0)
            self.avail = np.concatenate([self.avail[1:], avail[None]], 0)
        out = self.run_fn(self.prev[None], self.meas[None], self.mask[None], self.pos[None], self.avail[None])
        pose, pwd = np.asarray(out[0])[0], np.asarray(out[1])[0]
        if len(out) > 2:
            self.last_sigma = np.asarray(out[2])[0].astype(np.float64) * s
        self.prev = np.concatenate([self.prev[1:], pwd[None].astype(np.float32)], 0)
        if self.fusion_sigma_m is not None:
            pose = self._fuse(pose, cur, cur_mask, s)
        raw = pose.astype(np.float64) * s
        self.last = self.smoother(t, raw) if self.smoother else raw
        return self.last


def onnx_runner(path: str):
    """`run_fn` and metadata of an ONNX file through onnxruntime (one thread)."""
    import onnx
    import onnxruntime as ort

    meta = {p.key: p.value for p in onnx.load(path).metadata_props}
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])

    outputs = [o.name for o in sess.get_outputs() if o.name in ("pose", "pwd", "sigma")]

    def run(prev, meas, mask, pos, avail):
        feeds = {"prev_pwd": prev, "meas_pwd": meas, "meas_mask": mask, "meas_pos": pos, "meas_avail": avail}
        return sess.run(outputs, feeds)

    return run, meta
