"""Fixtures for the Rust runtime's parity tests (`tests/wip_runtime.rs`), written by the reference loop.

`python -m wip_train.fixture --out ../tests/fixtures/wip` writes
- `tiny_h.onnx`: a tiny WiP-H (d=16, one block, W=4, with the `sigma` output) with random weights and
  start-up statistics from the synthetic motion — a test fixture only, it reconstructs nothing useful;
- `stream_<model>.json` for the tiny model and for each shipped model in `../assets/models`: a recorded
  measurement sequence (paper noise, dropped pairs, a NaN, a negative distance, a frame with the pelvis-head
  pair missing, a frame with nothing measured) and the poses `stream.StreamRunner` returns for it through
  onnxruntime, raw and smoothed, for WiP-H also raw with the runtime's site fusion, and for a graph with
  `sigma` the raw runner's σ per node.
"""

import argparse
import json
import os

import numpy as np
import torch

from .data import paper_noise
from .export import export
from .skeleton import LAYOUTS
from .stream import StreamRunner, onnx_runner
from .synthetic import synthetic_clip
from .config import build_model
from .train import fill_startup_stats

TINY = {"variant": "h", "layout": "feet", "window": 4, "d": 16, "heads": 2, "layers": 1, "ff": 32, "dropout": 0.0,
        "use_stj": True, "use_gate": True, "use_pwd_head": True, "uncertainty": True}
ANCHORS = [[0.0, 0.0, 0.0], [3.2, 0.0, 0.0], [0.3, 0.0, 2.9]]
SMOOTHING = (1.0, 3.0, 1.0)  # the runtime's default One-Euro settings
FUSION_SIGMA_M = 0.025  # the runtime's default site fusion


class _Clips:
    def __init__(self, clips):
        self.clips = clips


def tiny_model():
    torch.manual_seed(0)
    model = build_model(TINY)
    fill_startup_stats(model, _Clips([synthetic_clip(200, 0)]), "feet")
    # A trained head starts from zero weights; random ones make σ vary by node and frame, as parity needs.
    with torch.no_grad():
        model.sigma_head.weight.normal_(0.0, 0.5, generator=torch.Generator().manual_seed(1))
    return model.eval()


def recorded_sequence(frames: int, layout: str, seed: int):
    """Measurements [F,M,M] (metres) and masks of the synthetic motion, with the defects listed above."""
    rng = np.random.default_rng(seed)
    sites = LAYOUTS[layout]
    j = synthetic_clip(frames, seed).astype(np.float64)
    j[..., 0] += 1.5
    j[..., 2] += 1.2
    nodes = np.concatenate([j[:, sites], np.broadcast_to(np.array(ANCHORS), (frames, 3, 3))], 1)
    d = np.sqrt(((nodes[:, :, None] - nodes[:, None]) ** 2).sum(-1))
    d = np.maximum(d + paper_noise(rng, d.shape, 0.15, 5), 0)
    d = (d + np.swapaxes(d, 1, 2)) / 2
    m = d.shape[1]
    mask = np.ones_like(d, dtype=bool)
    drop = np.triu(rng.random(d.shape) < 0.1, 1)
    drop[:, -3:, -3:] = False
    mask &= ~(drop | np.swapaxes(drop, 1, 2))
    d[5, 2, 3] = d[5, 3, 2] = np.nan
    d[9, 1, 4] = d[9, 4, 1] = -0.5
    mask[12, 0, 1] = mask[12, 1, 0] = False
    mask[20] = False
    mask[20, -3:, -3:] = True
    for f in range(frames):
        np.fill_diagonal(mask[f], True)
    return d, mask, m


def write_stream(onnx_path: str, out_json: str, frames: int, seed: int):
    run, meta = onnx_runner(onnx_path)
    d, mask, m = recorded_sequence(frames, meta["layout"], seed)
    runners = [StreamRunner(run, meta, ANCHORS, smoothing=s) for s in (None, SMOOTHING)]
    if meta["variant"] == "wip-h":
        runners.append(StreamRunner(run, meta, ANCHORS, fusion_sigma_m=FUSION_SIGMA_M))
    poses = [[] for _ in runners]
    sigmas = []  # the raw runner's σ per node (metres), for a graph with the `sigma` output
    for f in range(frames):
        for k, r in enumerate(runners):
            p = r.step(d[f], mask[f], f / 30.0)
            poses[k].append(None if p is None else p.reshape(-1).tolist())
        s = runners[0].last_sigma
        sigmas.append(None if s is None or poses[0][-1] is None else s.tolist())
    doc = {
        "about": "Recorded input and the Python reference loop's poses (training/wip_train/stream.py), for the Rust parity test",
        "model": os.path.basename(onnx_path),
        "anchors": ANCHORS,
        "fps": 30.0,
        "smoothing": list(SMOOTHING),
        "nodes": m,
        "frames": [{"distances": [None if not np.isfinite(x) else float(x) for x in d[f].reshape(-1)],
                    "mask": mask[f].reshape(-1).astype(int).tolist()} for f in range(frames)],
        "poses_raw": poses[0],
        "poses_smoothed": poses[1],
    }
    if any(s is not None for s in sigmas):
        doc["sigmas_raw"] = sigmas
    if len(poses) > 2:
        doc["fusion_sigma_m"] = FUSION_SIGMA_M
        doc["poses_fused"] = poses[2]
    with open(out_json, "w") as fh:
        json.dump(doc, fh)
    return out_json


def write_broken(onnx_path: str, out: str):
    """The same model with one weight set to NaN (its largest weight matrix's first entry), checked to give
    non-finite poses: the runtime must refuse such a file at load."""
    import onnx
    from onnx import numpy_helper

    proto = onnx.load(onnx_path)
    init = max((t for t in proto.graph.initializer if t.data_type == onnx.TensorProto.FLOAT),
               key=lambda t: int(np.prod(t.dims)))
    w = numpy_helper.to_array(init).copy()
    w.flat[0] = np.nan
    init.CopyFrom(numpy_helper.from_array(w, init.name))
    onnx.save(proto, out)
    run, meta = onnx_runner(out)
    d, mask, _ = recorded_sequence(30, meta["layout"], 0)
    pose = StreamRunner(run, meta, ANCHORS).step(d[0], mask[0], 0.0)
    assert pose is None or not np.isfinite(pose).all(), "the broken fixture still gives finite poses"
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="Write the Rust runtime's parity fixtures")
    ap.add_argument("--out", default="../tests/fixtures/wip")
    ap.add_argument("--models", default="../assets/models")
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    tiny = os.path.join(args.out, "tiny_h.onnx")
    export(tiny_model(), dict(TINY, data="synthetic"), tiny,
           {"training_data": "none: random weights, a test fixture", "training_data_licence": "n/a", "training_git_revision": "n/a"})
    write_stream(tiny, os.path.join(args.out, "stream_tiny_h.json"), args.frames, 0)
    write_broken(tiny, os.path.join(args.out, "tiny_h_nan.onnx"))
    for name in ("wip_h_feet", "wip_si"):
        path = os.path.join(args.models, name + ".onnx")
        if os.path.exists(path):
            write_stream(path, os.path.join(args.out, f"stream_{name}.json"), args.frames, 1)
    print(f"wrote fixtures to {args.out}")


if __name__ == "__main__":
    main()
