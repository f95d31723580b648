"""Export a checkpoint to ONNX with the WiP contract (see docs/wip-contract.md) in `metadata_props`.

`python -m wip_train.export --ckpt runs/X/best.pt --out ../assets/models/wip_h_feet.onnx [--prior-refine-iters K]`
"""

import argparse
import json
import subprocess

import numpy as np
import onnx
import torch

from . import CONTRACT_VERSION
from .config import load_checkpoint
from .skeleton import ANCHOR_NAMES, LAYOUTS, SMPL24_NAMES

OPSET = 17


INPUTS = ["prev_pwd", "meas_pwd", "meas_mask", "meas_pos", "meas_avail"]


class LastStep(torch.nn.Module):
    """The contract's graph: the window and its measured prior in, the current frame (last position) out,
    with each node's σ for a model with an uncertainty head."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def outputs(self):
        return ["pose", "pwd"] + (["sigma"] if self.model.sigma_head is not None else [])

    def forward(self, prev_pwd, meas_pwd, meas_mask, meas_pos, meas_avail):
        with_sigma = self.model.sigma_head is not None
        out = self.model(prev_pwd, meas_pwd, meas_mask, last_only=True, prior=(meas_pos, meas_avail), with_sigma=with_sigma)
        return tuple(o[:, -1] for o in out)


def git_revision():
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except Exception:
        return "unknown"


def metadata(model, cfg, extra=None):
    sites = LAYOUTS[cfg["layout"]]
    site_names = [SMPL24_NAMES[s] for s in sites]
    if cfg["variant"] == "h":
        nodes = SMPL24_NAMES + ANCHOR_NAMES
        site_nodes = sites + [24, 25, 26]
    else:
        nodes = [f"site{k}" for k in range(len(sites))] + ANCHOR_NAMES
        site_nodes = list(range(len(sites) + 3))
    meta = {
        "wip_contract_version": str(CONTRACT_VERSION),
        "variant": "wip-h" if cfg["variant"] == "h" else "wip-si",
        "layout": cfg["layout"],
        "node_names": json.dumps(nodes),
        "measured_nodes": json.dumps(site_names + ANCHOR_NAMES),
        "measured_to_node": json.dumps(site_nodes),
        "anchor_names": json.dumps(ANCHOR_NAMES),
        "window": str(cfg["window"]),
        "fps": "30",
        "normalisation": "divide every distance by the running mean of the measured distance between measured nodes 0 and 1 (pelvis and head); multiply outputs by it",
        "startup": (
            "every history slot = seed PWD (body-body seed_body_pwd, body-anchor = measured distance of nearest_site, anchor-anchor from the rig)"
            if cfg["variant"] == "h" else "every history slot = the first measurement"
        ) + "; every measurement slot = the first measurement; every prior slot (meas_pos, meas_avail) = its measured prior",
        "seed_body_pwd": json.dumps(np.round(model.seed_body_pwd.numpy().astype(float), 6).tolist()),
        "nearest_site": json.dumps(model.nearest_site.tolist()),
        "measured_prior": json.dumps(model.prior_settings()),
        "training_data": "Bandai Namco Research Motion Dataset 1+2 (train split of wip-mocap dataset build --split val=0.1 --seed 0)",
        "training_data_licence": "CC BY-NC 4.0 (non-commercial); see assets/models/README.md",
        "training_config": json.dumps(cfg),
        "training_git_revision": git_revision(),
    }
    meta.update(extra or {})
    return meta


def export(model, cfg, out, extra_meta=None, graph=None):
    """Writes `model` to `out` as the contract's graph with its metadata. `graph` replaces the contract's
    wrapper (`LastStep`): `recover` uses it to rebuild an earlier contract version's graph."""
    model.eval()
    w = cfg["window"]
    n = model.nodes
    m = model.meas_nodes
    meas, mask = torch.rand(1, w, m, m), torch.ones(1, w, m, m)
    with torch.no_grad():
        pos, avail = model.measured_prior(meas, mask)
    wrapper, inputs = graph or (LastStep(model), INPUTS)
    outputs = wrapper.outputs() if hasattr(wrapper, "outputs") else ["pose", "pwd"]
    # A version-1 wrapper takes the first three inputs only.
    args = (torch.rand(1, w, n, n), meas, mask, pos, avail)[: len(inputs)]
    torch.onnx.export(
        wrapper.eval(), args, out, opset_version=OPSET, dynamo=False,
        input_names=inputs, output_names=outputs,
        dynamic_axes={name: {0: "batch"} for name in inputs + outputs},
    )
    proto = onnx.load(out)
    for k, v in metadata(model, cfg, extra_meta).items():
        e = proto.metadata_props.add()
        e.key, e.value = k, v
    onnx.checker.check_model(proto)
    onnx.save(proto, out)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="Export a WiP checkpoint to ONNX")
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--prior-refine-iters", type=int, default=None,
                    help="least-squares steps of the measured prior, instead of the checkpoint's own setting (the prior "
                         "has no parameters, so a checkpoint trained with trilateration alone can be exported with them)")
    args = ap.parse_args(argv)
    model, cfg = load_checkpoint(args.ckpt)
    if args.prior_refine_iters is not None:
        # Rebuilt from the changed config, so the module and the `training_config` metadata cannot disagree.
        cfg = dict(cfg, prior_refine_iters=args.prior_refine_iters)
        weights = model.state_dict()
        model = build_model(cfg)
        model.load_state_dict(weights)
    export(model, cfg, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
