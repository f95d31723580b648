"""Training windows from a `wip-mocap dataset build` .npz, with augmentation and simulated measurements.

A window of T positions needs T+1 frames: position t holds the (teacher-forced) full PWD of frame t and the
measurement of frame t+1, and its target is frame t+1. Augmentations, each aimed at what one lab's data
cannot give (a model trained on one lab's motion generalises badly to another's): time warping (0.8-1.25x), left/right mirroring,
per-bone length scaling (+-10 %, symmetric), subject height 1.4-2.0 m, random yaw, placement anywhere around
the anchors, anchor spacing 1-5 m on each axis, jitter on the teacher-forced history, random pair dropout.
Noise on measured pairs follows the paper's eq. 15 (N(0, sigma^2) per pair and frame, averaged over a
centred window of w frames). Scale normalisation: all distances divided by the window's mean measured
head-pelvis distance.
"""

import numpy as np

from .skeleton import BONES, LAYOUTS, MIRROR, SMPL24_PARENTS


class MotionData:
    """Clips of one split of an .npz dataset."""

    def __init__(self, path: str, split: str | None = None, min_frames: int = 40):
        z = np.load(path)
        joints = z["joints"].astype(np.float32)
        self.fps = float(z["fps"])
        self.clips = []
        self.names = []
        for s, n, sp, name in zip(z["clip_start"], z["clip_frames"], z["clip_split"], z["clip_source"]):
            if split is not None and str(sp) != split:
                continue
            if n < min_frames:
                continue
            self.clips.append(joints[s : s + n])
            self.names.append(str(name))
        if not self.clips:
            raise ValueError(f"{path}: no clips in split {split!r} with at least {min_frames} frames")
        self.frames = np.array([len(c) for c in self.clips], dtype=np.float64)

    def __len__(self):
        return len(self.clips)


def pwd_np(p):
    d = p[..., :, None, :] - p[..., None, :, :]
    return np.sqrt((d * d).sum(-1))


def paper_noise(rng, shape, sigma, window):
    """Eq. 15 noise for `shape` = (T, M, M): per pair and frame, centred moving average over `window` frames."""
    t = shape[0]
    half = window // 2
    raw = rng.normal(0.0, sigma, size=(t + 2 * half,) + shape[1:])
    c = np.cumsum(np.concatenate([np.zeros((1,) + shape[1:]), raw]), axis=0)
    avg = (c[window:] - c[:-window]) / window
    avg = np.triu(avg, 1)
    return avg + np.swapaxes(avg, -1, -2)


class WindowSampler:
    """Draws augmented training windows.

    `variant` is "h" (24 joints + anchors) or "si" (the layout's sites + anchors, sites randomly permuted).
    """

    def __init__(self, data: MotionData, window: int, layout: str = "feet", variant: str = "h", noise_sigma: float = 0.15,
                 noise_window: int = 5, noise_prob: float = 1.0, dropout_max: float = 0.3, augment: bool = True, seed: int = 0):
        self.data, self.window, self.variant = data, window, variant
        self.sites = LAYOUTS[layout]
        self.noise_sigma, self.noise_window, self.noise_prob = noise_sigma, noise_window, noise_prob
        self.dropout_max, self.augment = dropout_max, augment
        self.rng = np.random.default_rng(seed)
        self.p = data.frames / data.frames.sum()
        # Bone pairs share a scale factor with their mirror image.
        self.bone_group = {}
        for p, c in BONES:
            key = min(c, MIRROR[c])
            self.bone_group.setdefault(key, len(self.bone_group))

    def _frames(self):
        rng, t = self.rng, self.window + 1
        while True:
            k = rng.choice(len(self.data.clips), p=self.p)
            clip = self.data.clips[k]
            speed = rng.uniform(0.8, 1.25) if self.augment else 1.0
            span = (t - 1) * speed
            if len(clip) - 1 > span:
                break
        start = rng.uniform(0, len(clip) - 1 - span)
        x = start + np.arange(t) * speed
        i = np.minimum(np.floor(x).astype(int), len(clip) - 2)
        a = (x - i)[:, None, None].astype(np.float32)
        return clip[i] * (1 - a) + clip[i + 1] * a

    def _augment(self, j):
        rng = self.rng
        if rng.random() < 0.5:
            j = j[:, MIRROR].copy()
            j[..., 0] *= -1
        # Per-bone lengths (symmetric) and overall height, rebuilt down the tree.
        scale = rng.uniform(1.4, 2.0) / 1.7
        bone_s = np.clip(rng.normal(1.0, 0.06, size=len(self.bone_group)), 0.88, 1.12)
        out = j.copy()
        out[:, 0, 1] = j[:, 0, 1] * scale  # the pelvis height follows the legs
        for c, p in enumerate(SMPL24_PARENTS):
            if p < 0:
                continue
            f = bone_s[self.bone_group[min(c, MIRROR[c])]] * scale
            out[:, c] = out[:, p] + f * (j[:, c] - j[:, p])
        # Feet back on the floor: the lowest joint rests where it rested before scaling.
        out[..., 1] -= np.percentile(out[..., 1].min(axis=1), 5) - np.percentile(j[..., 1].min(axis=1), 5)
        # Yaw about the window's mean pelvis, then placement around the anchors.
        yaw = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        centre = out[:, 0].mean(0)
        rel = out - np.array([centre[0], 0, centre[2]], dtype=np.float32)
        x = c * rel[..., 0] + s * rel[..., 2]
        z = -s * rel[..., 0] + c * rel[..., 2]
        rel[..., 0], rel[..., 2] = x, z
        return rel

    def sample(self, batch: int):
        """Returns a dict of float32 arrays: prev_pwd [B,T,N,N], meas_pwd [B,T,M,M], meas_mask, target [B,T,N,3],
        scale [B] (metres per normalised unit), anchors [B,3,3] (normalised)."""
        rng, t = self.rng, self.window
        out = {k: [] for k in ("prev_pwd", "meas_pwd", "meas_mask", "target", "scale", "anchors")}
        for _ in range(batch):
            j = self._frames()
            j = self._augment(j) if self.augment else j - np.array([j[:, 0, 0].mean(), 0, j[:, 0, 2].mean()], dtype=np.float32)
            ax, az = (rng.uniform(1.0, 5.0), rng.uniform(1.0, 5.0)) if self.augment else (3.0, 3.0)
            anchors = np.array([[0, 0, 0], [ax, 0, 0], [0, 0, az]], dtype=np.float32)
            place = np.array([rng.uniform(-0.3, ax + 0.3), 0, rng.uniform(-0.3, az + 0.3)] if self.augment else [ax / 3, 0, az / 3], dtype=np.float32)
            j = j + place
            body = j if self.variant == "h" else j[:, self.sites]
            if self.variant == "si":
                body = body[:, rng.permutation(body.shape[1])] if self.augment else body
            nodes = np.concatenate([body, np.broadcast_to(anchors, (t + 1, 3, 3))], axis=1)
            meas_nodes = np.concatenate([j[:, self.sites] if self.variant == "h" else body, np.broadcast_to(anchors, (t + 1, 3, 3))], axis=1)
            d_true = pwd_np(meas_nodes[1:])
            m = d_true.shape[1]
            d = d_true.copy()
            if rng.random() < self.noise_prob and self.noise_sigma > 0:
                d = d + paper_noise(rng, d.shape, self.noise_sigma, self.noise_window)
            d[:, -3:, -3:] = d_true[:, -3:, -3:]
            d = np.maximum(d, 0.0)
            mask = np.ones_like(d)
            rate = rng.uniform(0, self.dropout_max) if (self.augment and rng.random() < 0.5) else 0.0
            if rate > 0:
                drop = np.triu(rng.random(d.shape) < rate, 1)
                drop = drop | np.swapaxes(drop, -1, -2)
                drop[:, -3:, -3:] = False
                mask[drop] = 0.0
            # Scale: mean measured pelvis-head distance over the window (sites 0 and 1 of every layout).
            ph = d[:, 0, 1][mask[:, 0, 1] > 0]
            scale = float(ph.mean()) if len(ph) else float(d_true[:, 0, 1].mean())
            scale = max(scale, 0.2)
            hist = nodes[:-1].copy()
            if self.augment:
                # The history at run time is the model's own output: jitter it by a random amount (up to 8 % of
                # the head-pelvis distance) so the network learns to lean on the measurement.
                hist[:, :-3] += rng.normal(0, rng.uniform(0.0, 0.08) * scale, size=hist[:, :-3].shape).astype(np.float32)
            out["prev_pwd"].append(pwd_np(hist) / scale)
            out["meas_pwd"].append(d * mask / scale)
            out["meas_mask"].append(mask)
            out["target"].append(nodes[1:] / scale)
            out["scale"].append(scale)
            out["anchors"].append(anchors / scale)
        return {k: np.asarray(v, dtype=np.float32) for k, v in out.items()}

