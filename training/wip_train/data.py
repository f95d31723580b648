"""Training windows from a `wip-mocap dataset build` .npz, with augmentation and simulated measurements.

A window of T positions needs T+1 frames: position t holds the (teacher-forced) full PWD of frame t and the
measurement of frame t+1, and its target is frame t+1. Augmentations, each aimed at what one lab's data
cannot give (a model trained on one lab's motion generalises badly to another's): time warping (0.8-1.25x), left/right mirroring,
per-bone length scaling (+-10 %, symmetric), subject height 1.4-2.0 m, random yaw, jitter on the teacher-forced
history, random pair dropout, and a `Distribution` of where the body and the anchors are: by default anchor
spacing 1-5 m on each axis of a right angle and the body inside their rectangle; `Distribution.wide()` gives
arbitrary anchor triangles 2-12 m a side, bodies up to 6 m beyond them, root paths that turn (a time-varying
heading) and one clip's upper body over another's lower body.
Noise on measured pairs follows the paper's eq. 15 (N(0, sigma^2) per pair and frame, averaged over a
centred window of w frames); with `body_bias_prob`, that share of the noisy windows gets ranges that err as
radios on a body do instead (`body_range_noise`: a constant offset per pair, and a positive bias where the
path crosses the body, its parameters drawn per window). Scale normalisation: all distances divided by the window's mean measured
head-pelvis distance.
"""

from dataclasses import dataclass

import numpy as np

from .skeleton import BONES, LAYOUTS, MIRROR, SITE_MIRROR, SMPL24_PARENTS, UPPER_BODY


class MotionData:
    """Clips of one split of one or more .npz datasets (`path` a file or a list of files of one frame rate and
    one kind of node). `nodes` is "smpl24" (people's joints) or the sensor layout whose sites an animal's
    dataset holds (the file's `nodes` array; files from before it are SMPL-24)."""

    def __init__(self, path: str | list, split: str | None = None, min_frames: int = 40):
        paths = [path] if isinstance(path, str) else list(path)
        self.clips = []
        self.names = []
        self.fps = None
        self.nodes = None
        for one in paths:
            z = np.load(one)
            fps = float(z["fps"])
            if self.fps is not None and fps != self.fps:
                raise ValueError(f"{one}: {fps} fps, but {paths[0]} has {self.fps}")
            self.fps = fps
            nodes = str(z["nodes"][0]) if "nodes" in z.files else "smpl24"
            if self.nodes is not None and nodes != self.nodes:
                raise ValueError(f"{one}: its nodes are {nodes!r}, but {paths[0]}'s are {self.nodes!r}")
            if nodes != "smpl24" and nodes not in SITE_MIRROR:
                raise ValueError(f"{one}: nodes {nodes!r} are neither SMPL-24 nor a known layout's sites {sorted(SITE_MIRROR)}")
            self.nodes = nodes
            joints = z["joints"].astype(np.float32)
            for s, n, sp, name in zip(z["clip_start"], z["clip_frames"], z["clip_split"], z["clip_source"]):
                if split is not None and str(sp) != split:
                    continue
                if n < min_frames:
                    continue
                self.clips.append(joints[s : s + n])
                self.names.append(str(name))
        if not self.clips:
            raise ValueError(f"{', '.join(paths)}: no clips in split {split!r} with at least {min_frames} frames")
        self.frames = np.array([len(c) for c in self.clips], dtype=np.float64)

    def __len__(self):
        return len(self.clips)


@dataclass
class Distribution:
    """Where training puts the anchors and the body, and how far the motion is varied beyond the clip.

    The default is the distribution the first shipped weights learned (right-angle anchors, body inside
    their rectangle, the clip's own path). Why wider: a performer roams past the anchors, and anchors are
    set up in whatever triangle a room allows; a network that never saw either learns to distrust ranges it
    should believe."""

    anchor_min_m: float = 1.0
    anchor_max_m: float = 5.0
    # False: anchors o, x on +X and z on +Z (a right angle). True: z anywhere 35-145 degrees from the o-x
    # side, every side within [anchor_min_m, anchor_max_m].
    triangle: bool = False
    # How far beyond the anchors' bounding box the window's mean pelvis may lie (metres).
    beyond_m: float = 0.3
    # Turn rate of the root path (rad/s, uniform in +-this) and of its change (rad/s^2): curves and turns.
    heading_rate: float = 0.0
    heading_accel: float = 0.0
    # Probability of replacing the upper body by another window's (aligned to this one's hips).
    body_mix_prob: float = 0.0

    @staticmethod
    def wide() -> "Distribution":
        return Distribution(anchor_min_m=2.0, anchor_max_m=12.0, triangle=True, beyond_m=6.0, heading_rate=1.5,
                            heading_accel=3.0, body_mix_prob=0.3)

    @staticmethod
    def from_config(cfg: dict) -> "Distribution":
        """The config's `distribution`: "narrow" (the default), "wide", or a dict of fields over the narrow one."""
        d = cfg.get("distribution", "narrow")
        if d == "narrow":
            return Distribution()
        if d == "wide":
            return Distribution.wide()
        if isinstance(d, dict):
            base = Distribution.wide() if d.get("base") == "wide" else Distribution()
            fields = {k: v for k, v in d.items() if k != "base"}
            unknown = set(fields) - set(Distribution.__dataclass_fields__)
            if unknown:
                raise ValueError(f"distribution: unknown keys {sorted(unknown)}")
            return Distribution(**{**base.__dict__, **fields})
        raise ValueError(f"distribution: expected \"narrow\", \"wide\" or an object, got {d!r}")

    def anchors(self, rng) -> np.ndarray:
        """Anchors o, x, z [3,3] on the floor in their own frame (o at the origin, x on +X, z at +Z side)."""
        lo, hi = self.anchor_min_m, self.anchor_max_m
        if not self.triangle:
            return np.array([[0, 0, 0], [rng.uniform(lo, hi), 0, 0], [0, 0, rng.uniform(lo, hi)]], dtype=np.float32)
        while True:
            a, b = rng.uniform(lo, hi), rng.uniform(lo, hi)
            ang = rng.uniform(np.radians(35), np.radians(145))
            z = np.array([b * np.cos(ang), 0.0, b * np.sin(ang)])
            if lo <= np.linalg.norm(z - np.array([a, 0, 0])) <= hi:
                return np.array([[0, 0, 0], [a, 0, 0], z], dtype=np.float32)

    def placement(self, rng, anchors: np.ndarray, grow: float = 1.0) -> np.ndarray:
        """The window's mean pelvis (on the floor): uniform over the anchors' bounding box grown by `beyond_m`
        (times `grow`: an animal scaled up roams as far in its own lengths)."""
        lo = anchors.min(0) - self.beyond_m * grow
        hi = anchors.max(0) + self.beyond_m * grow
        return np.array([rng.uniform(lo[0], hi[0]), 0.0, rng.uniform(lo[2], hi[2])], dtype=np.float32)


def yaw_about(points: np.ndarray, centre: np.ndarray, angle) -> np.ndarray:
    """`points` [..., 3] rotated about the vertical through `centre` by `angle` (scalar, or one per leading row)."""
    c, s = np.cos(angle), np.sin(angle)
    rel = points - centre
    out = rel.copy()
    out[..., 0] = c * rel[..., 0] + s * rel[..., 2]
    out[..., 2] = -s * rel[..., 0] + c * rel[..., 2]
    return out + centre


def hip_heading(j: np.ndarray) -> np.ndarray:
    """Per-frame yaw [T] of the line from the right hip to the left hip."""
    v = j[:, 1] - j[:, 2]
    return np.arctan2(-v[:, 2], v[:, 0])


def turn_path(j: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """The window `j` [T,24,3] with its root path turned: frame t's horizontal pelvis step and its body are
    rotated by `heading[t]`, so the subject walks a curve with its own speed and facing along it."""
    root = j[:, 0].copy()
    root[:, 1] = 0.0
    steps = np.diff(root, axis=0)
    steps = yaw_about(steps, np.zeros(3, dtype=np.float32), heading[1:, None][:, 0])
    new_root = np.concatenate([root[:1], root[:1] + np.cumsum(steps, axis=0)])
    body = yaw_about(j - root[:, None], np.zeros(3, dtype=np.float32), heading[:, None])
    return (body + new_root[:, None]).astype(np.float32)


def mix_upper_body(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """`lower`'s legs and pelvis with `upper`'s joints above the pelvis, hung from `lower`'s spine1 and turned
    so that both windows' hips face the same way in every frame."""
    out = lower.copy()
    turn = hip_heading(lower) - hip_heading(upper)
    rel = upper[:, UPPER_BODY] - upper[:, 3:4]
    rel = yaw_about(rel, np.zeros(3, dtype=np.float32), turn[:, None])
    out[:, UPPER_BODY] = lower[:, 3:4] + rel
    return out


def pwd_np(p):
    d = p[..., :, None, :] - p[..., None, :, :]
    return np.sqrt((d * d).sum(-1))


# Capsule radius (metres) of the bone ending at each SMPL joint, and the length at each end of a path that a
# tag on the skin leaves clear: the body the Rust simulator's realistic noise uses (`plugin/sim/body.rs`).
BONE_RADIUS_M = np.array([0.0, 0.10, 0.10, 0.13, 0.075, 0.075, 0.13, 0.05, 0.05, 0.13, 0.04, 0.04, 0.12, 0.06, 0.06,
                          0.07, 0.05, 0.05, 0.045, 0.045, 0.035, 0.035, 0.03, 0.03])
TAG_CLEARANCE_M = 0.10
_BONE_PARENT = np.array([p for p, _ in BONES])
_BONE_CHILD = np.array([c for _, c in BONES])
_BONE_RADIUS_SQ = (BONE_RADIUS_M[_BONE_CHILD] ** 2).astype(np.float32)


def blocked_lengths(joints, nodes, samples: int = 16):
    """Length (metres) of the straight path between every two of `nodes` [T, M, 3] that lies inside the body
    posed as `joints` [T, 24, 3] (SMPL-24; a capsule on each bone), [T, M, M]: sampled at `samples` points
    between the clear ends, as the Rust simulator does. Anchors are nodes like any other."""
    t, m = nodes.shape[:2]
    ia, ib = np.triu_indices(m, 1)
    a, b = nodes[:, ia].astype(np.float32), nodes[:, ib].astype(np.float32)  # [T, P, 3]
    length = np.linalg.norm(b - a, axis=-1)
    interior = length - 2 * TAG_CLEARANCE_M
    direction = (b - a) / np.maximum(length, 1e-9)[..., None]
    u = ((np.arange(samples) + 0.5) / samples).astype(np.float32)
    along = TAG_CLEARANCE_M + np.maximum(interior, 0)[..., None] * u  # [T, P, S]
    points = a[:, :, None] + direction[:, :, None] * along[..., None]  # [T, P, S, 3]
    p0 = joints[:, _BONE_PARENT].astype(np.float32)[:, None, None]  # [T, 1, 1, B, 3]
    seg = joints[:, _BONE_CHILD].astype(np.float32)[:, None, None] - p0
    rel = points[:, :, :, None] - p0  # [T, P, S, B, 3]
    along_bone = np.clip((rel * seg).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-12), 0.0, 1.0)
    dist2 = ((rel - along_bone[..., None] * seg) ** 2).sum(-1)  # [T, P, S, B]
    inside = (dist2 < _BONE_RADIUS_SQ).any(-1).mean(-1)
    out = np.zeros((t, m, m))
    out[:, ia, ib] = np.where(interior > 0, interior * inside, 0.0)
    return out + np.swapaxes(out, -1, -2)


def body_range_noise(rng, joints, nodes):
    """Range errors [T, M, M] for `nodes` [T, M, 3] worn on (and around) the body posed as `joints` [T, 24, 3],
    of the family the Rust simulator's realistic noise belongs to, its parameters drawn for this window so no
    one radio's are learned: a constant offset per pair (antenna delay, σ up to 6 cm, clipped at 2σ), white
    noise whose σ grows with the share of the path inside the body, and where the path crosses the body a
    positive bias (0.3-0.9 m per metre inside, plus an exponential tail of mean up to 8 cm): a path through
    the body is always longer."""
    t, m = nodes.shape[:2]
    blocked = blocked_lengths(joints, nodes)
    length = np.maximum(pwd_np(nodes), 1e-9)
    clear = 1.0 - blocked / length
    offset_sigma = rng.uniform(0.0, 0.06)
    offset = np.clip(rng.normal(0.0, offset_sigma, size=(m, m)), -2 * offset_sigma, 2 * offset_sigma)
    sigma_clear, sigma_blocked = rng.uniform(0.01, 0.05), rng.uniform(0.1, 0.3)
    sigma = np.where(clear >= 0.9, sigma_clear, sigma_clear + (sigma_blocked - sigma_clear) * (0.9 - clear) / 0.9)
    err = offset + rng.normal(0.0, 1.0, size=(t, m, m)) * sigma
    tail = rng.exponential(rng.uniform(1e-3, 0.08), size=(t, m, m))
    err = err + np.where(blocked > 0, rng.uniform(0.3, 0.9) * blocked + tail, 0.0)
    err = np.triu(err, 1)
    return err + np.swapaxes(err, -1, -2)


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
    An animal's data (sites only, `data.nodes` a layout) trains WiP-SI alone: each window is mirrored, turned,
    and scaled by a factor drawn log-uniformly from `animal_scale` (lengths and the anchors' spacing times
    the factor, durations times its square root: a dog's clip as a donkey's or a camel's, with UWB noise
    that does not shrink or grow with the body); its ranges get the paper's noise (a body's bias needs the
    SMPL body).
    """

    def __init__(self, data: MotionData, window: int, layout: str = "feet", variant: str = "h", noise_sigma: float = 0.15,
                 noise_window: int = 5, noise_prob: float = 1.0, dropout_max: float = 0.3, augment: bool = True, seed: int = 0,
                 distribution: Distribution | None = None, body_bias_prob: float = 0.0,
                 animal_scale: tuple[float, float] = (1.0, 1.0)):
        self.data, self.window, self.variant = data, window, variant
        self.dist = distribution or Distribution()
        self.sites_only = data.nodes != "smpl24"
        if self.sites_only:
            if variant != "si":
                raise ValueError(f"a dataset of {data.nodes} sites trains WiP-SI only (variant \"si\"), not {variant!r}")
            if len(LAYOUTS[data.nodes]) != len(LAYOUTS[layout]):
                raise ValueError(f"{data.nodes} has {len(LAYOUTS[data.nodes])} sites, the {layout} model {len(LAYOUTS[layout])}")
            layout = data.nodes
        if not 0 < animal_scale[0] <= animal_scale[1]:
            raise ValueError(f"animal_scale: expected 0 < low <= high, got {animal_scale}")
        self.animal_scale = animal_scale
        self.site_mirror = SITE_MIRROR.get(layout)
        self.sites = LAYOUTS[layout]
        self.noise_sigma, self.noise_window, self.noise_prob = noise_sigma, noise_window, noise_prob
        self.body_bias_prob = body_bias_prob
        self.dropout_max, self.augment = dropout_max, augment
        self.rng = np.random.default_rng(seed)
        self.p = data.frames / data.frames.sum()
        # Bone pairs share a scale factor with their mirror image.
        self.bone_group = {}
        for p, c in BONES:
            key = min(c, MIRROR[c])
            self.bone_group.setdefault(key, len(self.bone_group))

    def _frames(self, time_scale: float = 1.0):
        """A window of T+1 frames from a random clip, time-warped (and played `time_scale` times as fast)."""
        rng, t = self.rng, self.window + 1
        while True:
            k = rng.choice(len(self.data.clips), p=self.p)
            clip = self.data.clips[k]
            speed = (rng.uniform(0.8, 1.25) if self.augment else 1.0) * time_scale
            span = (t - 1) * speed
            if len(clip) - 1 > span:
                break
        start = rng.uniform(0, len(clip) - 1 - span)
        x = start + np.arange(t) * speed
        i = np.minimum(np.floor(x).astype(int), len(clip) - 2)
        a = (x - i)[:, None, None].astype(np.float32)
        return clip[i] * (1 - a) + clip[i + 1] * a

    def _augment(self, j):
        rng, dist = self.rng, self.dist
        if dist.body_mix_prob > 0 and rng.random() < dist.body_mix_prob:
            j = mix_upper_body(j, self._frames())
        if dist.heading_rate > 0 or dist.heading_accel > 0:
            t = np.arange(len(j)) / self.data.fps
            rate = rng.uniform(-dist.heading_rate, dist.heading_rate)
            accel = rng.uniform(-dist.heading_accel, dist.heading_accel)
            j = turn_path(j, rate * t + 0.5 * accel * t * t)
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
        centre = out[:, 0].mean(0)
        centre = np.array([centre[0], 0, centre[2]], dtype=np.float32)
        return (yaw_about(out, centre, rng.uniform(0, 2 * np.pi)) - centre).astype(np.float32)

    def _augment_sites(self, j, size: float):
        """An animal's sites [T, S, 3]: mirrored half the time, `size` times as large, turned about the
        vertical and centred (the root site over the origin on average)."""
        rng = self.rng
        if rng.random() < 0.5:
            j = j[:, self.site_mirror].copy()
            j[..., 0] *= -1
        out = j * size
        centre = out[:, 0].mean(0)
        centre = np.array([centre[0], 0, centre[2]], dtype=np.float32)
        return (yaw_about(out, centre, rng.uniform(0, 2 * np.pi)) - centre).astype(np.float32)

    def sample(self, batch: int):
        """Returns a dict of float32 arrays: prev_pwd [B,T,N,N], meas_pwd [B,T,M,M], meas_mask, target [B,T,N,3],
        scale [B] (metres per normalised unit), anchors [B,3,3] (normalised)."""
        rng, t = self.rng, self.window
        out = {k: [] for k in ("prev_pwd", "meas_pwd", "meas_mask", "target", "scale", "anchors")}
        for _ in range(batch):
            size = 1.0
            if self.sites_only and self.augment:
                lo, hi = self.animal_scale
                size = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
                j = self._augment_sites(self._frames(1.0 / np.sqrt(size)), size)
            elif self.augment:
                j = self._augment(self._frames())
            else:
                j = self._frames()
                j = j - np.array([j[:, 0, 0].mean(), 0, j[:, 0, 2].mean()], dtype=np.float32)
            if self.augment:
                anchors = self.dist.anchors(rng) * np.float32(size)
                j = j + self.dist.placement(rng, anchors, grow=size)
            else:
                anchors = np.array([[0, 0, 0], [3, 0, 0], [0, 0, 3]], dtype=np.float32)
                j = j + np.array([1, 0, 1], dtype=np.float32)
            body = j if self.variant == "h" else j[:, self.sites]
            # Where the layout's root and head sites sit among the measured nodes: the scale below is their
            # distance, as the runtime's is (sites 0 and 1 of the layout, whatever order the network sees).
            root, head = 0, 1
            if self.variant == "si" and self.augment:
                order = rng.permutation(body.shape[1])
                body = body[:, order]
                root, head = (int(i) for i in np.argsort(order)[:2])
            nodes = np.concatenate([body, np.broadcast_to(anchors, (t + 1, 3, 3))], axis=1)
            meas_nodes = np.concatenate([j[:, self.sites] if self.variant == "h" else body, np.broadcast_to(anchors, (t + 1, 3, 3))], axis=1)
            d_true = pwd_np(meas_nodes[1:])
            m = d_true.shape[1]
            d = d_true.copy()
            if rng.random() < self.noise_prob and self.noise_sigma > 0:
                if rng.random() < self.body_bias_prob and not self.sites_only:
                    d = d + body_range_noise(rng, j[1:], meas_nodes[1:])
                else:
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
            # Scale: mean measured distance of the layout's root and head (pelvis-head; withers-head).
            ph = d[:, root, head][mask[:, root, head] > 0]
            scale = float(ph.mean()) if len(ph) else float(d_true[:, root, head].mean())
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

