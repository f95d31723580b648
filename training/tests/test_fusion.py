import torch

from wip_train.fusion import fuse, site_limbs
from wip_train.model import pairwise_distances
from wip_train.skeleton import LAYOUTS, SMPL24_PARENTS

SITES = LAYOUTS["feet"]
LIMBS = site_limbs(SMPL24_PARENTS, SITES)


def body_and_ranges(seed=0):
    """A random SMPL-sized point set [1,1,27,3] near the anchors (normalised units) and its sites' ranges."""
    g = torch.Generator().manual_seed(seed)
    anchors = torch.tensor([[0.0, 0, 0], [4, 0, 0], [0, 0, 4]])
    body = torch.rand(1, 1, 24, 3, generator=g) * torch.tensor([1.0, 2.5, 1.0]) + torch.tensor([1.5, 0.05, 1.5])
    nodes = torch.cat([body, anchors.expand(1, 1, 3, 3)], dim=2)
    measured = torch.cat([body[:, :, SITES], anchors.expand(1, 1, 3, 3)], dim=2)
    return nodes, pairwise_distances(measured)


def test_limbs_follow_the_runtime_rule():
    # Same chains as plugin/solve/site_fusion.rs: up to the limb's fixed first joint; hands below wrists.
    assert LIMBS[0] == ([], [])
    assert LIMBS[1] == ([15, 12], [])
    assert LIMBS[2] == ([20, 18, 16, 13], [22])
    assert LIMBS[4] == ([10, 7, 4, 1], [])


def test_exact_ranges_put_the_sites_on_their_measurement_and_the_anchors_stay():
    truth, meas = body_and_ranges()
    off = truth.clone()
    off[..., :24, :] += 0.05  # the whole body shifted: the root fixes it
    off[..., 20, :] += torch.tensor([0.0, 0.0, 0.2])  # and the left wrist further off
    out = fuse(off, meas, torch.ones_like(meas), torch.tensor([0.6]), 0.025, SITES, LIMBS, 24)
    assert torch.allclose(out[..., SITES, :], truth[..., SITES, :], atol=2e-3)
    assert torch.equal(out[..., 24:, :], off[..., 24:, :])
    # The hand moved with the wrist; the collar (the arm's first joint) only with the root.
    assert torch.allclose(out[..., 22, :] - off[..., 22, :], out[..., 20, :] - off[..., 20, :], atol=1e-5)
    assert torch.allclose(out[..., 13, :] - off[..., 13, :], out[..., 0, :] - off[..., 0, :], atol=1e-5)


def test_a_site_without_anchor_ranges_keeps_the_network_place_and_gradients_flow():
    truth, meas = body_and_ranges(1)
    mask = torch.ones_like(meas)
    mask[..., 2, 6:] = 0  # left wrist: no anchor ranges
    mask[..., 6:, 2] = 0
    pose = (truth + 0.03).requires_grad_(True)
    out = fuse(pose, meas * mask, mask, torch.tensor([0.6]), 0.025, SITES, LIMBS, 24)
    root_shift = out[..., 0, :] - pose[..., 0, :]
    # The wrist moved only with the root (its own limb correction is zero).
    assert torch.allclose(out[..., 20, :] - pose[..., 20, :], root_shift, atol=1e-4)
    out.square().sum().backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0
