import numpy as np
import pytest
import torch

from wip_train.data import MotionData, WindowSampler, paper_noise, pwd_np
from wip_train.evaluate import evaluate_segments
from wip_train.losses import losses
from wip_train.config import build_model, load_config
from wip_train.train import fill_startup_stats, main, warm_start


def target(b=2, t=3):
    g = torch.Generator().manual_seed(0)
    x = torch.rand(b, t, 27, 3, generator=g)
    x[..., 1] += 0.1
    return x


def test_each_loss_on_known_cases():
    y = target()
    d = torch.cdist(y, y)
    total, terms = losses(y, d, y, stage=2)
    assert all(v.item() < 1e-6 for v in terms.values()), terms
    shifted = y + torch.tensor([0.3, 0.0, 0.0])
    _, terms = losses(shifted, d, y, stage=2)
    assert abs(terms["pos"].item() - 0.03) < 1e-6  # 0.3^2 / 3 coordinates
    assert abs(terms["refs"].item() - 0.03) < 1e-6
    assert terms["pd"].item() < 1e-6 and terms["rig"].item() < 1e-6 and terms["velo"].item() < 1e-9
    below = y.clone()
    below[..., 1] = -0.5
    _, terms = losses(below, d, y)
    assert abs(terms["grav"].item() - 0.5) < 1e-6
    _, terms = losses(y, d + 0.2, y)
    assert abs(terms["dd"].item() - 0.04 * (27 * 26) / (27 * 27)) < 1e-4 or abs(terms["dd"].item() - 0.04) < 1e-4
    assert "velo" not in losses(y, d, y, stage=1)[1]


def test_the_aligned_metric_losses_ignore_the_root_and_count_only_the_end_effectors():
    y = target()
    d = torch.cdist(y, y)
    w = {"pe": 1.0, "ee": 1.0}
    assert "pe" not in losses(y, d, y)[1]  # off by default
    _, terms = losses(y + torch.tensor([0.3, -0.2, 0.1]), d, y, weights=w, ee=[15, 20])
    assert terms["pe"].item() < 1e-6 and terms["ee"].item() < 1e-6  # a translated body is aligned away
    moved = y.clone()
    moved[..., 20, :] += torch.tensor([0.0, 0.4, 0.0])  # one end-effector 0.4 off
    _, terms = losses(moved, d, y, weights=w, ee=[15, 20])
    assert abs(terms["ee"].item() - 0.2) < 1e-6  # mean of 0 and 0.4, not squared
    assert abs(terms["pe"].item() - 0.4 / 24) < 1e-6  # over the 24 body nodes, the anchors left out
    with pytest.raises(ValueError, match="end-effector"):  # ee > 0 without indices must fail
        losses(moved, d, y, weights=w)


def test_paper_noise_has_the_averaged_spread():
    rng = np.random.default_rng(0)
    n = paper_noise(rng, (4000, 9, 9), 0.15, 5)
    assert np.allclose(n, np.swapaxes(n, 1, 2))
    assert abs(n[:, 0, 1].std() - 0.15 / np.sqrt(5)) < 0.005
    r1 = np.corrcoef(n[1:, 0, 1], n[:-1, 0, 1])[0, 1]
    assert abs(r1 - 0.8) < 0.05


def test_sampler_windows_are_normalised_masked_and_consistent(tiny_npz):
    data = MotionData(tiny_npz, "train")
    s = WindowSampler(data, window=4, seed=1)
    b = s.sample(16)
    assert b["prev_pwd"].shape == (16, 4, 27, 27) and b["meas_pwd"].shape == (16, 4, 9, 9) and b["target"].shape == (16, 4, 27, 3)
    assert np.allclose(b["meas_mask"], np.swapaxes(b["meas_mask"], -1, -2))
    assert (b["meas_mask"][..., -3:, -3:] == 1).all(), "anchor-anchor pairs are never masked"
    # Targets are normalised by the measured head-pelvis distance: about 1 on average.
    hp = np.linalg.norm(b["target"][..., 0, :] - b["target"][..., 15, :], axis=-1)
    assert 0.85 < hp.mean() < 1.15
    # Teacher forcing: position t's history is (a jittered copy of) the previous target frame.
    assert np.abs(pwd_np(b["target"][:, 0]) - b["prev_pwd"][:, 1]).mean() < 0.1
    # Anchors sit at their fixed normalised places.
    assert np.allclose(b["target"][:, :, 24], 0, atol=1e-6)
    si = WindowSampler(data, window=4, variant="si", seed=2).sample(4)
    assert si["target"].shape == (4, 4, 9, 3)


def test_training_runs_resumes_and_evaluates(tiny_npz, tmp_path):
    import json

    cfg = load_config(None)
    cfg.update(window=4, d=16, heads=2, layers=1, ff=32, batch=4, steps_stage1=3, steps_stage2=2, log_every=1, eval_every=5, eval_segments=2,
               data=tiny_npz, val_same_lab=tiny_npz, val_other_lab=tiny_npz, threads=1, self_feed_after=1, self_feed_prob=1.0)
    conf = tmp_path / "c.json"
    conf.write_text(json.dumps(cfg))
    out = tmp_path / "run"
    main(["--config", str(conf), "--out", str(out), "--set", "steps_stage1=2", "steps_stage2=0"])
    ck = torch.load(out / "ckpt.pt", weights_only=False)
    assert ck["step"] == 2
    main(["--config", str(conf), "--out", str(out)])
    ck = torch.load(out / "ckpt.pt", weights_only=False)
    assert ck["step"] == 5 and ck["stage"] == 2
    assert (out / "best.pt").exists() and (out / "loss.png").exists()
    m = build_model(cfg)
    fill_startup_stats(m, MotionData(tiny_npz, "train"), "feet")
    assert torch.isfinite(m.seed_body_pwd).all() and m.seed_body_pwd[0, 15] > 0.99
    r = evaluate_segments(m, cfg, MotionData(tiny_npz, "val"), segments=3, length=40)
    assert np.isfinite(r["pe_cm"]) and r["frames"] == 120


def test_mds_baseline_is_exact_on_clean_ranges(tiny_npz):
    from wip_train.evaluate import mds_baseline_eee
    from wip_train.skeleton import LAYOUTS

    data = MotionData(tiny_npz, "val")
    j = data.clips[0][:50] + np.array([1.0, 0.0, 1.0], dtype=np.float32)
    anchors = np.array([[0, 0, 0], [3, 0, 0], [0, 0, 3]], dtype=np.float32)
    nodes = np.concatenate([j[:, LAYOUTS["feet"]], np.broadcast_to(anchors, (50, 3, 3))], axis=1)
    truth = np.concatenate([j, np.broadcast_to(anchors, (50, 3, 3))], axis=1)
    assert mds_baseline_eee(pwd_np(nodes)[None], truth[None], "feet") < 0.5


def test_warm_start_keeps_the_current_frames_time_embedding():
    cfg = load_config(None)
    short = build_model(dict(cfg, window=4))
    long = build_model(dict(cfg, window=6))
    assert warm_start(long, short.state_dict(), "short") == []
    te_s, te_l = short.time_embed.detach(), long.time_embed.detach()
    assert torch.equal(te_l[2:], te_s) and torch.equal(te_l[0], te_s[0]) and torch.equal(te_l[1], te_s[0])
    assert torch.equal(long.pose_head.weight, short.pose_head.weight)
    back = build_model(dict(cfg, window=4))
    warm_start(back, long.state_dict(), "long")
    assert torch.equal(back.time_embed.detach(), te_l[2:])


def test_warm_start_refuses_parameters_the_config_lacks_unless_told_to_drop_them():
    cfg = load_config(None)
    full = build_model(cfg)
    no_stj = build_model(dict(cfg, use_stj=False))
    with pytest.raises(SystemExit, match="stj"):
        warm_start(no_stj, full.state_dict(), "full")
    assert warm_start(no_stj, full.state_dict(), "full", drop_unused=True) == []
    assert torch.equal(no_stj.blocks[0].cross.q.weight, full.blocks[0].cross.q.weight)


def test_the_prior_alone_is_measured_and_least_squares_beats_trilateration(tiny_npz):
    from wip_train.data import MotionData
    from wip_train.evaluate import prior_site_errors

    out = prior_site_errors(MotionData(tiny_npz, None), segments=8, length=100)
    assert set(out) == {0, 4}
    assert out[4]["eee_cm"] < out[0]["eee_cm"] and out[4]["world_cm"] < out[0]["world_cm"], out


def test_wide_distribution_anchors_placement_and_config():
    from wip_train.data import Distribution

    rng = np.random.default_rng(3)
    wide = Distribution.wide()
    for _ in range(200):
        a = wide.anchors(rng)
        sides = [np.linalg.norm(a[i] - a[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
        assert all(2.0 - 1e-5 <= s <= 12.0 + 1e-5 for s in sides), sides
        assert np.allclose(a[:, 1], 0) and np.allclose(a[0], 0) and a[1, 2] == 0 and a[2, 2] > 0
        p = wide.placement(rng, a)
        assert a.min(0)[0] - 6.0 <= p[0] <= a.max(0)[0] + 6.0 and p[1] == 0
    narrow = Distribution()
    a = narrow.anchors(rng)
    assert a[2, 0] == 0 and a[1, 2] == 0, "the narrow distribution keeps the right angle"
    assert Distribution.from_config({}) == narrow and Distribution.from_config({"distribution": "wide"}) == wide
    assert Distribution.from_config({"distribution": {"base": "wide", "body_mix_prob": 0.0}}).body_mix_prob == 0.0
    with pytest.raises(ValueError, match="unknown keys"):
        Distribution.from_config({"distribution": {"beyond": 3}})
    with pytest.raises(ValueError, match="expected"):
        Distribution.from_config({"distribution": "huge"})


def test_turned_paths_keep_speed_and_bones_and_mixing_keeps_the_legs(tiny_npz):
    from wip_train.data import mix_upper_body, turn_path
    from wip_train.skeleton import UPPER_BODY

    clip = MotionData(tiny_npz, "train").clips[0][:30]
    clip = clip + np.array([0.0, 0.0, 0.0], dtype=np.float32)
    heading = np.linspace(0, 1.5, len(clip))
    turned = turn_path(clip, heading)
    speed = lambda j: np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=-1)
    assert np.allclose(speed(turned), speed(clip), atol=1e-5)
    bone = lambda j: np.linalg.norm(j[:, 4] - j[:, 7], axis=-1)
    assert np.allclose(bone(turned), bone(clip), atol=1e-5)
    # A straight path turned by a heading that grows bends: the end lies off the straight line.
    straight = clip.copy()
    straight[:, :, 0] += np.arange(len(clip))[:, None] * 0.05
    bent = turn_path(straight, heading)
    assert abs(bent[-1, 0, 2] - straight[-1, 0, 2]) > 0.1
    other = np.roll(clip, 7, axis=0)
    mixed = mix_upper_body(clip, other)
    legs = [i for i in range(24) if i not in UPPER_BODY]
    assert np.array_equal(mixed[:, legs], clip[:, legs])
    arm = lambda j: np.linalg.norm(j[:, 18] - j[:, 20], axis=-1)
    assert np.allclose(arm(mixed), arm(other), atol=1e-5)
    assert not np.allclose(mixed[:, 15], clip[:, 15])


def test_wide_sampler_windows_are_finite_and_far(tiny_npz):
    from wip_train.data import Distribution

    data = MotionData(tiny_npz, "train")
    b = WindowSampler(data, window=4, seed=5, distribution=Distribution.wide()).sample(16)
    assert all(np.isfinite(v).all() for v in b.values())
    metres = b["target"] * b["scale"][:, None, None, None]
    assert np.linalg.norm(metres[:, 0, 24:], axis=-1).max() > 2.0, "anchors are spread beyond the narrow 1-5 m"


def test_data_from_several_files(tiny_npz):
    one = MotionData(tiny_npz, None)
    two = MotionData([tiny_npz, tiny_npz], None)
    assert len(two) == 2 * len(one) and two.fps == one.fps


def test_gaussian_nll_is_least_at_the_true_spread_and_ignores_the_pose_gradient():
    from wip_train.losses import gaussian_nll

    g = torch.Generator().manual_seed(0)
    target = torch.zeros(4, 50, 27, 3)
    pose = (target + 0.2 * torch.randn(target.shape, generator=g)).requires_grad_(True)
    nll = {s: gaussian_nll(pose, torch.full((4, 50, 27), s), target, body=24).item() for s in (0.1, 0.2, 0.4)}
    assert nll[0.2] < nll[0.1] and nll[0.2] < nll[0.4]
    sigma = torch.full((4, 50, 27), 0.2, requires_grad=True)
    gaussian_nll(pose, sigma, target, body=24).backward()
    assert pose.grad is None and sigma.grad is not None


def test_sigma_only_training_keeps_the_pose_and_learns_a_spread(tiny_npz, tmp_path):
    import json

    cfg = load_config(None)
    cfg.update(window=4, d=16, heads=2, layers=1, ff=32, batch=4, steps_stage1=1, steps_stage2=0, log_every=1, eval_every=100,
               eval_segments=2, data=tiny_npz, val_same_lab=tiny_npz, val_other_lab=tiny_npz, threads=1, self_feed_after=100)
    conf = tmp_path / "c.json"
    conf.write_text(json.dumps(cfg))
    main(["--config", str(conf), "--out", str(tmp_path / "base")])
    base = torch.load(tmp_path / "base" / "ckpt.pt", weights_only=False)["model"]
    main(["--config", str(conf), "--out", str(tmp_path / "sig"), "--init", str(tmp_path / "base" / "ckpt.pt"),
          "--set", "uncertainty=true", 'train_only="sigma"', "steps_stage1=30", "lr=0.01"])
    ck = torch.load(tmp_path / "sig" / "ckpt.pt", weights_only=False)
    changed = [k for k in base if not torch.equal(base[k], ck["model"][k])]
    assert changed == [], changed
    assert ck["model"]["sigma_head.bias"].item() != -2.2
    m = build_model(ck["cfg"])
    m.load_state_dict(ck["model"])
    r = evaluate_segments(m, ck["cfg"], MotionData(tiny_npz, "val"), segments=3, length=40)
    for key in ("nll", "z2", "cover95", "sigma_cm", "corr"):
        assert np.isfinite(r[key]), key
    try:
        main(["--config", str(conf), "--out", str(tmp_path / "bad"), "--set", 'train_only="sigma"'])
        raise AssertionError("train_only without the head must be refused")
    except ValueError as e:
        assert "uncertainty" in str(e)


def _standing():
    """A crude upright body along +Y at the origin (the Rust body test's)."""
    j = np.zeros((24, 3))
    for k, y in [(0, 1.0), (3, 1.1), (6, 1.25), (9, 1.3), (12, 1.5), (15, 1.6)]:
        j[k] = [0, y, 0]
    for s, x in [(0, 0.1), (1, -0.1)]:
        j[1 + s] = [x, 0.92, 0]
        j[4 + s] = [x, 0.5, 0]
        j[7 + s] = [x, 0.08, 0]
        j[10 + s] = [x, 0.03, 0.12]
        j[13 + s] = [x * 0.7, 1.45, 0]
        j[16 + s] = [x * 1.7, 1.42, 0]
        j[18 + s] = [x * 1.9, 1.15, 0]
        j[20 + s] = [x * 2.0, 0.9, 0]
        j[22 + s] = [x * 2.0, 0.82, 0]
    return j


def test_a_path_through_the_torso_is_blocked_and_one_beside_it_is_not():
    from wip_train.data import blocked_lengths
    j = _standing()[None]
    nodes = np.array([[[0, 1.2, -1.0], [0, 1.2, 1.0], [0.6, 1.2, -1.0], [0.6, 1.2, 1.0]]])
    b = blocked_lengths(j, nodes)
    assert 0.15 < b[0, 0, 1] < 0.35, b[0, 0, 1]  # the torso's 26 cm
    assert b[0, 2, 3] == 0.0
    assert np.allclose(b, np.swapaxes(b, -1, -2))


def test_body_range_noise_lengthens_paths_through_the_body_and_is_symmetric():
    from wip_train.data import body_range_noise
    rng = np.random.default_rng(0)
    j = np.repeat(_standing()[None], 400, axis=0)
    nodes = np.repeat(np.array([[[0, 1.2, -1.0], [0, 1.2, 1.0], [0.6, 1.2, -1.0], [0.6, 1.2, 1.0]]]), 400, axis=0)
    through, beside = [], []
    for _ in range(40):
        e = body_range_noise(rng, j[:10], nodes[:10])
        assert np.allclose(e, np.swapaxes(e, -1, -2)) and np.all(np.diagonal(e, axis1=1, axis2=2) == 0)
        through.append(e[:, 0, 1].mean())
        beside.append(e[:, 2, 3].mean())
    assert np.mean(through) > 0.1, np.mean(through)  # 0.3-0.9 m per metre of 26 cm, plus the tail
    assert abs(np.mean(beside)) < 0.03, np.mean(beside)  # only the offset, zero on average


def _rust_array(path, name):
    """The numbers of the Rust constant array `name` in `path` (relative to the repository root)."""
    import os
    import re
    root = os.path.join(os.path.dirname(__file__), "..", "..")
    text = open(os.path.join(root, path), encoding="utf-8").read()
    m = re.search(r"pub const " + name + r"\s*:\s*[^=]+=\s*(\[[^\]]*\]|[-0-9.e]+)\s*;", text)
    assert m, f"{name} not found in {path}"
    return [float(v) for v in re.findall(r"-?[0-9]+(?:\.[0-9]+)?(?:e-?[0-9]+)?", m.group(1))]


def test_the_python_body_and_skeleton_are_the_rust_ones():
    # The Rust core is the reference; these tables are copied by hand and must not drift.
    from wip_train.data import BONE_RADIUS_M, TAG_CLEARANCE_M
    from wip_train.skeleton import SMPL24_PARENTS
    assert list(BONE_RADIUS_M) == _rust_array("plugin/sim/body.rs", "BONE_RADIUS_M")
    assert [TAG_CLEARANCE_M] == _rust_array("plugin/sim/body.rs", "TAG_CLEARANCE_M")
    assert SMPL24_PARENTS == [int(v) for v in _rust_array("plugin/skeleton.rs", "SMPL24_PARENTS")]


def test_an_animals_sites_train_wip_si_scaled_with_its_anchors(quadruped_npz, tiny_npz):
    data = MotionData(quadruped_npz, "train")
    assert data.nodes == "quadruped" and data.clips[0].shape[1:] == (6, 3)
    with pytest.raises(ValueError, match="WiP-SI only"):
        WindowSampler(data, window=4, variant="h")
    with pytest.raises(ValueError, match="nodes are"):
        MotionData([tiny_npz, quadruped_npz])
    dog = WindowSampler(data, window=4, variant="si", seed=3).sample(64)
    assert dog["target"].shape == (64, 4, 9, 3) and np.isfinite(dog["meas_pwd"]).all()
    assert 0.1 < np.median(dog["scale"]) < 0.3, "a dog's withers-head distance, metres"
    # The scale is the withers-head distance wherever the permutation puts those two sites (without noise:
    # exactly): in every window the two highest sites (withers and head; the feet are on the floor) are 1
    # apart on average, wherever they are in the order.
    exact = WindowSampler(data, window=4, variant="si", seed=3, noise_sigma=0.0, dropout_max=0.0).sample(64)
    t = exact["target"][:, :, :6]
    upper = np.argsort(t[..., 1].mean(1), axis=-1)[:, -2:]
    d = pwd_np(t).mean(1)[np.arange(64), upper[:, 0], upper[:, 1]]
    assert np.allclose(d, 1.0, atol=1e-4), d
    assert len({tuple(sorted(u)) for u in upper}) > 5
    # Scaled windows: a camel's body, its anchors spaced to match (in normalised units the same picture).
    big = WindowSampler(data, window=4, variant="si", seed=3, animal_scale=(4.0, 4.0)).sample(64)
    assert 3.0 < np.median(big["scale"]) / np.median(dog["scale"]) < 5.5
    spacing = lambda b: np.linalg.norm(b["anchors"][:, 1] - b["anchors"][:, 0], axis=-1) * b["scale"]
    assert 3.0 < np.median(spacing(big)) / np.median(spacing(dog)) < 5.5
    # People's windows keep the pelvis-head scale with the sites permuted.
    si = WindowSampler(MotionData(tiny_npz, "train"), window=4, variant="si", seed=4).sample(32)
    assert 0.3 < np.median(si["scale"]) < 0.8


def test_training_mixes_an_animals_windows_into_each_batch(quadruped_npz, tiny_npz, tmp_path):
    import json

    cfg = load_config(None)
    cfg.update(variant="si", window=4, d=16, heads=2, layers=1, ff=32, batch=4, steps_stage1=2, steps_stage2=0, log_every=1,
               eval_every=2, eval_segments=2, data=tiny_npz, val_same_lab=tiny_npz, val_other_lab=tiny_npz, threads=1,
               extra_data=[{"data": quadruped_npz, "share": 0.5}])
    conf = tmp_path / "c.json"
    conf.write_text(json.dumps(cfg))
    main(["--config", str(conf), "--out", str(tmp_path / "run")])
    assert torch.load(tmp_path / "run" / "ckpt.pt", weights_only=False)["step"] == 2
    with pytest.raises(ValueError, match="leave nothing"):
        main(["--config", str(conf), "--out", str(tmp_path / "full"), "--set", 'extra_data=[{"data": "%s", "share": 1.0}]' % quadruped_npz])
