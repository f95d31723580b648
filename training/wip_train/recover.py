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

It also reads files of contract version 1, whose graph computed the measured prior itself (3 inputs): the
probe is then exported in that form. Recovering such a file and exporting the checkpoint again
(`wip_train.export`) is the migration to version 2.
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
from . import CONTRACT_VERSION
from .config import build_model, with_defaults
from .export import INPUTS, export


# The metadata a migrated file keeps from the original: where its weights came from.
PROVENANCE = ("training_data", "training_data_licence", "training_git_revision")


class _LastStepV1(torch.nn.Module):
    """Contract version 1's graph: the measured prior computed inside, from the window's measurements."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, prev_pwd, meas_pwd, meas_mask):
        pose, pwd = self.model(prev_pwd, meas_pwd, meas_mask, last_only=True)
        return pose[:, -1], pwd[:, -1]


def _graph_for(model, meta):
    """The export wrapper that rebuilds the file's graph, by its contract version."""
    version = int(meta.get("wip_contract_version", "0"))
    if version == 1:
        return _LastStepV1(model), INPUTS[:3]
    if version in (2, CONTRACT_VERSION):
        # Version 3 only adds the optional `sigma` output, which the current wrapper writes when the
        # config has an uncertainty head (a version-2 config never has one).
        return None
    raise SystemExit(f"contract version {version} is not one this code can rebuild (1 to {CONTRACT_VERSION})")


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
        export(probe, cfg, probe_path, graph=_graph_for(probe, meta))
        probe_proto = onnx.load(probe_path)
    # The exporter numbers its unnamed initializers (`onnx::MatMul_1774`) by graph position, and that
    # numbering shifts with any change elsewhere in the graph code, so the probe's initializers are paired
    # with the file's by order, and must agree in count, shape and every given name.
    probe_list, file_list = list(probe_proto.graph.initializer), list(proto.graph.initializer)
    pairs = list(zip(probe_list, file_list))
    bad = [(a.name, b.name) for a, b in pairs
           if tuple(a.dims) != tuple(b.dims) or (not a.name.startswith("onnx::") and a.name != b.name)]
    if len(probe_list) != len(file_list) or bad:
        raise SystemExit(f"{onnx_path}: its graph differs from what this code exports for its config "
                         f"({len(file_list)} initializers against {len(probe_list)}; first mismatches {bad[:3]})")
    probe_init = {a.name: numpy_helper.to_array(a) for a in probe_list}
    shipped = {a.name: numpy_helper.to_array(b) for a, b in pairs}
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
    with torch.no_grad():
        pos, avail = model.measured_prior(torch.from_numpy(meas), torch.from_numpy(mask))
        pose, _ = model(torch.from_numpy(d), torch.from_numpy(meas), torch.from_numpy(mask), last_only=True)
    feeds = dict(zip(INPUTS, (d, meas, mask, pos.numpy(), avail.numpy())))
    ref = sess.run(["pose"], {i.name: feeds[i.name] for i in sess.get_inputs()})[0]
    err = float(np.abs(pose[:, -1].numpy() - ref).max())
    if err > tol:
        raise SystemExit(f"{onnx_path}: the recovered weights give poses {err:.2e} away from the file's (tolerance {tol:.0e})")
    return err


def main(argv=None):
    ap = argparse.ArgumentParser(description="Rebuild a checkpoint from an exported WiP ONNX file")
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--out", required=True, help="the checkpoint to write")
    ap.add_argument("--export", metavar="ONNX",
                    help="also export the recovered weights here in the current contract version, keeping the file's "
                         "training provenance (data, licence, git revision): the migration of an older file")
    args = ap.parse_args(argv)
    model, cfg = recover(args.onnx)
    err = check_against(model, args.onnx)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    torch.save({"model": model.state_dict(), "cfg": cfg, "step": 0, "recovered_from": args.onnx}, args.out)
    print(f"wrote {args.out} (poses within {err:.1e} of {args.onnx})")
    if args.export:
        meta = {p.key: p.value for p in onnx.load(args.onnx).metadata_props}
        keep = {k: meta[k] for k in PROVENANCE if k in meta}
        export(model, cfg, args.export, extra_meta=keep)
        err = check_against(model, args.export)
        print(f"wrote {args.export} (contract version {CONTRACT_VERSION}; poses within {err:.1e} of the checkpoint's)")


if __name__ == "__main__":
    main()
