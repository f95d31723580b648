import json

import numpy as np
import onnxruntime as ort
import torch

from wip_train.data import paper_noise
from wip_train.export import export
from wip_train.model import inverse_sym3, pairwise_distances, refine_sites, trilaterate
from wip_train.config import build_model, load_config


def cfg_for(variant="h", **over):
    cfg = load_config(None)
    cfg.update(variant=variant, window=4, d=32, heads=2, layers=2, ff=64, dropout=0.0)
    cfg.update(over)
    return cfg


def inputs(b, w, n, m, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, w, n, n, generator=g), torch.rand(b, w, m, m, generator=g), torch.ones(b, w, m, m)


def geometric_inputs(b, w, n, m, seed=0):
    """PWDs of real point sets (a body near anchors at 3 normalised units), as the model sees at run time."""
    g = torch.Generator().manual_seed(seed)
    anchors = torch.tensor([[0.0, 0, 0], [3, 0, 0], [0, 0, 3]])
    body = torch.rand(b, w, n - 3, 3, generator=g) * torch.tensor([1.0, 1.8, 1.0]) + torch.tensor([1.0, 0.05, 1.0])
    nodes = torch.cat([body, anchors.expand(b, w, 3, 3)], dim=2)
    d = torch.cdist(nodes, nodes)
    sites = [0, 15, 20, 21, 10, 11] if n == 27 else list(range(n - 3))
    idx = sites + [n - 3, n - 2, n - 1]
    meas = d[:, :, idx][:, :, :, idx]
    return d, meas, torch.ones_like(meas)


def test_shapes_for_both_variants():
    for variant, n in (("h", 27), ("si", 9)):
        m = build_model(cfg_for(variant)).eval()
        pose, pwd = m(*inputs(2, 4, n, 9))
        assert pose.shape == (2, 4, n, 3) and pwd.shape == (2, 4, n, n)
        assert torch.all(pwd >= 0) and torch.allclose(pwd, pwd.transpose(-1, -2))
        assert torch.all(torch.diagonal(pwd, dim1=-2, dim2=-1) == 0)


def test_outputs_are_causal_in_time():
    m = build_model(cfg_for()).eval()
    a = inputs(1, 4, 27, 9, seed=1)
    b = [x.clone() for x in a]
    b[0][:, 3] += 1.0
    b[1][:, 3] += 1.0
    pa, _ = m(*a)
    pb, _ = m(*b)
    assert torch.allclose(pa[:, :3], pb[:, :3], atol=1e-6), "earlier positions must not see later inputs"
    assert not torch.allclose(pa[:, 3], pb[:, 3])


def test_masked_entries_do_not_matter_and_all_masked_stays_finite():
    for refine, partial in ((0, False), (4, False), (4, True)):
        m = build_model(cfg_for(prior_refine_iters=refine, prior_partial_sites=partial)).eval()
        prev, meas, mask = inputs(1, 4, 27, 9, seed=2)
        # A site-site pair and a site-anchor pair dropped (the latter leaves site 2 without trilateration).
        for i, j in ((0, 1), (2, 7)):
            mask[:, :, i, j] = mask[:, :, j, i] = 0
        other = meas.clone()
        for i, j in ((0, 1), (2, 7)):
            other[:, :, i, j] = other[:, :, j, i] = 99.0
        assert torch.allclose(m(prev, meas, mask)[0], m(prev, other, mask)[0], atol=1e-6), refine
        none = torch.zeros_like(mask)
        pose, pwd = m(prev, meas, none)
        assert torch.isfinite(pose).all() and torch.isfinite(pwd).all(), refine


def test_wip_si_is_equivariant_to_permuting_the_sites():
    torch.manual_seed(0)  # the weights, whatever tests ran before
    sym = lambda x: 0.5 * (x + x.transpose(-1, -2))
    prev, meas, mask = inputs(1, 4, 9, 9, seed=3)
    check_si_equivariance(build_model(cfg_for("si")).eval(), sym(prev), sym(meas), mask)
    # The least-squares prior is checked on real geometry: on arbitrary numbers its 3x3 solves are
    # ill-conditioned enough that float32 rounding alone differs between orders.
    for partial in (False, True):
        m = build_model(cfg_for("si", prior_refine_iters=4, prior_partial_sites=partial)).eval()
        check_si_equivariance(m, *geometric_inputs(1, 4, 9, 9, seed=3))


def check_si_equivariance(m, prev, meas, mask):
    perm = torch.tensor([3, 0, 5, 1, 4, 2, 6, 7, 8])  # sites permuted, anchors stay last
    pp = prev[..., perm, :][..., :, perm]
    mp = meas[..., perm, :][..., :, perm]
    pose, pwd = m(prev, meas, mask)
    pose_p, pwd_p = m(pp, mp, mask)
    # float32 rounding differs between the two orders by up to 3e-5 (over 20 random initialisations);
    # a site the network treated by its place would be off by the inputs' own scale.
    assert torch.allclose(pose[..., perm, :], pose_p, atol=1e-4)
    assert torch.allclose(pwd[..., perm, :][..., :, perm], pwd_p, atol=1e-4)


def test_inverse_sym3_inverts():
    g = torch.Generator().manual_seed(7)
    a = torch.randn(5, 3, 3, generator=g, dtype=torch.float64)
    a = a @ a.transpose(-1, -2) + 0.1 * torch.eye(3, dtype=torch.float64)
    assert torch.allclose(inverse_sym3(a) @ a, torch.eye(3, dtype=torch.float64).expand(5, 3, 3), atol=1e-10)


def test_refine_sites_keeps_exact_ranges_and_cuts_noisy_ones_error():
    """On exact ranges the least-squares sites stay where trilateration put them; on noisy ranges (15 cm
    per pair, about what the paper's noise gives a single frame) they land nearer the truth than
    trilateration's, above all in height, which floor anchors observe poorly."""
    _, meas, mask = geometric_inputs(64, 1, 9, 9, seed=9)
    truth, _ = trilaterate(meas, mask)
    refined = refine_sites(truth, meas, mask, iters=4)
    assert torch.allclose(refined, truth, atol=1e-4)
    # Eq.-15 noise without the averaging (window 1): independent per pair; the rig's anchor pairs are exact.
    noise = torch.from_numpy(paper_noise(np.random.default_rng(8), (64, 9, 9), 0.15, 1)).float().unsqueeze(1)
    noise[..., -3:, -3:] = 0
    noisy = (meas + noise).clamp(min=0)
    tri, _ = trilaterate(noisy, mask)
    refined = refine_sites(tri, noisy, mask, iters=4)
    err = lambda p: (p[..., :-3, :] - truth[..., :-3, :]).norm(dim=-1).mean().item()
    assert err(refined) < 0.8 * err(tri), (err(refined), err(tri))
    assert (refined[..., :-3, 1] >= 0).all(), "no site below the floor"
    assert torch.equal(refined[..., -3:, :], tri[..., -3:, :]), "the anchors stay"


def test_pairwise_distances_known_case():
    p = torch.tensor([[0.0, 0, 0], [3, 4, 0], [0, 0, 1]])
    d = pairwise_distances(p)
    assert torch.allclose(d, torch.tensor([[0, 5, 1], [5, 0, 26 ** 0.5], [1, 26 ** 0.5, 0]]), atol=1e-4)


def test_onnx_export_matches_pytorch(tmp_path):
    for variant, n, refine in (("h", 27, 0), ("si", 9, 0), ("h", 27, 4), ("si", 9, 4)):
        cfg = cfg_for(variant, prior_refine_iters=refine, prior_partial_sites=variant == "si")
        m = build_model(cfg).eval()
        out = str(tmp_path / f"{variant}{refine}.onnx")
        export(m, cfg, out)
        assert not m.training, "export leaves the model in eval mode"
        s = ort.InferenceSession(out, providers=["CPUExecutionProvider"])
        x = geometric_inputs(3, 4, n, 9, seed=4)
        x[2][0, :, 2, 3] = x[2][0, :, 3, 2] = 0
        with torch.no_grad():
            pos, avail = m.measured_prior(x[1], x[2])  # the runtime's job: the graph takes them as inputs
            pose, pwd = m(*x)
        feeds = {"prev_pwd": x[0], "meas_pwd": x[1], "meas_mask": x[2], "meas_pos": pos, "meas_avail": avail}
        assert [i.name for i in s.get_inputs()] == list(feeds)
        o = s.run(None, {k: v.numpy() for k, v in feeds.items()})
        assert np.abs(o[0] - pose[:, -1].numpy()).max() < 1e-4
        assert np.abs(o[1] - pwd[:, -1].numpy()).max() < 1e-4
        meta = {p.key: p.value for p in __import__("onnx").load(out).metadata_props}
        for key in ("wip_contract_version", "variant", "node_names", "measured_nodes", "window", "fps", "normalisation", "seed_body_pwd", "nearest_site", "training_data_licence", "measured_prior"):
            assert key in meta, key
        assert json.loads(meta["measured_prior"])["refine_steps"] == refine


def test_last_only_equals_the_last_position_of_the_full_pass():
    for variant, n in (("h", 27), ("si", 9)):
        for use_stj, refine in ((True, 0), (False, 0), (True, 4)):
            cfg = dict(cfg_for(variant), use_stj=use_stj, prior_refine_iters=refine)
            m = build_model(cfg).eval()
            x = geometric_inputs(2, 4, n, 9, seed=5)
            with torch.no_grad():
                full = m(*x)
                last = m(*x, last_only=True)
            assert last[0].shape[1] == 1
            assert torch.allclose(full[0][:, -1], last[0][:, -1], atol=1e-5)
            assert torch.allclose(full[1][:, -1], last[1][:, -1], atol=1e-5)


def test_recover_rebuilds_a_checkpoint_from_its_onnx_export(tmp_path):
    from wip_train.recover import check_against, recover

    for variant in ("h", "si"):
        cfg = cfg_for(variant)
        m = build_model(cfg).eval()
        with torch.no_grad():
            for p in m.parameters():
                p.add_(torch.randn_like(p) * 0.1)
            m.seed_body_pwd.copy_(torch.rand(24, 24))
            m.nearest_site.copy_(torch.randint(0, 6, (24,)))
        out = str(tmp_path / f"{variant}.onnx")
        export(m, cfg, out)
        back, back_cfg = recover(out)
        assert back_cfg == cfg
        want, got = m.state_dict(), back.state_dict()
        assert set(want) == set(got)
        for k in want:
            assert torch.allclose(want[k].float(), got[k].float(), atol=1e-6), k
        assert check_against(back, out) < 1e-5


def test_recover_migrates_a_version_1_file_to_the_current_contract(tmp_path):
    """A version-1 file computed the measured prior inside its graph (3 inputs); `recover --export` rebuilds
    its weights and writes them in the current contract, whose graph takes the prior as inputs."""
    import onnx

    from wip_train import CONTRACT_VERSION
    from wip_train.recover import _LastStepV1, check_against, main

    cfg = cfg_for("h", prior_refine_iters=4)
    m = build_model(cfg).eval()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    old, new = str(tmp_path / "v1.onnx"), str(tmp_path / "v2.onnx")
    export(m, cfg, old, extra_meta={"wip_contract_version": "1", "training_git_revision": "abc123"},
           graph=(_LastStepV1(m), ["prev_pwd", "meas_pwd", "meas_mask"]))
    assert len(onnx.load(old).graph.input) == 3
    main(["--onnx", old, "--out", str(tmp_path / "ckpt.pt"), "--export", new])
    meta = {p.key: p.value for p in onnx.load(new).metadata_props}
    assert meta["wip_contract_version"] == str(CONTRACT_VERSION)
    assert meta["training_git_revision"] == "abc123", "the provenance is kept"
    assert len(onnx.load(new).graph.input) == 5
    assert check_against(m, new) < 1e-5 and check_against(m, old) < 1e-5


def test_the_sigma_output_is_exported_positive_and_recovered(tmp_path):
    from wip_train.recover import check_against, recover

    cfg = cfg_for("h", uncertainty=True, prior_refine_iters=4)
    m = build_model(cfg).eval()
    with torch.no_grad():
        # Distinct values everywhere, as trained weights have (the exporter merges equal initializers).
        g = torch.Generator().manual_seed(3)
        for p in m.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.1)
    out = str(tmp_path / "sigma.onnx")
    export(m, cfg, out)
    s = ort.InferenceSession(out, providers=["CPUExecutionProvider"])
    assert [o.name for o in s.get_outputs()] == ["pose", "pwd", "sigma"]
    x = geometric_inputs(2, 4, 27, 9, seed=6)
    with torch.no_grad():
        pos, avail = m.measured_prior(x[1], x[2])
        pose, _, sigma = m(*x, with_sigma=True)
    feeds = {"prev_pwd": x[0], "meas_pwd": x[1], "meas_mask": x[2], "meas_pos": pos, "meas_avail": avail}
    o = s.run(None, {k: v.numpy() for k, v in feeds.items()})
    assert o[2].shape == (2, 27) and (o[2] > 0).all()
    assert np.abs(o[2] - sigma[:, -1].numpy()).max() < 1e-5
    assert np.abs(o[0] - pose[:, -1].numpy()).max() < 1e-4
    meta = {p.key: p.value for p in __import__("onnx").load(out).metadata_props}
    assert meta["wip_contract_version"] == "3"
    back, back_cfg = recover(out)
    assert back_cfg["uncertainty"] and torch.allclose(back.sigma_head.weight, m.sigma_head.weight)
    assert check_against(back, out) < 1e-5
    plain = build_model(cfg_for("h"))
    try:
        plain(*x, with_sigma=True)
        raise AssertionError("a model without the head must refuse with_sigma")
    except ValueError as e:
        assert "uncertainty" in str(e)
