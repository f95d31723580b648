"""The reference live loop (wip_train.stream) and the committed runtime fixtures it wrote."""

import json
import os

import numpy as np

from wip_train.fixture import ANCHORS, SMOOTHING, TINY, recorded_sequence, tiny_model
from wip_train.stream import OneEuro, StreamRunner, onnx_runner

FIXTURES = os.path.join(os.path.dirname(__file__), "..", "..", "tests", "fixtures", "wip")


def test_one_euro_passes_the_first_pose_and_cuts_jitter_at_rest():
    f = OneEuro(*SMOOTHING)
    first = np.array([[0.01, 0.0, 0.0]])
    assert np.array_equal(f(0.0, first), first)
    out = [f(k / 30.0, first * (1 if k % 2 == 0 else -1))[0, 0] for k in range(1, 120)]
    assert max(out[60:]) - min(out[60:]) < 0.15 * 0.02


def test_the_committed_tiny_stream_is_what_the_reference_loop_gives_now():
    run, meta = onnx_runner(os.path.join(FIXTURES, "tiny_h.onnx"))
    with open(os.path.join(FIXTURES, "stream_tiny_h.json")) as fh:
        doc = json.load(fh)
    d, mask, _ = recorded_sequence(len(doc["frames"]), "feet", 0)
    r = StreamRunner(run, meta, ANCHORS, smoothing=SMOOTHING)
    for f, want in enumerate(doc["poses_smoothed"]):
        got = r.step(d[f], mask[f], f / 30.0)
        if want is None:
            assert got is None
        else:
            assert np.abs(got.reshape(-1) - np.array(want)).max() < 1e-5, f


def test_bad_distances_are_masked_and_an_empty_frame_holds():
    model = tiny_model()

    def run_fn(prev, meas, mask, pos, avail):
        import torch
        t = torch.from_numpy
        with torch.no_grad():
            pose, pwd = model(t(prev), t(meas), t(mask), prior=(t(pos), t(avail)))
        return pose[:, -1].numpy(), pwd[:, -1].numpy()

    from wip_train.export import metadata
    meta = metadata(model, dict(TINY))
    d, mask, m = recorded_sequence(25, "feet", 3)
    r = StreamRunner(run_fn, meta, ANCHORS)
    outs = [r.step(d[f], mask[f], f / 30.0) for f in range(25)]
    assert all(o is not None and np.isfinite(o).all() for o in outs)
    assert np.array_equal(outs[20], outs[19])  # frame 20 measures nothing: held
