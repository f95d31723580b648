"""Training loop: `python -m wip_train.train --config configs/wip_h_small.json --out runs/NAME`.

- Teacher forcing over whole windows (one pass trains every position of a window), with self-feeding
  against exposure bias: after a warm-up, most windows take the model's own detached PWD predictions as
  their history (the run-time situation).
- Stage I on clean distances; stage II adds eq.-15 noise and trains only the gated cross-attention and the
  STJ-SA layers (the rest frozen), as in the paper.
- Resumable: `runs/NAME/ckpt.pt` holds model, optimiser, step and the best validation score; rerunning the
  same command continues. `best.pt` is the checkpoint with the lowest second-lab validation PE.
- Logs: `log.csv` (one row per log interval) and `loss.png` (curves).
- `torchrun --nproc_per_node=K -m wip_train.train ...` runs DDP (gloo on CPU, nccl on GPUs); only rank 0
  writes.
"""

import argparse
import csv
import json
import os
import time

import numpy as np
import torch

from .config import build_model, load_config
from .data import Distribution, MotionData, WindowSampler
from .evaluate import evaluate_segments
from .fusion import fuse_for
from .losses import gaussian_nll, losses
from .skeleton import LAYOUTS, end_effector_nodes

def fill_startup_stats(model, data, layout, frames=5000, seed=0):
    """The start-up rule's statistics: the mean normalised body PWD and each joint's nearest site."""
    rng = np.random.default_rng(seed)
    all_frames = np.concatenate(data.clips)
    pick = all_frames[rng.integers(0, len(all_frames), size=min(frames, len(all_frames)))]
    d = np.sqrt(((pick[:, :, None] - pick[:, None, :]) ** 2).sum(-1))
    d = d / d[:, 0, 15][:, None, None]
    mean = d.mean(0)
    sites = LAYOUTS[layout]
    model.seed_body_pwd.copy_(torch.from_numpy(mean.astype(np.float32)))
    model.nearest_site.copy_(torch.from_numpy(mean[:, sites].argmin(1)))


def warm_start(model, state: dict, source: str, drop_unused: bool = False) -> list:
    """Loads a checkpoint's weights into `model` for a new run (`--init`); returns the parameters the
    checkpoint lacks (they keep their initialisation). A different window length keeps the current frame's
    time embedding at the last position: added older positions get the oldest learned one, a shorter window
    drops the oldest. Checkpoint parameters the config has no place for are an error unless `drop_unused`
    (ablating a trained model: `use_stj=false` and so on), because a config that differs from the
    checkpoint's by mistake would otherwise train a different model without a word."""
    state = dict(state)
    te = state["time_embed"]
    old_w, new_w = te.shape[0], model.window
    if old_w != new_w:
        state["time_embed"] = torch.cat([te[:1].repeat(max(new_w - old_w, 0), 1), te[max(old_w - new_w, 0):]])
    missing, unexpected = model.load_state_dict(state, strict=False)
    if unexpected:
        if not drop_unused:
            raise SystemExit(f"--init {source}: parameters this config does not have: {unexpected}")
        print(f"--init {source}: dropped parameters this config does not have: {unexpected}")
    return missing


def stage2_trainable(name: str) -> bool:
    """Parameters trained in stage II: the gated cross-attention and the STJ-SA layers."""
    return any(k in name for k in (".cross.", ".norm_c.", ".gate.", ".stj.", ".norm_s."))


def to_t(batch, device):
    return {k: torch.from_numpy(v).to(device) for k, v in batch.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", nargs="*", default=[], help="overrides, key=json-value")
    ap.add_argument("--init", default=None, help="start a new run from this checkpoint's weights (parameters it lacks keep their initialisation)")
    ap.add_argument("--init-drop-unused", action="store_true",
                    help="with --init: drop the checkpoint's parameters this config has no place for (ablations)")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop (with a checkpoint) after this long")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    for kv in args.set:
        k, v = kv.split("=", 1)
        cfg[k] = json.loads(v)

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
    if cfg["threads"]:
        torch.set_num_threads(cfg["threads"])
    torch.manual_seed(cfg["seed"] + rank)

    os.makedirs(args.out, exist_ok=True)
    model = build_model(cfg).to(device)
    full = cfg["variant"] == "h"
    end_effectors = end_effector_nodes(cfg["variant"], cfg["layout"])
    train = MotionData(cfg["data"], "train")

    def sampler_for(data, k):
        return WindowSampler(data, cfg["window"], cfg["layout"], cfg["variant"], cfg["noise_sigma"], cfg["noise_window"],
                             seed=cfg["seed"] + 1000 * rank + 100 * k, distribution=Distribution.from_config(cfg),
                             body_bias_prob=cfg["body_bias_prob"], animal_scale=tuple(cfg["animal_scale"]))

    sampler = sampler_for(train, 0)
    # Each extra dataset fills its share of every batch; the main one the rest.
    extras = [(sampler_for(MotionData(e["data"], "train"), k + 1), int(round(e["share"] * cfg["batch"])))
              for k, e in enumerate(cfg["extra_data"])]
    if sum(n for _, n in extras) >= cfg["batch"]:
        raise ValueError(f"extra_data: the shares leave nothing of a batch of {cfg['batch']} for {cfg['data']}")
    if cfg["select_on"] not in ("other", "same"):
        raise ValueError(f"select_on: expected \"other\" or \"same\", got {cfg['select_on']!r}")
    ckpt_path = os.path.join(args.out, "ckpt.pt")
    step, best, ck = 0, float("inf"), None
    if os.path.exists(ckpt_path):
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        step, best = ck["step"], ck["best"]
        if rank == 0:
            print(f"resumed {ckpt_path} at step {step}")
    elif args.init:
        init = torch.load(args.init, map_location=device, weights_only=False)
        missing = warm_start(model, init["model"], args.init, args.init_drop_unused)
        if rank == 0:
            print(f"initialised from {args.init} (step {init['step']}); new parameters: {missing}")
    else:
        fill_startup_stats(model, train, cfg["layout"])
    total_steps = cfg["steps_stage1"] + cfg["steps_stage2"]

    sigma_only = cfg["train_only"] == "sigma"
    if cfg["train_only"] not in (None, "sigma"):
        raise ValueError(f"train_only: expected null or \"sigma\", got {cfg['train_only']!r}")
    if (sigma_only or cfg["nll_weight"] > 0) and not cfg["uncertainty"]:
        raise ValueError("train_only = \"sigma\" and nll_weight > 0 need \"uncertainty\": true")

    def configure_stage(stage):
        for n, p in model.named_parameters():
            if sigma_only:
                p.requires_grad = n.startswith("sigma_head.")
                continue
            p.requires_grad = (stage == 1) or not cfg["freeze_in_stage2"] or stage2_trainable(n)
        params = [p for p in model.parameters() if p.requires_grad]
        o = torch.optim.AdamW(params, lr=cfg["lr"] * (1.0 if stage == 1 else 0.5), weight_decay=cfg["weight_decay"])
        return o

    stage = 1 if step < cfg["steps_stage1"] else 2
    opt = configure_stage(stage)
    if ck is not None and ck.get("stage") == stage and "opt" in ck:
        opt.load_state_dict(ck["opt"])
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    frac = sum(p.numel() for p in model.parameters() if p.requires_grad) / sum(p.numel() for p in model.parameters())
    if rank == 0:
        print(f"model: {sum(p.numel() for p in model.parameters())} parameters; stage {stage} trains {frac:.0%}")
    log_path = os.path.join(args.out, "log.csv")
    new_log = not os.path.exists(log_path)
    logf = open(log_path, "a", newline="") if rank == 0 else None
    log = csv.writer(logf) if logf else None
    if log and new_log:
        log.writerow(["step", "stage", "loss", "pd", "pos", "val_same_pe_cm", "val_other_pe_cm", "val_other_eee_cm", "seconds", "nll"])
    val_same = MotionData(cfg["val_same_lab"], "val")
    val_other = MotionData(cfg["val_other_lab"], None)
    start = time.time()
    run_avg = {}
    while step < total_steps:
        new_stage = 1 if step < cfg["steps_stage1"] else 2
        if new_stage != stage:
            stage = new_stage
            opt = configure_stage(stage)
            net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
            if rank == 0:
                frac = sum(p.numel() for p in model.parameters() if p.requires_grad) / sum(p.numel() for p in model.parameters())
                print(f"stage {stage}: training {frac:.0%} of the parameters")
        for one in [sampler] + [e for e, _ in extras]:
            one.noise_prob = cfg["stage1_noise_prob"] if stage == 1 else cfg["stage2_noise_prob"]
        lr_scale = 0.5 * (1 + np.cos(np.pi * min(step / total_steps, 1.0)))
        for g in opt.param_groups:
            g["lr"] = cfg["lr"] * (1.0 if stage == 1 else 0.5) * max(lr_scale, 0.05)
        model.train()
        parts = [sampler.sample(cfg["batch"] - sum(n for _, n in extras))] + [e.sample(n) for e, n in extras if n > 0]
        b = to_t({k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, device)
        # Self-feeding against exposure bias: at run time the history is the model's own output, so after a
        # warm-up most windows replace the teacher-forced history by the model's own (detached) PWD
        # predictions, iterated `self_feed_passes` times.
        if step >= cfg["self_feed_after"] and np.random.random() < cfg["self_feed_prob"]:
            with torch.no_grad():
                hist = b["prev_pwd"]
                for _ in range(cfg["self_feed_passes"]):
                    _, own = model(hist, b["meas_pwd"], b["meas_mask"])
                    hist = torch.cat([b["prev_pwd"][:, :1], own[:, :-1]], dim=1)
            b["prev_pwd"] = hist
        out = net(b["prev_pwd"], b["meas_pwd"], b["meas_mask"], with_sigma=cfg["uncertainty"])
        pose, pwd = out[0], out[1]
        if full and cfg["fusion_sigma_m"] > 0:
            pose = fuse_for(cfg, pose, b["meas_pwd"], b["meas_mask"], b["scale"])
        loss, terms = losses(pose, pwd, b["target"], stage=stage, full_body=full, weights=cfg["loss_weights"], ee=end_effectors)
        if cfg["uncertainty"]:
            # The σ head learns the raw pose's error (before fusion), which is what fusion weighs.
            terms["nll"] = gaussian_nll(out[0], out[2], b["target"], body=model.nodes - 3)
            loss = terms["nll"] if sigma_only else loss + cfg["nll_weight"] * terms["nll"]
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        for k, v in [("loss", loss.item())] + [(k, v.item()) for k, v in terms.items()]:
            run_avg[k] = 0.9 * run_avg.get(k, v) + 0.1 * v
        if rank != 0:
            continue
        evaluated = None
        if step % cfg["eval_every"] == 0 or step == total_steps:
            model.eval()
            same = evaluate_segments(model, cfg, val_same, segments=cfg["eval_segments"], noise=True, seed=1)
            other = evaluate_segments(model, cfg, val_other, segments=cfg["eval_segments"], noise=True, seed=2)
            chosen = other if cfg["select_on"] == "other" else same
            # Training only σ leaves the pose as it was: the checkpoint with the best-calibrated σ wins.
            key = chosen["nll"] if sigma_only else chosen["pe_cm"] if full else chosen["eee_cm"]
            evaluated = (same, other)
            if key < best:
                best = key
                torch.save({"model": model.state_dict(), "cfg": cfg, "step": step, "val_other": other, "val_same": same}, os.path.join(args.out, "best.pt"))
            print(f"step {step} stage {stage} loss {run_avg['loss']:.4f} | val same-lab PE {same['pe_cm']:.1f} EEE {same['eee_cm']:.1f} | "
                  f"other-lab PE {other['pe_cm']:.1f} EEE {other['eee_cm']:.1f} cm | "
                  + (f"σ: same-lab NLL {same['nll']:.3f} z² {same['z2']:.2f}, other-lab NLL {other['nll']:.3f} z² {other['z2']:.2f} | " if "nll" in same else "")
                  + f"same-lab jerk {same['jerk_km_s3']:.2f} (truth {same['jerk_truth_km_s3']:.2f}) km/s3 | {time.time() - start:.0f} s", flush=True)
        if step % cfg["log_every"] == 0 or evaluated:
            log.writerow([step, stage, f"{run_avg['loss']:.5f}", f"{run_avg['pd']:.5f}", f"{run_avg['pos']:.5f}",
                          f"{evaluated[0]['pe_cm']:.2f}" if evaluated else "", f"{evaluated[1]['pe_cm']:.2f}" if evaluated else "",
                          f"{evaluated[1]['eee_cm']:.2f}" if evaluated else "", f"{time.time() - start:.0f}",
                          f"{run_avg['nll']:.4f}" if "nll" in run_avg else ""])
            logf.flush()
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "cfg": cfg, "step": step, "stage": stage, "best": best}, ckpt_path)
        if args.max_minutes and time.time() - start > 60 * args.max_minutes:
            torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "cfg": cfg, "step": step, "stage": stage, "best": best}, ckpt_path)
            print(f"stopping after {args.max_minutes} min at step {step}; rerun to resume")
            break
    if rank == 0:
        plot(log_path, os.path.join(args.out, "loss.png"))
    if world > 1:
        torch.distributed.destroy_process_group()


def plot(log_path, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(log_path)))
    if not rows:
        return
    steps = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].semilogy(steps, [float(r["loss"]) for r in rows], label="total")
    ax[0].semilogy(steps, [float(r["pd"]) for r in rows], label="L_pd")
    ax[0].semilogy(steps, [float(r["pos"]) for r in rows], label="L_pos")
    ax[0].set_xlabel("step")
    ax[0].legend()
    ax[0].set_title("training loss (normalised units)")
    ev = [r for r in rows if r["val_other_pe_cm"]]
    if ev:
        s = [int(r["step"]) for r in ev]
        ax[1].plot(s, [float(r["val_same_pe_cm"]) for r in ev], "o-", label="PE same lab")
        ax[1].plot(s, [float(r["val_other_pe_cm"]) for r in ev], "o-", label="PE other lab")
        ax[1].plot(s, [float(r["val_other_eee_cm"]) for r in ev], "o-", label="EEE other lab")
        ax[1].set_xlabel("step")
        ax[1].set_ylabel("cm (autoregressive, paper noise)")
        ax[1].legend()
    fig.tight_layout()
    fig.savefig(png, dpi=100)


if __name__ == "__main__":
    main()
