"""Fields: small MLPs over a spatial encoding, giving density and colour at points."""

from __future__ import annotations

import torch
from torch import nn

from soac.nerf.encoding import HashGridEncoding, TriPlaneEncoding


def make_encoding(
    kind: str, resolutions: tuple[int, ...], features: int, aspect: tuple[float, float, float]
) -> nn.Module:
    if kind in ("triplane", "triplane-sum"):
        combine = "sum" if kind == "triplane-sum" else "product"
        return TriPlaneEncoding(resolutions, features, aspect, combine)
    if kind == "hashgrid":
        return HashGridEncoding(
            levels=max(len(resolutions) * 4, 8),
            features=2,
            min_res=16,
            max_res=max(resolutions) * 2,
        )
    raise ValueError(f"encoding must be 'triplane' or 'hashgrid', got {kind!r}")


def density_activation(h: torch.Tensor) -> torch.Tensor:
    """Density per metre from a raw network output: exponential, as in Instant-NGP and
    nerfacto. A surface needs densities in the hundreds per metre; under a softplus the
    network would have to output hundreds too, which a small MLP over small features
    reaches only after thousands of steps, and until then every ray renders the grey
    average of a fog. The clamp keeps a large output from overflowing."""
    return torch.exp((h - 1.0).clamp(max=12.0))


class RadianceField(nn.Module):
    """Density and view-independent colour at ``(N, 3)`` contracted points.

    Street scenes are close to Lambertian and calibration needs geometry more than view
    effects, so colour depends on position only; this halves the colour network's work.
    """

    def __init__(self, encoding: nn.Module, hidden: int = 64, geo_features: int = 15) -> None:
        super().__init__()
        self.encoding = encoding
        enc_dim = int(encoding.out_dim)
        self.density_net = nn.Sequential(
            nn.Linear(enc_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1 + geo_features)
        )
        self.color_net = nn.Sequential(
            nn.Linear(geo_features, hidden), nn.ReLU(), nn.Linear(hidden, 3)
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N,)`` density per metre and ``(N, 3)`` colour in [0, 1]."""
        h = self.density_net(self.encoding(x))
        sigma = density_activation(h[:, 0])
        rgb = torch.sigmoid(self.color_net(h[:, 1:]))
        return sigma, rgb


class DensityField(nn.Module):
    """The proposal field: density only, on a coarse encoding."""

    def __init__(self, encoding: nn.Module, hidden: int = 16) -> None:
        super().__init__()
        self.encoding = encoding
        self.net = nn.Sequential(
            nn.Linear(int(encoding.out_dim), hidden), nn.ReLU(), nn.Linear(hidden, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return density_activation(self.net(self.encoding(x))[:, 0])
