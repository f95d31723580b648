"""Rebuild a training checkpoint from an exported ONNX file, so a shipped model can be fine-tuned when its
run directory is gone (checkpoints are not committed; the ONNX files are).

`python -m wip_train.recover --onnx ../assets/models/wip_h_feet.onnx --out runs/shipped/best.pt`, then
`--init runs/shipped/best.pt` in `wip_train.train`.

How: the file's `training_config` metadata rebuilds the module. A copy of it with a distinct random value
in every parameter is exported by the same code, which gives the same graph with the same initializer
names; matching each of that copy's initializers to the parameter it holds (as is, or transposed, as the
exporter stores a Linear weight for MatMul) says where every parameter sits in the shipped file. The
start-up buffers come from the metadata. The result is checked against the shipped graph on a geometric
input before it is written.
"""

import argparse
import json
import os
import tempfile

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from .data import pwd_np
from .evaluate import anchor_square
from .export import export
from .train import build_model, with_defaults


def _initializers(proto):
    return {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}


def recover(onnx_path: str):
    """(model, cfg) with the weights of the exported file at `onnx_path`."""
    proto = onnx.load(onnx_path)
    meta = {p.key: p.value for p in proto.metadata_props}
    if "training_config" not in meta:
        raise SystemExit(f"{onnx_path}: no `training_config` in metadata_props; not exported by wip_train.export")
    cfg = with_defaults(json.loads(meta["training_config"]))
    model = build_model(cfg)
    probe = build_model(cfg)
    gen = torch.Generator().manual_seed(12345)
    with torch.no_grad():
        for p in probe.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    with tempfile.TemporaryDirectory() as tmp:
        probe_path = os.path.join(tmp, "probe.onnx")
        export(probe, cfg, probe_path)
        probe_init = _initializers(onnx.load(probe_path))
    shipped = _initializers(proto)
    if set(probe_init) != set(shipped):
        raise SystemExit(f"{onnx_path}: its graph differs from what this code exports for its config "
                         f"(initializers only in the file: {sorted(set(shipped) - set(probe_init))[:5]}, "
                         f"only in a fresh export: {sorted(set(probe_init) - set(shipped))[:5]})")
    state = model.state_dict()
    for pname, p in probe.named_parameters():
        v = p.detach().numpy()
        where = [(n, False) for n, a in probe_init.items() if a.shape == v.shape and np.array_equal(a, v)]
        if not where and v.ndim == 2:
            where = [(n, True) for n, a in probe_init.items() if a.shape == v.T.shape and np.array_equal(a, v.T)]
        if not where:
            raise SystemExit(f"{onnx_path}: parameter {pname} was not found in the graph")
        name, transposed = where[0]
        value = shipped[name].T if transposed else shipped[name]
        state[pname] = torch.from_numpy(np.array(value))  # a writable copy
    state["seed_body_pwd"] = torch.tensor(json.loads(meta["seed_body_pwd"]), dtype=torch.float32)
    state["nearest_site"] = torch.tensor(json.loads(meta["nearest_site"]), dtype=torch.long)
    model.load_state_dict(state)
    model.eval()
    return model, cfg


def check_against(model, onnx_path: str, tol: float = 1e-4) -> float:
    """Largest pose difference (normalised units) between `model` and the file on a geometric input: a body
    of random points near three anchors, the situation the graph is made for (random matrices would put the
    anchors' own trilateration on a knife edge)."""
    import onnxruntime as ort

    n, m, w = model.nodes, model.meas_nodes, model.window
    rng = np.random.default_rng(0)
    anchors = anchor_square(3.0)
    body = rng.random((2, w, n - 3, 3)) * [1.0, 1.8, 1.0] + [1.0, 0.05, 1.0]
    nodes = np.concatenate([body, np.broadcast_to(anchors, (2, w, 3, 3))], axis=2)
    d = pwd_np(nodes).astype(np.float32)
    idx = model.site_index.tolist()
    meas = np.ascontiguousarray(d[:, :, idx][:, :, :, idx])
    mask = np.ones_like(meas)
    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    ref = sess.run(["pose"], {"prev_pwd": d, "meas_pwd": meas, "meas_mask": mask})[0]
    with torch.no_grad():
        pose, _ = model(torch.from_numpy(d), torch.from_numpy(meas), torch.from_numpy(mask), last_only=True)
    err = float(np.abs(pose[:, -1].numpy() - ref).max())
    if err > tol:
        raise SystemExit(f"{onnx_path}: the recovered weights give poses {err:.2e} away from the file's (tolerance {tol:.0e})")
    return err


def main(argv=None):
    ap = argparse.ArgumentParser(description="Rebuild a checkpoint from an exported WiP ONNX file")
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    model, cfg = recover(args.onnx)
    err = check_against(model, args.onnx)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    torch.save({"model": model.state_dict(), "cfg": cfg, "step": 0, "recovered_from": args.onnx}, args.out)
    print(f"wrote {args.out} (poses within {err:.1e} of {args.onnx})")


if __name__ == "__main__":
    main()
