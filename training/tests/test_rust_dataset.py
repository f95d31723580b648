"""The Rust `wip-mocap dataset build` output read by the Python loader: the two sides agree on the format.

Needs the CLI binary: `WIP_MOCAP_BIN` names it (CI sets it to the one `cargo test` built). Without it the
test is skipped and says why; where `WIP_REQUIRE` names `wip-mocap-bin` (CI's does) the skip is a failure.
"""

import os
import subprocess

import numpy as np
import pytest

from wip_train.data import MotionData
from wip_train.skeleton import SMPL24_PARENTS as PARENTS


def _binary_or_skip():
    path = os.environ.get("WIP_MOCAP_BIN")
    if path:
        return path
    why = "WIP_MOCAP_BIN is unset (the wip-mocap binary that writes datasets)"
    required = [n.strip() for n in os.environ.get("WIP_REQUIRE", "").split(",")]
    if "wip-mocap-bin" in required or "all" in required:
        pytest.fail(f"WIP_REQUIRE names wip-mocap-bin but the test would be skipped: {why}")
    pytest.skip(why)


def test_a_dataset_built_by_the_cli_loads_with_rigid_bones(tmp_path):
    exe = _binary_or_skip()
    motion = tmp_path / "motion"
    motion.mkdir()
    seconds = {"walk_a": 4, "walk_b": 3}
    for name, s in seconds.items():
        subprocess.run([exe, "demo", "--out", str(motion / f"{name}.bvh"), "--seconds", str(s)], check=True)
    out = tmp_path / "d.npz"
    subprocess.run(
        [exe, "dataset", "build", "--motion", str(motion), "--out", str(out), "--split", "val=0.5", "--seed", "0"],
        check=True,
    )
    every = MotionData(str(out), min_frames=1)
    assert every.fps == 30.0
    assert sorted(len(c) for c in every.clips) == sorted(30 * s for s in seconds.values())
    train, val = MotionData(str(out), split="train", min_frames=1), MotionData(str(out), split="val", min_frames=1)
    assert len(train) + len(val) == len(every) == 2
    for clip, name in zip(every.clips, every.names):
        assert clip.shape[1:] == (24, 3), name
        assert np.isfinite(clip).all(), name
        # Metres, Y up, on the floor: the demo walker's head is 1.5–1.9 m up, its lowest foot near 0.
        head = clip[:, 15, 1]
        assert 1.4 < np.median(head) < 2.0, (name, np.median(head))
        feet = clip[:, [7, 8, 10, 11], 1].min(axis=1)
        assert abs(np.percentile(feet, 5)) < 0.02, name
        # Bones are rigid (float32 storage: 1e-5 m), so the loader's joint order matches the writer's.
        for j, p in enumerate(PARENTS):
            if p < 0:
                continue
            length = np.linalg.norm(clip[:, j] - clip[:, p], axis=1)
            assert np.ptp(length) < 1e-5, (name, j, p, np.ptp(length))
