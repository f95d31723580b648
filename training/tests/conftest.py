import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from wip_train.synthetic import synthetic_clip  # noqa: E402

@pytest.fixture(scope="session")
def tiny_npz(tmp_path_factory):
    """A small dataset in the `wip-mocap dataset build` format (written here with numpy)."""
    path = tmp_path_factory.mktemp("data") / "tiny.npz"
    clips = [synthetic_clip(120 + 10 * k, k) for k in range(6)]
    frames = [len(c) for c in clips]
    starts = np.cumsum([0] + frames[:-1])
    np.savez(
        path, joints=np.concatenate(clips), clip_start=np.array(starts, dtype=np.int64), clip_frames=np.array(frames, dtype=np.int64),
        clip_name=np.array([f"c{k}" for k in range(6)]), clip_source=np.array([f"d/c{k}.bvh" for k in range(6)]),
        clip_split=np.array(["train", "train", "train", "train", "val", "val"]), clip_family=np.array(["synthetic"] * 6),
        fps=np.float64(30.0),
    )
    return str(path)


@pytest.fixture(scope="session")
def quadruped_npz(tmp_path_factory, tiny_npz):
    """A sites-only dataset as `wip-mocap dataset build --layout quadruped` writes it: six sites per frame
    (withers, head, four feet), here a synthetic walker's pelvis, head, wrists lowered to the floor and feet,
    shrunk to a dog's size."""
    z = np.load(tiny_npz)
    j = z["joints"][:, [0, 15, 20, 21, 10, 11]] * 0.4
    j[:, 2:4, 1] = j[:, 4:6, 1]
    path = tmp_path_factory.mktemp("data") / "dog.npz"
    np.savez(path, **{k: z[k] for k in z.files if k not in ("joints", "joint_names", "parents")}, joints=j.astype(np.float32),
             joint_names=np.array(["withers", "head", "front_left", "front_right", "rear_left", "rear_right"]),
             parents=np.full(6, -1, dtype=np.int64), nodes=np.array(["quadruped"]))
    return str(path)
