"""PointNet++-style object encoder: set abstraction down to a few context tokens.

Pure torch, vectorised over the batch (the only Python loop is farthest point sampling's
loop over the chosen centroids, each iteration batched). No CUDA-only extensions.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import EncoderConfig

__all__ = [
    "PointNetEncoder",
    "SetAbstraction",
    "farthest_point_sample",
    "gather_points",
    "knn_group",
    "random_sample",
]


def farthest_point_sample(points: torch.Tensor, n: int) -> torch.Tensor:
    """Indices of `n` farthest-point-sampled points, starting from point 0 (deterministic).

    Args:
        points: (B, P, 3).
        n: samples per cloud, 1 <= n <= P.

    Returns:
        (B, n) long indices into P.
    """
    b, p, _ = points.shape
    if not 1 <= n <= p:
        raise ValueError(f"cannot sample {n} of {p} points (need 1 <= n <= P)")
    with torch.no_grad():
        pts = points.detach()
        idx = torch.zeros(b, n, dtype=torch.long, device=pts.device)
        dist = torch.full((b, p), float("inf"), dtype=pts.dtype, device=pts.device)
        farthest = torch.zeros(b, dtype=torch.long, device=pts.device)
        for i in range(n):
            idx[:, i] = farthest
            centre = pts.gather(1, farthest.view(b, 1, 1).expand(b, 1, 3))  # (B, 1, 3)
            dist = torch.minimum(dist, ((pts - centre) ** 2).sum(-1))
            farthest = dist.argmax(-1)
    return idx


def random_sample(points: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Indices of `n` distinct random points per cloud, (B, n) long."""
    b, p, _ = points.shape
    if not 1 <= n <= p:
        raise ValueError(f"cannot sample {n} of {p} points (need 1 <= n <= P)")
    keys = torch.rand(b, p, generator=generator, device=points.device if generator is None else generator.device)
    return keys.to(points.device).argsort(dim=1)[:, :n]


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather rows of `x (B, P, C)` at `idx (B, ...)` -> (B, ..., C)."""
    b, _, c = x.shape
    flat = idx.reshape(b, -1)
    out = x.gather(1, flat.unsqueeze(-1).expand(b, flat.shape[1], c))
    return out.reshape(*idx.shape, c)


def knn_group(centres: torch.Tensor, points: torch.Tensor, k: int, radius: float | None = None) -> torch.Tensor:
    """Neighbour indices of each centre: k nearest, or ball query when `radius` is set.

    The ball query keeps the k nearest points within `radius` and pads with the nearest
    one (PointNet++'s convention; the centre itself is a cloud point, so a group is never
    empty).

    Args:
        centres: (B, S, 3).
        points: (B, P, 3).
        k: group size, <= P.
        radius: ball radius, or None for plain kNN.

    Returns:
        (B, S, k) long indices into P.
    """
    if k > points.shape[1]:
        raise ValueError(f"group size k={k} exceeds the {points.shape[1]} points available")
    d2 = torch.cdist(centres, points).square()
    d2_k, idx = d2.topk(k, dim=-1, largest=False)
    if radius is not None:
        idx = torch.where(d2_k > radius**2, idx[..., :1].expand_as(idx), idx)
    return idx


class SetAbstraction(nn.Module):
    """One set-abstraction level: sample, group, shared MLP, max-pool.

    Args:
        in_channels: point feature channels (0 for none).
        channels: shared-MLP output channels per layer.
        n_centroids: centroids to sample.
        k: group size.
        radius: ball radius or None (kNN).
        sampling: "fps" or "random".
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], n_centroids: int, k: int,
                 radius: float | None, sampling: str) -> None:
        super().__init__()
        self.n_centroids, self.k, self.radius, self.sampling = n_centroids, k, radius, sampling
        layers: list[nn.Module] = []
        c = in_channels + 3
        for out in channels:
            layers += [nn.Linear(c, out), nn.LayerNorm(out), nn.ReLU()]
            c = out
        self.mlp = nn.Sequential(*layers)

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: xyz (B, P, 3), feats (B, P, C_in) or None. Returns (B, S, 3), (B, S, C_out)."""
        if self.sampling == "fps":
            centre_idx = farthest_point_sample(xyz, self.n_centroids)
        else:
            centre_idx = random_sample(xyz, self.n_centroids, generator)
        centres = gather_points(xyz, centre_idx)  # (B, S, 3)
        group_idx = knn_group(centres, xyz, self.k, self.radius)  # (B, S, k)
        rel = gather_points(xyz, group_idx) - centres.unsqueeze(2)  # (B, S, k, 3)
        if self.radius is not None:
            rel = rel / self.radius
        grouped = rel if feats is None else torch.cat([rel, gather_points(feats, group_idx)], dim=-1)
        # max_k ReLU(z_k) == ReLU(max_k z_k) exactly, so the last ReLU runs on the pooled
        # (B, S, C) features instead of the (B, S, k, C) group, and `max` (whose backward
        # routes each gradient to its argmax) replaces `amax` (whose backward builds
        # equality masks over the whole group): same values and gradients, ~25 % less
        # encoder time per training step (the encoder dominates it).
        return centres, self.mlp[-1](self.mlp[:-1](grouped).max(dim=2).values)


class PointNetEncoder(nn.Module):
    """Object point cloud (+ normals) -> context tokens (B, T, C).

    Tokens are the last level's pooled features plus a learned embedding of their
    centroid positions.

    Args:
        config: `EncoderConfig`.
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        levels = []
        c_in = 3 if config.use_normals else 0
        radii = config.radii or (None,) * len(config.centroids)
        for s, k, mlp, r in zip(config.centroids, config.neighbours, config.mlps, radii):
            levels.append(SetAbstraction(c_in, tuple(mlp), s, k, r, config.sampling))
            c_in = mlp[-1]
        self.levels = nn.ModuleList(levels)
        self.pos_embed = nn.Sequential(nn.Linear(3, c_in), nn.SiLU(), nn.Linear(c_in, c_in))
        self.out_norm = nn.LayerNorm(c_in)

    @property
    def n_tokens(self) -> int:
        return self.config.n_tokens

    @property
    def d_ctx(self) -> int:
        return self.config.d_ctx

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None = None,
                generator: torch.Generator | None = None) -> torch.Tensor:
        """Encode a batch of clouds.

        Args:
            points: (B, P, 3), object frame (metres).
            normals: (B, P, 3); required when `config.use_normals`, ignored otherwise.
            generator: randomness for `sampling="random"`.

        Returns:
            (B, T, C) context tokens.

        Raises:
            ValueError: wrong shapes, missing normals, fewer points than the first level needs.
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, P, 3), got {tuple(points.shape)}")
        need = max(self.config.centroids[0], self.config.neighbours[0])
        if points.shape[1] < need:
            raise ValueError(f"the encoder needs at least {need} points per cloud, got {points.shape[1]}")
        feats = None
        if self.config.use_normals:
            if normals is None:
                raise ValueError("this encoder uses normals (use_normals=True) but normals=None")
            if normals.shape != points.shape:
                raise ValueError(f"normals must be shaped like points {tuple(points.shape)}, got {tuple(normals.shape)}")
            feats = normals
        xyz = points * self.config.xyz_scale
        for level in self.levels:
            xyz, feats = level(xyz, feats, generator)
        return self.out_norm(feats + self.pos_embed(xyz))
