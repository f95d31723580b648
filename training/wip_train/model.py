"""The WiP network: a refinement-generative decoder over pairwise-distance (PWD) matrices.

Sequence layout (teacher forcing over whole windows, and the ONNX contract): position t of a window holds
the full PWD predicted for frame t-1 (`prev_pwd[:, t]`) and the sparse measurement of frame t
(`meas_pwd[:, t]`, `meas_mask[:, t]`); the output at position t is frame t's pose and full PWD. Every
attention is causal in time, so one pass trains all positions and at run time the last position is the
current frame.

Blocks (the paper's design):
- PWD embedding: each node's row of a PWD matrix becomes a d-dim token (a linear map of the row, i.e. a
  1-D convolution with kernel and stride = node count), plus node and time embeddings;
- masked (causal) temporal self-attention per node;
- gated cross-attention to the current measurement: A = CA(h, Emb(D~_t)), g = sigmoid(W_g h),
  h <- A * g + dropout(h);
- STJ-SA: self-attention over all T x N tokens of the window (block-causal in time), post-norm;
- a feed-forward layer;
- heads: pose (N x 3) and PWD (N x N, symmetrised, non-negative, zero diagonal); optionally (`uncertainty`)
  a σ per node: the standard deviation, per axis, of that node's position error, trained with a Gaussian
  negative log-likelihood (`losses.gaussian_nll`).

WiP-SI (shape-invariant) uses no per-node identity embedding for body nodes (only body vs anchor), so it is
equivariant to permutations of the sites, and is trained on randomly permuted sites.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F


def pairwise_distances(p: torch.Tensor) -> torch.Tensor:
    """Euclidean distance matrix of points [..., N, 3] -> [..., N, N], with a gradient-safe diagonal."""
    diff = p.unsqueeze(-2) - p.unsqueeze(-3)
    return torch.sqrt((diff * diff).sum(-1) + 1e-9) * (1 - torch.eye(p.shape[-2], device=p.device, dtype=p.dtype))


# The measured prior's fixed settings, in normalised units (the contract's `measured_prior` metadata).
SITE_WEIGHT = 0.5
DAMPING = 1e-2
LEVENBERG = 0.1
MIN_HEIGHT = 1e-3  # trilateration's lowest height above the floor
ROOT_WEIGHT = 100.0  # WiP-H: the pelvis site dominates the base point


def trilaterate(meas, mask):
    """Positions [B,T,M,3] of the measured nodes in the anchors' frame from a measurement [B,T,M,M] (sites
    first, anchors o, x, z last), and their availability [B,T,M] (1 when all three anchor ranges are valid;
    anchors are always available at their places)."""
    eps = 1e-6
    a = meas[..., -3, -2].clamp(min=1e-3)
    d_oz, d_xz = meas[..., -3, -1], meas[..., -2, -1]
    bx = (d_oz**2 - d_xz**2 + a**2) / (2 * a)
    bz = torch.sqrt((d_oz**2 - bx**2).clamp(min=eps))
    do, dx, dz = meas[..., :-3, -3], meas[..., :-3, -2], meas[..., :-3, -1]
    a_, bx_, bz_ = a.unsqueeze(-1), bx.unsqueeze(-1), bz.unsqueeze(-1)
    x = (do**2 - dx**2 + a_**2) / (2 * a_)
    z = (do**2 - dz**2 + bx_**2 + bz_**2 - 2 * bx_ * x) / (2 * bz_)
    y = torch.sqrt((do**2 - x**2 - z**2).clamp(min=MIN_HEIGHT**2))
    sites = torch.stack([x, y, z], dim=-1)
    zero = torch.zeros_like(a)
    anchors = torch.stack([torch.stack([zero, zero, zero], -1), torch.stack([a, zero, zero], -1), torch.stack([bx, zero, bz], -1)], dim=-2)
    avail = mask[..., :-3, -3] * mask[..., :-3, -2] * mask[..., :-3, -1]
    pos = torch.cat([sites, anchors], dim=-2)
    avail = torch.cat([avail, torch.ones_like(avail[..., :3])], dim=-1)
    return pos, avail


def inverse_sym3(h):
    """Inverse of symmetric 3x3 matrices [..., 3, 3] by the adjugate: for a symmetric matrix the adjugate's
    rows are the cross products of the other two rows. Plain arithmetic in few graph nodes, because every node
    of the live graph costs a fixed dispatch time in tract."""
    r1 = h[..., [1, 2, 0], :]
    r2 = h[..., [2, 0, 1], :]
    adj = r1[..., [1, 2, 0]] * r2[..., [2, 0, 1]] - r1[..., [2, 0, 1]] * r2[..., [1, 2, 0]]
    det = (h[..., :1, :] * adj[..., :1, :]).sum(-1, keepdim=True)
    return adj / det


def refine_sites(pos, meas, mask, iters: int, site_weight: float = SITE_WEIGHT, damping: float = DAMPING,
                 levenberg: float = LEVENBERG):
    """Least-squares multilateration: `iters` block-Jacobi Gauss-Newton steps that move every site [B,T,M,3]
    (anchors, the last three, stay) towards the positions that best fit *all* its measured ranges — to the
    anchors and to the other sites (weighted `site_weight`) — instead of the three anchor ranges that
    trilateration uses. Each step solves every site's own 3x3 normal equations with the others held, damped by
    `damping` plus `levenberg` times a third of the matrix's trace (the site's summed range weights): without
    that, a site left with a few nearly collinear ranges by dropped pairs can be thrown metres away. A site
    never goes below the floor (y = 0).

    Why: with the anchors on the floor, trilateration's height is badly conditioned near the ground, and the
    sites' own ranges are ignored. On held-out motion under paper noise, 4 steps take the sites' pelvis-aligned
    error from 24 to 11 cm and their world error from 17 to 10 cm (training/README.md, "Measured prior")."""
    ns = meas.shape[-1] - 3
    sites, anchors = pos[..., :ns, :], pos[..., ns:, :]
    w = torch.ones(meas.shape[-1], dtype=pos.dtype, device=pos.device)
    w[:ns] = site_weight
    w = (w * (1 - torch.eye(ns, meas.shape[-1], dtype=pos.dtype, device=pos.device))) * mask[..., :ns, :]
    target = meas[..., :ns, :]
    up = torch.tensor([0.0, 1.0, 0.0], dtype=pos.dtype, device=pos.device)
    eye = torch.eye(3, dtype=pos.dtype, device=pos.device)
    reg = (damping + (levenberg / 3.0) * w.sum(-1).unsqueeze(-1).unsqueeze(-1)) * eye
    for _ in range(iters):
        nodes = torch.cat([sites, anchors], dim=-2)
        diff = sites.unsqueeze(-2) - nodes.unsqueeze(-3)  # [B,T,ns,M,3]
        dist = torch.sqrt((diff * diff).sum(-1) + 1e-9)
        unit = diff / dist.unsqueeze(-1)
        resid = (dist - target) * w
        grad = (unit * resid.unsqueeze(-1)).sum(-2)
        wu = unit * w.unsqueeze(-1)
        normal = wu.transpose(-1, -2) @ unit + reg
        sites = sites - (inverse_sym3(normal) @ grad.unsqueeze(-1)).squeeze(-1)
        sites = sites - (sites * up).clamp(max=0.0)  # y < 0 lifted to the floor
    return torch.cat([sites, anchors], dim=-2)


def base_weights(avail, root_weight: float):
    """Weights [B,T,M] of the base point: the available sites, the root site `root_weight`, anchors 0."""
    ones = torch.ones_like(avail)
    return avail * torch.cat([root_weight * ones[..., :1], ones[..., 1:-3], 0.0 * ones[..., -3:]], dim=-1)


def measured_prior(meas, mask, refine_iters: int, partial_sites: bool, root_weight: float):
    """Where a measurement [B,T,M,M] puts the measured nodes: positions [B,T,M,3] in the anchors' frame
    (sites, then the anchors at their places) and availability [B,T,M] (1 for a site with all three anchor
    ranges; anchors 1). Each available site is trilaterated; an unavailable one starts at the base point
    (`base_weights`). With `refine_iters`, `refine_sites` then moves them over all usable ranges: with
    `partial_sites` every valid range, otherwise only those among available sites (an unavailable site then
    stays at the base point)."""
    pos, avail = trilaterate(meas, mask)
    wgt = base_weights(avail, root_weight)
    base = (pos * wgt.unsqueeze(-1)).sum(-2) / (wgt.sum(-1, keepdim=True) + 1e-6)
    pos = torch.where(avail.unsqueeze(-1) > 0, pos, base.unsqueeze(-2).expand_as(pos))
    if refine_iters > 0:
        usable = mask if partial_sites else mask * avail.unsqueeze(-1) * avail.unsqueeze(-2)
        pos = refine_sites(pos, meas, usable, refine_iters)
    return pos, avail


def prior_settings(refine_iters: int, partial_sites: bool, root_weight: float) -> dict:
    """`measured_prior`'s settings, every constant named, for the contract's metadata."""
    return {"refine_steps": int(refine_iters), "partial_sites": bool(partial_sites), "root_weight": float(root_weight),
            "site_weight": SITE_WEIGHT, "damping": DAMPING, "levenberg": LEVENBERG, "min_height": MIN_HEIGHT}


class Attention(nn.Module):
    """Multi-head attention written out (matmul + softmax), so the ONNX graph is plain and identical in
    every runtime. `bias` is added to the logits: 0 where allowed, a large negative number where not."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.h, self.dk = heads, d // heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.o = nn.Linear(d, d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x, ctx, bias=None):
        b, lq, d = x.shape
        lk = ctx.shape[1]
        q = self.q(x).reshape(b, lq, self.h, self.dk).transpose(1, 2)
        kv = self.kv(ctx).reshape(b, lk, 2, self.h, self.dk).permute(2, 0, 3, 1, 4)
        k, v = kv[0], kv[1]
        logits = q @ k.transpose(-1, -2) * (self.dk ** -0.5)
        if bias is not None:
            logits = logits + bias
        a = self.drop(torch.softmax(logits, dim=-1))
        return self.o((a @ v).transpose(1, 2).reshape(b, lq, d))

    def forward_frame_causal(self, x, frames: int):
        """Self-attention of x [B, frames*N, d] in which the tokens of frame k see frames 0..k: the same
        numbers as `forward(x, x, block-causal bias)`, computed frame block by frame block, so no masked
        logits are formed (about 40 % less softmax and matmul work for 6 frames)."""
        b, l, d = x.shape
        n = l // frames
        q = self.q(x).reshape(b, l, self.h, self.dk).transpose(1, 2)
        kv = self.kv(x).reshape(b, l, 2, self.h, self.dk).permute(2, 0, 3, 1, 4)
        k, v = kv[0], kv[1]
        outs = []
        for f in range(frames):
            qf = q[:, :, f * n : (f + 1) * n]
            kf, vf = k[:, :, : (f + 1) * n], v[:, :, : (f + 1) * n]
            a = self.drop(torch.softmax(qf @ kf.transpose(-1, -2) * (self.dk ** -0.5), dim=-1))
            outs.append(a @ vf)
        return self.o(torch.cat(outs, dim=2).transpose(1, 2).reshape(b, l, d))


NEG = -1e4
SIGMA_FLOOR = 1e-3  # normalised: about 0.6 mm, so the likelihood stays finite on exact poses


class Block(nn.Module):
    def __init__(self, d: int, heads: int, ff: int, dropout: float, use_stj: bool, use_gate: bool):
        super().__init__()
        self.temporal = Attention(d, heads, dropout)
        self.norm_t = nn.LayerNorm(d)
        self.cross = Attention(d, heads, dropout)
        self.norm_c = nn.LayerNorm(d)
        self.gate = nn.Linear(d, d) if use_gate else None
        self.drop = nn.Dropout(dropout)
        self.stj = Attention(d, heads, dropout) if use_stj else None
        self.norm_s = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Linear(ff, d))
        self.norm_f = nn.LayerNorm(d)

    def forward(self, h, meas, meas_bias, time_bias, stj_bias, last_only: bool = False):
        """`last_only`: return only the last position (what the live graph needs). The temporal and cross
        attentions still run over the whole window, because the last position's STJ-SA reads every token.
        `stj_bias` None: the block-causal STJ-SA is computed frame block by frame block (same numbers)."""
        b, t, n, d = h.shape
        # Temporal causal self-attention, per node.
        x = h.permute(0, 2, 1, 3).reshape(b * n, t, d)
        xn = self.norm_t(x)
        x = x + self.drop(self.temporal(xn, xn, time_bias))
        h = x.reshape(b, n, t, d).permute(0, 2, 1, 3)
        # Gated cross-attention to this position's measurement tokens.
        q = self.norm_c(h).reshape(b * t, n, d)
        kv = meas.reshape(b * t, meas.shape[2], d)
        a = self.cross(q, kv, meas_bias).reshape(b, t, n, d)
        if self.gate is not None:
            a = a * torch.sigmoid(self.gate(h))
        h = a + self.drop(h)
        # STJ-SA over all T x N tokens (post-norm), block-causal in time.
        if self.stj is not None:
            x = h.reshape(b, t * n, d)
            if last_only:
                # The last frame's tokens see every token of the window: no causal bias needed.
                q = x[:, -n:]
                h = self.norm_s(q + self.drop(self.stj(q, x))).reshape(b, 1, n, d)
            elif stj_bias is None:
                h = self.norm_s(x + self.drop(self.stj.forward_frame_causal(x, t))).reshape(b, t, n, d)
            else:
                h = self.norm_s(x + self.drop(self.stj(x, x, stj_bias))).reshape(b, t, n, d)
        elif last_only:
            h = h[:, -1:]
        return h + self.drop(self.ff(self.norm_f(h)))


class WiP(nn.Module):
    """WiP over `nodes` output nodes (joints + anchors) and `meas_nodes` measured nodes (sites + anchors).

    `site_index[k]` is the output node carrying measured node k (sites then anchors), used to place the
    measurement tokens' identities.
    """

    def __init__(self, nodes: int, meas_nodes: int, site_index, window: int, d: int = 64, heads: int = 4, layers: int = 2,
                 ff: int = 128, dropout: float = 0.1, shape_invariant: bool = False, use_stj: bool = True,
                 use_gate: bool = True, use_pwd_head: bool = True, prior_refine_iters: int = 0, prior_partial_sites: bool = False,
                 uncertainty: bool = False):
        super().__init__()
        self.prior_refine_iters = prior_refine_iters
        self.prior_partial_sites = prior_partial_sites
        # WiP-SI weighs all sites alike in the base point, which keeps it equivariant to their order.
        self.root_weight = 1.0 if shape_invariant else ROOT_WEIGHT
        self.nodes, self.meas_nodes, self.window = nodes, meas_nodes, window
        self.shape_invariant = shape_invariant
        self.use_pwd_head = use_pwd_head
        self.register_buffer("site_index", torch.tensor(site_index, dtype=torch.long), persistent=False)
        self.row_embed = nn.Linear(nodes, d)
        self.meas_embed = nn.Linear(2 * meas_nodes + 4, d)
        # Node identity: per joint for WiP-H; only body-vs-anchor (plus which anchor) for WiP-SI.
        self.node_embed = nn.Embedding(nodes if not shape_invariant else 4, d)
        self.time_embed = nn.Parameter(torch.zeros(window, d))
        nn.init.normal_(self.time_embed, std=0.02)
        self.blocks = nn.ModuleList(Block(d, heads, ff, dropout, use_stj, use_gate) for _ in range(layers))
        self.norm = nn.LayerNorm(d)
        self.pose_head = nn.Linear(d, 3)
        self.pwd_head = nn.Linear(d, max(nodes, 16))
        # σ per node (normalised units): softplus of a linear map of the node's final token, plus a floor.
        # The bias starts σ near 0.1 (about 6 cm), the size of the error under the paper's noise.
        self.sigma_head = nn.Linear(d, 1) if uncertainty else None
        if self.sigma_head is not None:
            nn.init.zeros_(self.sigma_head.weight)
            nn.init.constant_(self.sigma_head.bias, -2.2)
        # Start-up statistics (see `evaluate.seed_history`), filled from the training data before training.
        self.register_buffer("seed_body_pwd", torch.zeros(24, 24))
        self.register_buffer("nearest_site", torch.zeros(24, dtype=torch.long))
        t = torch.arange(window)
        self.register_buffer("time_bias", (t[None, :] > t[:, None]).float() * NEG, persistent=False)
        tt = t.repeat_interleave(nodes)
        self.register_buffer("stj_bias", (tt[None, :] > tt[:, None]).float() * NEG, persistent=False)

    def node_ids(self, n: int, device):
        if not self.shape_invariant:
            return torch.arange(n, device=device)
        body = n - 3
        return torch.cat([torch.zeros(body, dtype=torch.long, device=device), torch.arange(1, 4, device=device)])

    def rows(self, x, mask=None):
        """Row features: the raw rows for WiP-H; for WiP-SI the body entries sorted (a permutation-invariant
        description of the row) followed by the anchor entries, so the network is equivariant to the sites' order."""
        if mask is None:
            if not self.shape_invariant:
                return x
            return torch.cat([torch.sort(x[..., :-3], dim=-1).values, x[..., -3:]], dim=-1)
        v = x * mask
        if not self.shape_invariant:
            return torch.cat([v, mask], dim=-1)
        sv, idx = torch.sort(v[..., :-3] + (1.0 - mask[..., :-3]) * 1e3, dim=-1)
        sm = torch.gather(mask[..., :-3], -1, idx)
        return torch.cat([sv * sm, v[..., -3:], sm, mask[..., -3:]], dim=-1)

    def measured_prior(self, meas_pwd, meas_mask):
        """This model's measured prior (`measured_prior` with its settings): positions [B,T,M,3], availability
        [B,T,M]."""
        return measured_prior(meas_pwd, meas_mask, self.prior_refine_iters, self.prior_partial_sites, self.root_weight)

    def prior_settings(self) -> dict:
        """The measured prior's settings, as the ONNX contract's `measured_prior` metadata states them."""
        return prior_settings(self.prior_refine_iters, self.prior_partial_sites, self.root_weight)

    def forward(self, prev_pwd, meas_pwd, meas_mask, last_only: bool = False, prior=None, with_sigma: bool = False):
        """prev_pwd [B,T,N,N], meas_pwd [B,T,M,M], meas_mask [B,T,M,M] -> pose [B,T,N,3], pwd [B,T,N,N]; with
        `with_sigma` (a model built with `uncertainty`) also σ [B,T,N], each node's error per axis.

        `prior` is the measurement's measured prior `(positions [B,T,M,3], availability [B,T,M])`, computed
        here from `meas_pwd` when None; the exported graph takes it as inputs, because the runtime computes
        each frame's prior once instead of the whole window's at every step.

        `last_only` computes only the last position (T = 1 in the outputs): the same numbers as the last
        position of the full pass, with the final block's STJ-SA queries, feed-forward and heads run for one
        frame instead of T, and the other blocks' STJ-SA by causal frame blocks instead of a masked dense
        matrix (the exported live graph uses it)."""
        b, t, n, _ = prev_pwd.shape
        ids = self.node_ids(n, prev_pwd.device)
        h = self.row_embed(self.rows(prev_pwd)) + self.node_embed(ids) + self.time_embed[:t, None, :]
        # Measured geometry (`measured_prior`), relative to a base point (the pelvis site, or the mean of the
        # sites that have all three anchor ranges). The pose head predicts offsets from the same base: the
        # network refines the measured geometry instead of regressing absolute coordinates. With
        # `prior_partial_sites`, a site lacking an anchor range is placed from the ranges it has and counts as
        # measured; otherwise it stays out (its pairs get no weight) and unplaced. WiP-H ships without: its
        # weights were trained on the trilaterated prior, and such sites, placed for it, cost 1.2 cm PE under
        # realistic noise. WiP-SI, fine-tuned with them, ships with them (model card).
        if prior is None:
            prior = self.measured_prior(meas_pwd, meas_mask)
        pos, avail = prior
        wgt = base_weights(avail, self.root_weight)

        def base_of(p):
            return (p * wgt.unsqueeze(-1)).sum(-2) / (wgt.sum(-1, keepdim=True) + 1e-6)

        base = base_of(pos)
        # The sites whose measured position the network gets and starts from.
        placed = torch.ones_like(avail) if self.prior_refine_iters > 0 and self.prior_partial_sites else avail
        rel = (pos - base.unsqueeze(-2)) * placed.unsqueeze(-1)
        m = self.meas_embed(torch.cat([self.rows(meas_pwd, meas_mask), rel, avail.unsqueeze(-1)], dim=-1))
        m = m + self.node_embed(ids[self.site_index])
        # A measured node with no valid pair in this frame is hidden from the cross-attention (the anchors
        # always stay visible, so the softmax is defined even when every pair is masked).
        valid = (meas_mask.sum(-1) > 1.5).float()
        anchor = torch.zeros(valid.shape[-1], device=valid.device)
        anchor[-3:] = 1.0
        visible = torch.maximum(valid, anchor)
        meas_bias = ((1.0 - visible) * NEG).reshape(b * t, 1, 1, -1)
        time_bias = self.time_bias[:t, :t]
        stj_bias = None if last_only else self.stj_bias[: t * n, : t * n]
        for k, blk in enumerate(self.blocks):
            h = blk(h, m, meas_bias, time_bias, stj_bias, last_only=last_only and k == len(self.blocks) - 1)
        h = self.norm(h)
        if last_only:
            t = 1
            pos, placed, base = pos[:, -1:], placed[:, -1:], base[:, -1:]
        # Sites start from their own measured position (where placed), every other node from the base.
        prior = base.unsqueeze(-2).expand(b, t, n, 3)
        site_prior = torch.where(placed.unsqueeze(-1) > 0, pos, base.unsqueeze(-2).expand_as(pos))
        onehot = F.one_hot(self.site_index, n).to(h.dtype)  # [M, N]: measured node -> output node
        covered = onehot.sum(0)  # [N]
        prior = prior * (1 - covered)[:, None] + torch.einsum("mn,btmc->btnc", onehot, site_prior)
        pose = self.pose_head(h) + prior
        if self.use_pwd_head and self.shape_invariant:
            # Pairwise head (equivariant): distances between per-node embeddings.
            pwd = pairwise_distances(self.pwd_head(h)[..., :16])
        elif self.use_pwd_head:
            raw = self.pwd_head(h)
            pwd = F.softplus(0.5 * (raw + raw.transpose(-1, -2))) * (1 - torch.eye(n, device=h.device, dtype=h.dtype))
        else:
            pwd = pairwise_distances(pose)
        if not with_sigma:
            return pose, pwd
        if self.sigma_head is None:
            raise ValueError("with_sigma: this model has no uncertainty head (config `uncertainty`)")
        return pose, pwd, F.softplus(self.sigma_head(h)).squeeze(-1) + SIGMA_FLOOR
