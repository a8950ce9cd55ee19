"""Spatial encodings (field components): a multi-resolution tri-plane and a hash grid.

The tri-plane (K-Planes style: three axis-aligned feature planes per level, combined by
product) is the default: on a CPU it is bilinear lookups in three small images, which
``grid_sample`` does fast, forward and backward, including the gradient with respect to the
sample coordinates. The hash grid (Instant-NGP) is a straightforward pure-PyTorch version of
the nerfstudio kind, kept as an option and as the throughput baseline.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

_PAIRS = ((0, 1), (0, 2), (1, 2))


def coarse_to_fine_weights(levels: int, alpha: float) -> torch.Tensor:
    """``(levels,)`` weights of an encoding's levels, coarsest first, as in BARF (Lin et
    al., 2021): level ``k`` fades in with a cosine as ``alpha`` goes from ``k`` to
    ``k + 1``; the coarsest level is always fully on (``alpha`` below 1 counts as 1).

    A field that has only its coarse levels is smooth, so a pose registered against it
    sees a loss without the barriers its fine detail puts between a badly wrong prior and
    the truth; the finer levels then sharpen the minimum it has reached."""
    a = min(max(alpha, 1.0), float(levels))
    out = [1.0] + [
        (1.0 - math.cos(math.pi * min(max(a - k, 0.0), 1.0))) / 2.0 for k in range(1, levels)
    ]
    return torch.tensor(out)


def _cpu_chunks(x: torch.Tensor) -> int:
    """Into how many batch entries ``grid_sample`` should split ``x``'s points: on a CPU its
    kernels, forward and backward, run one thread per batch entry, so a single plane lookup
    uses one core however many torch has (2 cores, 256 x 512 x 8 plane, 67k points: 77 ms
    forward and backward as one entry, 42 ms as two). A GPU parallelises within an entry."""
    if x.device.type != "cpu":
        return 1
    return max(1, min(torch.get_num_threads(), x.shape[0] // 1024))


class _LevelWeighted(nn.Module):
    """An encoding whose levels are scaled by ``level_weights`` (all 1 unless a
    coarse-to-fine schedule sets them)."""

    level_weights: torch.Tensor
    levels: int
    combine: str = "product"

    def _init_level_weights(self, levels: int) -> None:
        self.levels = levels
        self.all_levels_on = True
        """Every weight is 1: the encodings then skip the product (and its backward)."""
        # Not persistent: the schedule sets it from the step, also after a resume.
        self.register_buffer("level_weights", torch.ones(levels), persistent=False)

    def set_coarse_to_fine(self, alpha: float) -> None:
        """Turn levels on up to ``alpha`` (see :func:`coarse_to_fine_weights`)."""
        w = coarse_to_fine_weights(self.levels, alpha)
        self.level_weights.copy_(w.to(self.level_weights.device))
        self.all_levels_on = bool((w == 1).all())


def plane_features(
    planes: list[torch.Tensor], grids: list[torch.Tensor], encoding: _LevelWeighted
) -> torch.Tensor:
    """``(B, levels * F, M, 1)`` tri-plane features: the points of ``grids`` (one ``(B, M, 1,
    2)`` per axis pair of :data:`_PAIRS`) looked up bilinearly in ``planes`` (``(B, F, H,
    W)``, three per level, the pairs' order), combined per level as ``encoding.combine``
    says and weighted by its level weights."""
    outs = []
    for level in range(encoding.levels):
        feat = None
        for k, grid in enumerate(grids):
            f = F.grid_sample(
                planes[level * 3 + k],
                grid,
                mode="bilinear",
                padding_mode="border",
                align_corners=True,
            )  # (B, F, M, 1)
            if feat is None:
                feat = f
            else:
                feat = feat * f if encoding.combine == "product" else feat + f
        assert feat is not None
        if not encoding.all_levels_on:
            feat = feat * encoding.level_weights[level].to(feat.dtype)
        outs.append(feat)
    return torch.cat(outs, dim=1)


class TriPlaneEncoding(_LevelWeighted):
    """``(N, 3)`` points in ``[-1, 1]^3`` to ``(N, levels * features)`` features.

    Args:
        resolutions: cells along the longest axis of each level.
        features: channels per plane.
        aspect: relative extent of the three axes (scales each plane's resolution so cells
            are roughly square in the world).
    """

    def __init__(
        self,
        resolutions: tuple[int, ...],
        features: int,
        aspect: tuple[float, float, float] = (1.0, 1.0, 1.0),
        combine: str = "product",
    ) -> None:
        super().__init__()
        if combine not in ("product", "sum"):
            raise ValueError(f"combine must be 'product' or 'sum', got {combine!r}")
        self.combine = combine
        top = max(aspect)
        self.resolutions = resolutions
        self.features = features
        self.planes = nn.ParameterList()
        self._init_level_weights(len(resolutions))
        for r in resolutions:
            sizes = [max(8, round(r * a / top)) for a in aspect]
            for a, b in _PAIRS:
                # (1, F, H=axis b, W=axis a): grid_sample's x indexes W and y indexes H.
                # Product planes start near 1 so that products neither vanish nor explode.
                init = (
                    torch.empty(1, features, sizes[b], sizes[a]).uniform_(0.1, 0.5)
                    if combine == "product"
                    else torch.empty(1, features, sizes[b], sizes[a]).normal_(0.0, 0.1)
                )
                self.planes.append(nn.Parameter(init))

    @property
    def out_dim(self) -> int:
        return len(self.resolutions) * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != 3:
            raise ValueError(f"TriPlaneEncoding: expected (N, 3) points, got {tuple(x.shape)}")
        n = x.shape[0]
        chunks = _cpu_chunks(x)
        if n % chunks:
            # Equal chunks; the padding's features are cut off below.
            x = torch.cat([x, x.new_zeros(chunks - n % chunks, 3)])
        m = x.shape[0]
        # Every level looks the same points up in the same three planes' axes.
        grids = [
            torch.stack([x[:, a], x[:, b]], dim=-1).view(chunks, m // chunks, 1, 2)
            for a, b in _PAIRS
        ]
        planes = [p if chunks == 1 else p.expand(chunks, -1, -1, -1) for p in self.planes]
        feats = plane_features(planes, grids, self)
        out = feats.view(chunks, self.out_dim, m // chunks)
        return out.permute(0, 2, 1).reshape(m, self.out_dim)[:n]


class HashGridEncoding(_LevelWeighted):
    """Multi-resolution hash encoding (Instant-NGP) in pure PyTorch, trilinear.

    Args:
        levels: number of resolutions, geometrically spaced from ``min_res`` to ``max_res``.
        log2_table: log2 of the entries per level's table.
        features: channels per entry.
    """

    _PRIMES = (1, 2654435761, 805459861)

    def __init__(
        self,
        levels: int = 16,
        log2_table: int = 19,
        features: int = 2,
        min_res: int = 16,
        max_res: int = 2048,
    ) -> None:
        super().__init__()
        self.features = features
        self.table_size = 1 << log2_table
        self._init_level_weights(levels)
        growth = (max_res / min_res) ** (1.0 / max(levels - 1, 1))
        self.register_buffer(
            "res", torch.tensor([int(min_res * growth**i) for i in range(levels)]), persistent=False
        )
        self.tables = nn.Parameter(
            torch.empty(levels, self.table_size, features).uniform_(-1e-4, 1e-4)
        )
        corners = torch.tensor([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
        self.register_buffer("corners", corners, persistent=False)

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != 3:
            raise ValueError(f"HashGridEncoding: expected (N, 3) points, got {tuple(x.shape)}")
        u = (x + 1.0) / 2.0
        scaled = u[None] * self.res[:, None, None].to(x.dtype)  # (L, N, 3)
        base = torch.floor(scaled)
        frac = scaled - base
        idx = base.long()[:, :, None, :] + self.corners[None, None]  # (L, N, 8, 3)
        h = (
            idx[..., 0] * self._PRIMES[0]
            ^ idx[..., 1] * self._PRIMES[1]
            ^ idx[..., 2] * self._PRIMES[2]
        )
        h = h % self.table_size
        level = torch.arange(self.levels, device=x.device)[:, None, None]
        feats = self.tables[level, h]  # (L, N, 8, F)
        c = self.corners[None, None].to(x.dtype)
        w = (c * frac[:, :, None, :] + (1 - c) * (1 - frac[:, :, None, :])).prod(-1)
        out = (feats * w[..., None]).sum(2)  # (L, N, F)
        if not self.all_levels_on:
            out = out * self.level_weights.to(out.dtype)[:, None, None]
        return out.permute(1, 0, 2).reshape(x.shape[0], -1)
