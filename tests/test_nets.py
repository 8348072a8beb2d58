"""Networks: PointNet++-style encoder, U-Net, presets, shape checks, object conditioning."""

from __future__ import annotations

import pytest
import torch

from effgrasp.flow import flow_matching_loss, sample_ode
from effgrasp.nets import (
    PRESETS,
    EncoderConfig,
    ObjectConditionedNet,
    UNetConfig,
    build_net,
    farthest_point_sample,
    knn_group,
    net_config,
)


def _cloud(b: int, p: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pts = 0.05 * torch.randn(b, p, 3, generator=g)
    return pts, torch.nn.functional.normalize(pts, dim=-1)


def test_farthest_point_sampling_and_grouping() -> None:
    line = torch.arange(10.0).view(1, 10, 1) * torch.tensor([1.0, 0.0, 0.0])
    idx = farthest_point_sample(line.expand(2, -1, -1).contiguous(), 3)
    assert idx.tolist() == [[0, 9, 4]] * 2  # start, farthest end, then the middle (first of ties)
    pts, _ = _cloud(3, 200)
    idx = farthest_point_sample(pts, 50)
    assert all(len(set(row.tolist())) == 50 for row in idx)
    assert torch.equal(idx[1], farthest_point_sample(pts[1:2], 50)[0])  # batched == one by one
    centres = pts[:, :7]
    nn_idx = knn_group(centres, pts, 5)
    ref = torch.cdist(centres, pts).argsort(-1)[..., :5]
    assert torch.equal(nn_idx.sort(-1).values, ref.sort(-1).values)
    ball = knn_group(centres, pts, 5, radius=1e-6)  # only the centre itself lies within
    assert torch.equal(ball, torch.arange(7).view(1, 7, 1).expand(3, 7, 5))
    with pytest.raises(ValueError, match="cannot sample 300 of 200"):
        farthest_point_sample(pts, 300)


@pytest.mark.parametrize("preset,n_points,d_ctx", [("small", 512, 128), ("paper", 2048, 512)])
def test_forward_shapes(preset: str, n_points: int, d_ctx: int) -> None:
    torch.manual_seed(0)
    net = build_net(preset).eval()
    cfg = PRESETS[preset]
    assert cfg.encoder.n_points == n_points and cfg.encoder.n_tokens == 8 and cfg.encoder.d_ctx == d_ctx
    pts, nrm = _cloud(2, n_points)
    with torch.no_grad():
        ctx = net.encode(pts, nrm)
        assert ctx.shape == (2, 8, d_ctx) and torch.isfinite(ctx).all()
        x = torch.randn(3, 33)
        out = net(x, torch.rand(3), ctx[:1])
        assert out.shape == (3, 33) and torch.isfinite(out).all()
        # a (1, T, C) context is the same as the expanded one; a scalar t the same as (B,)
        t = torch.full((3,), 0.3)
        assert torch.allclose(net(x, t, ctx[:1]), net(x, torch.tensor(0.3), ctx[:1].expand(3, -1, -1)), atol=1e-6)
    if preset == "paper":
        assert cfg.unet.d_model == 512 and cfg.unet.n_blocks == 4 and cfg.unet.n_heads == 8


def test_set_abstraction_pools_like_the_plain_formula() -> None:
    """ReLU after the max-pool (the fast form) gives the values and gradients of
    max-pooling the full shared MLP's output (PointNet++'s form)."""
    from effgrasp.nets.pointnet import gather_points

    torch.manual_seed(0)
    net = build_net("small")
    pts, nrm = _cloud(3, 256, seed=2)
    level = net.encoder.levels[0]
    xyz = pts * net.encoder.config.xyz_scale
    centres, fast = level(xyz, nrm)
    idx = knn_group(centres, xyz, level.k)
    grouped = torch.cat([gather_points(xyz, idx) - centres.unsqueeze(2), gather_points(nrm, idx)], dim=-1)
    plain = level.mlp(grouped).amax(dim=2)
    assert torch.equal(fast, plain)
    weights = torch.randn_like(plain)
    g_fast = torch.autograd.grad((fast * weights).sum(), list(level.parameters()))
    g_plain = torch.autograd.grad((plain * weights).sum(), list(level.parameters()))
    for a, b in zip(g_fast, g_plain):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)


def test_batch_elements_are_independent() -> None:
    torch.manual_seed(0)
    net = build_net("small").eval()
    pts, nrm = _cloud(4, 512, seed=1)
    with torch.no_grad():
        ctx = net.encode(pts, nrm)
        assert torch.allclose(ctx[2:3], net.encode(pts[2:3], nrm[2:3]), atol=1e-5)
        x, t = torch.randn(4, 33), torch.rand(4)
        out = net(x, t, ctx)
        assert torch.allclose(out[1:2], net(x[1:2], t[1:2], ctx[1:2]), atol=1e-5)
        rep = net.repeat_context(ctx[:2], 3)
        assert rep.shape == (6, 8, 128) and torch.equal(rep[3], ctx[1])


def test_bad_shapes_raise() -> None:
    net = build_net("small", d_x=27)
    ctx = torch.zeros(2, 8, 128)
    with pytest.raises(ValueError, match=r"\(B, 27\).*d_x=27.*state size 33"):
        net(torch.zeros(2, 33), torch.zeros(2), ctx)
    with pytest.raises(ValueError, match=r"context must be \(B, T, 128\)"):
        net(torch.zeros(2, 27), torch.zeros(2), torch.zeros(2, 8, 64))
    with pytest.raises(ValueError, match=r"context batch \(3\) must be 1 or the state batch \(2\)"):
        net(torch.zeros(2, 27), torch.zeros(2), torch.zeros(3, 8, 128))
    with pytest.raises(ValueError, match=r"t must be \(B,\)"):
        net(torch.zeros(2, 27), torch.zeros(5), ctx)
    pts, nrm = _cloud(2, 512)
    with pytest.raises(ValueError, match="normals"):
        net.encode(pts)
    with pytest.raises(ValueError, match=r"points must be \(B, P, 3\)"):
        net.encode(pts[..., :2], nrm)
    with pytest.raises(ValueError, match="at least 128 points"):
        net.encode(pts[:, :100], nrm[:, :100])
    with pytest.raises(ValueError, match="unknown network preset 'huge'"):
        build_net("huge")


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="one entry per level"):
        EncoderConfig(centroids=(64, 8), neighbours=(16,), mlps=((32,), (64,)))
    with pytest.raises(ValueError, match="sampling"):
        EncoderConfig(sampling="grid")
    with pytest.raises(ValueError, match="divisible"):
        UNetConfig(d_model=100)
    with pytest.raises(ValueError, match="context channels"):
        net_config("small", d_ctx=64)
    assert net_config("paper", d_x=27).unet.d_x == 27


def test_random_sampling_encoder_and_state_tokens() -> None:
    torch.manual_seed(0)
    base = net_config("small", n_state_tokens=3)
    from dataclasses import replace
    cfg = replace(base, encoder=replace(base.encoder, sampling="random", radii=(0.5, 1.0, 2.0)))
    net = ObjectConditionedNet(cfg).eval()
    pts, nrm = _cloud(2, 512)
    with torch.no_grad():
        a = net.encode(pts, nrm, torch.Generator().manual_seed(0))
        b = net.encode(pts, nrm, torch.Generator().manual_seed(0))
        assert torch.equal(a, b) and a.shape == (2, 8, 128)
        assert net(torch.zeros(2, 33), torch.zeros(2), a).shape == (2, 33)


def test_small_net_learns_object_conditioning() -> None:
    # Two objects, one state each: after a few dozen Adam steps the sampled states depend
    # on the object the context came from (the encoder and cross-attention carry it).
    torch.manual_seed(0)
    net = build_net("small")
    g = torch.Generator().manual_seed(0)
    pts = 0.05 * torch.randn(2, 512, 3, generator=g)
    pts[1] *= torch.tensor([2.0, 0.5, 1.0])
    nrm = torch.nn.functional.normalize(pts, dim=-1)
    states = torch.stack([torch.full((33,), 0.5), torch.full((33,), -0.5)])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(60):
        ctx = net.encode(pts, nrm)
        idx = torch.randint(0, 2, (64,), generator=g)
        c = ctx[idx]
        loss = flow_matching_loss(lambda x, t, c=c: net(x, t, c), states[idx], g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-10:]) < 0.7 * sum(losses[:10])
    net.eval()
    with torch.no_grad():
        ctx = net.encode(pts, nrm)
        x0 = torch.randn(64, 33, generator=g)
        means = [float(sample_ode(net.bind(ctx[k:k + 1]), x0, 10).x1.mean()) for k in (0, 1)]
    assert means[0] > 0.2 and means[1] < -0.2, means
