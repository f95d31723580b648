"""A small synthetic SMPL-24 motion (metres, Y up) for tests and the runtime fixtures: no data files needed."""

import numpy as np

from .skeleton import SMPL24_PARENTS

# A rough SMPL-like rest pose (metres, Y up, facing +Z), enough for synthetic motion in tests.
OFFSETS = {
    1: (0.09, -0.08, 0), 2: (-0.09, -0.08, 0), 3: (0, 0.11, 0), 4: (0, -0.4, 0), 5: (0, -0.4, 0), 6: (0, 0.13, 0),
    7: (0, -0.41, 0), 8: (0, -0.41, 0), 9: (0, 0.06, 0), 10: (0, -0.05, 0.13), 11: (0, -0.05, 0.13), 12: (0, 0.21, 0),
    13: (0.07, 0.12, 0), 14: (-0.07, 0.12, 0), 15: (0, 0.1, 0), 16: (0.11, 0.02, 0), 17: (-0.11, 0.02, 0),
    18: (0.02, -0.27, 0), 19: (-0.02, -0.27, 0), 20: (0, -0.25, 0), 21: (0, -0.25, 0), 22: (0, -0.08, 0), 23: (0, -0.08, 0),
}


def synthetic_clip(frames=120, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    j = np.zeros((frames, 24, 3), dtype=np.float32)
    j[:, 0] = np.stack([0.5 * np.sin(0.5 * t), 0.95 + 0.02 * np.sin(6 * t), 0.5 * np.cos(0.5 * t)], -1)
    for c in range(1, 24):
        p = SMPL24_PARENTS[c]
        off = np.array(OFFSETS[c], dtype=np.float32)
        wob = 0.05 * np.stack([np.sin(3 * t + c + rng.uniform()), np.zeros_like(t), np.cos(2 * t + c)], -1)
        j[:, c] = j[:, p] + off + wob.astype(np.float32) * (np.linalg.norm(off) > 0.1)
    j[..., 1] -= j[..., 1].min()
    return j
