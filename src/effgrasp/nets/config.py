"""Network sizes: the point-cloud encoder and the U-Net, with `small` and `paper` presets.

The `paper` preset follows DGA / SceneDiffuser's grasp U-Net (d_model 512, 4 blocks, 8
heads of 64, time-embedding multiplier 2, feed-forward multiplier 2, 8 object tokens of
512). The `small` preset trains in minutes on two CPU cores (d_model 128, 2 blocks, 4
heads of 32, 8 object tokens of 128 from a 512-point cloud).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

__all__ = ["PRESETS", "EncoderConfig", "NetConfig", "UNetConfig", "net_config"]

SAMPLING = ("fps", "random")


@dataclass(frozen=True)
class EncoderConfig:
    """PointNet++-style set-abstraction encoder.

    Level i samples `centroids[i]` points from the previous level (farthest point or
    random sampling), groups `neighbours[i]` points around each (kNN, or ball query when
    `radii` is given) and runs the shared MLP `mlps[i]` on [relative xyz, features],
    max-pooled over the group. The last level's centroids are the context tokens.

    Attributes:
        centroids: centroids per level; the last one is the number of tokens T.
        neighbours: group size per level.
        mlps: channels of each level's shared MLP; the last level's last entry is C.
        radii: ball-query radius per level (in scaled units, see `xyz_scale`); None
            groups by k nearest neighbours.
        use_normals: feed the (B, P, 3) normals as first-level point features.
        sampling: "fps" (farthest point sampling, deterministic) or "random".
        xyz_scale: points are multiplied by this before the encoder (metres -> about 1
            for a 10 cm object).
        n_points: nominal input cloud size (documentation and benchmarks; any
            P >= centroids[0] works).
    """

    centroids: tuple[int, ...] = (512, 128, 8)
    neighbours: tuple[int, ...] = (32, 32, 32)
    mlps: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256), (256, 512))
    radii: tuple[float, ...] | None = None
    use_normals: bool = True
    sampling: str = "fps"
    xyz_scale: float = 10.0
    n_points: int = 2048

    def __post_init__(self) -> None:
        n = len(self.centroids)
        if n < 1 or len(self.neighbours) != n or len(self.mlps) != n:
            raise ValueError(
                f"centroids, neighbours and mlps need one entry per level, got "
                f"{len(self.centroids)}, {len(self.neighbours)}, {len(self.mlps)}"
            )
        if self.radii is not None and len(self.radii) != n:
            raise ValueError(f"radii needs {n} entries (one per level), got {len(self.radii)}")
        if any(len(m) < 1 for m in self.mlps):
            raise ValueError(f"every level needs at least one MLP layer, got {self.mlps}")
        if self.sampling not in SAMPLING:
            raise ValueError(f"sampling must be one of {SAMPLING}, got {self.sampling!r}")
        if any(b > a for a, b in zip(self.centroids, self.centroids[1:])):
            raise ValueError(f"centroids must not grow from level to level, got {self.centroids}")

    @property
    def n_tokens(self) -> int:
        """Number of context tokens T."""
        return self.centroids[-1]

    @property
    def d_ctx(self) -> int:
        """Channels C of each context token."""
        return self.mlps[-1][-1]


@dataclass(frozen=True)
class UNetConfig:
    """SceneDiffuser / DGA-style U-Net over a state of `d_x` numbers.

    Attributes:
        d_x: state size D (33 for the paper's ShadowHand state, 27 for DGA's
            object-rotation variant).
        d_model: channels of the residual stream.
        n_blocks: (residual block, transformer block) pairs.
        n_heads, d_head: attention heads and channels per head.
        time_embed_mult: the time-embedding MLP has d_model * time_embed_mult channels.
        ff_mult: feed-forward (GEGLU) expansion of the transformer blocks.
        dropout: dropout of the residual blocks (DGA: 0).
        attn_dropout: dropout inside the transformer blocks (DGA: 0.1).
        d_ctx: channels of the context tokens (must match the encoder).
        n_state_tokens: the state is projected to this many tokens of d_model (DGA: 1).
        time_scale: the float time t is multiplied by this before the sinusoidal
            embedding (flow: t in [0, 1]; DDPM passes n / T for integer step n, so the
            embedding sees n * time_scale / T).
        n_groups: GroupNorm groups (SceneDiffuser: 32).
    """

    d_x: int = 33
    d_model: int = 512
    n_blocks: int = 4
    n_heads: int = 8
    d_head: int = 64
    time_embed_mult: int = 2
    ff_mult: int = 2
    dropout: float = 0.0
    attn_dropout: float = 0.1
    d_ctx: int = 512
    n_state_tokens: int = 1
    time_scale: float = 1000.0
    n_groups: int = 32

    def __post_init__(self) -> None:
        for name in ("d_x", "d_model", "n_blocks", "n_heads", "d_head", "d_ctx", "n_state_tokens"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.d_model % self.n_groups != 0:
            raise ValueError(f"d_model ({self.d_model}) must be divisible by n_groups ({self.n_groups})")


@dataclass(frozen=True)
class NetConfig:
    """Encoder + U-Net; `unet.d_ctx` must equal `encoder.d_ctx`."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)

    def __post_init__(self) -> None:
        if self.unet.d_ctx != self.encoder.d_ctx:
            raise ValueError(
                f"U-Net context channels ({self.unet.d_ctx}) must equal the encoder's "
                f"token channels ({self.encoder.d_ctx})"
            )


PRESETS: dict[str, NetConfig] = {
    "small": NetConfig(
        encoder=EncoderConfig(
            centroids=(128, 32, 8), neighbours=(16, 16, 16),
            mlps=((32, 64), (64, 128), (128, 128)), n_points=512,
        ),
        unet=UNetConfig(d_model=128, n_blocks=2, n_heads=4, d_head=32, d_ctx=128),
    ),
    "paper": NetConfig(),
}


def net_config(preset: str = "small", d_x: int = 33, **unet_overrides: Any) -> NetConfig:
    """A preset with the state size (and any other U-Net field) replaced.

    Args:
        preset: "small" or "paper".
        d_x: state size D.
        **unet_overrides: other `UNetConfig` fields.

    Raises:
        ValueError: unknown preset.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown network preset {preset!r}; expected one of {sorted(PRESETS)}")
    base = PRESETS[preset]
    return replace(base, unet=replace(base.unet, d_x=d_x, **unet_overrides))
