"""Training configurations and the model they build: the defaults every config and checkpoint is read
with, and the one place a `WiP` is constructed from a config (training, evaluation, export and recovery
all go through here, so none of them imports another's entry point)."""

import json

import torch

from .model import WiP
from .skeleton import LAYOUTS

DEFAULTS = {
    "variant": "h", "layout": "feet", "window": 8, "d": 64, "heads": 4, "layers": 2, "ff": 128, "dropout": 0.1,
    "use_stj": True, "use_gate": True, "use_pwd_head": True, "prior_refine_iters": 0, "prior_partial_sites": False,
    "batch": 32, "lr": 1e-3, "weight_decay": 1e-4, "steps_stage1": 2000, "steps_stage2": 2000,
    "noise_sigma": 0.15, "noise_window": 5, "stage1_noise_prob": 0.0, "stage2_noise_prob": 1.0, "freeze_in_stage2": True,
    "data": "../data/bandai.npz", "val_same_lab": "../data/bandai.npz", "val_other_lab": "../data/cmu.npz",
    "log_every": 50, "eval_every": 500, "eval_segments": 48, "seed": 0, "threads": 0,
    "self_feed_after": 500, "self_feed_prob": 0.75, "self_feed_passes": 2,
    "loss_weights": {},
    # > 0: train through the runtime's measured-site fusion with this network σ (metres); WiP-H only.
    "fusion_sigma_m": 0.0,
    # Where the anchors and the body are (data.Distribution.from_config): "narrow", "wide" or an object.
    "distribution": "narrow",
    # The share of noisy windows whose ranges err as radios on a body do (data.body_range_noise: per-pair
    # offsets, a positive bias through the body) instead of by the paper's eq. 15.
    "body_bias_prob": 0.0,
    # Which validation picks best.pt: "other" (the second lab's PE, or EEE for WiP-SI) or "same" (the
    # training lab's held-out files: keeps the second lab unseen, for leave-one-lab-out figures).
    "select_on": "other",
    # An uncertainty head (a σ per node, trained with the Gaussian NLL weighted `nll_weight`); with
    # `train_only` = "sigma" every other parameter stays frozen (an uncertainty head for trained weights).
    "uncertainty": False, "nll_weight": 0.0, "train_only": None,
    # More training data drawn beside `data`: [{"data": npz or list, "share": fraction of each batch}], e.g.
    # an animal's sites (`dataset build --layout quadruped`) for WiP-SI. Their train split is used.
    "extra_data": [],
    # An animal's windows are scaled by a factor drawn log-uniformly from [low, high] (data.WindowSampler).
    "animal_scale": [1.0, 5.0],
}


def with_defaults(cfg: dict) -> dict:
    """`cfg` with every key it lacks at its default: configs and checkpoints from before a key existed."""
    return dict(DEFAULTS, **cfg)


def load_config(path):
    if not path:
        return dict(DEFAULTS)
    with open(path) as f:
        return with_defaults(json.load(f))


def build_model(cfg):
    cfg = with_defaults(cfg)
    sites = LAYOUTS[cfg["layout"]]
    if cfg["variant"] == "h":
        nodes, site_index = 27, sites + [24, 25, 26]
    else:
        nodes, site_index = len(sites) + 3, list(range(len(sites) + 3))
    return WiP(nodes, len(sites) + 3, site_index, cfg["window"], d=cfg["d"], heads=cfg["heads"], layers=cfg["layers"], ff=cfg["ff"],
               dropout=cfg["dropout"], shape_invariant=cfg["variant"] == "si", use_stj=cfg["use_stj"], use_gate=cfg["use_gate"],
               use_pwd_head=cfg["use_pwd_head"], prior_refine_iters=cfg["prior_refine_iters"],
               prior_partial_sites=cfg["prior_partial_sites"], uncertainty=cfg["uncertainty"])



def load_checkpoint(ckpt):
    """The model and its config (with defaults) from a checkpoint file, in eval mode."""
    ck = torch.load(ckpt, map_location="cpu", weights_only=False)
    cfg = with_defaults(ck["cfg"])
    model = build_model(cfg)
    model.load_state_dict(ck["model"])
    model.eval()
    return model, cfg
