"""Pinhole camera model with OpenCV axes (x right, y down, z forward).

Pixel ``(0, 0)`` is the centre of the top-left pixel, as the spec says.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def distort_normalized(
    x: torch.Tensor, y: torch.Tensor, k: tuple[float, ...] | list[float]
) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV's ``[k1, k2, p1, p2, k3]`` model on normalised coordinates ``x/z, y/z``."""
    k1, k2, p1, p2, k3 = k
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def undistort_normalized(
    xd: torch.Tensor, yd: torch.Tensor, k: tuple[float, ...] | list[float], iters: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """Invert :func:`distort_normalized` by fixed-point iteration."""
    k1, k2, p1, p2, k3 = k
    x, y = xd.clone(), yd.clone()
    for _ in range(iters):
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


@dataclass(frozen=True)
class Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] | None = None
    """OpenCV ``[k1, k2, p1, p2, k3]`` of the images, or ``None`` when undistorted;
    :meth:`project` applies it, :meth:`directions` does not (the data loader undoes it)."""

    def scaled(self, factor: float) -> Pinhole:
        """The same camera sampled ``factor`` times more densely in each direction."""
        return Pinhole(
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            round(self.width * factor),
            round(self.height * factor),
            self.distortion,
        )

    def pixel_grid(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(H, W, 2)`` pixel centres ``(u, v)``."""
        v, u = torch.meshgrid(
            torch.arange(self.height, dtype=dtype),
            torch.arange(self.width, dtype=dtype),
            indexing="ij",
        )
        return torch.stack([u, v], dim=-1)

    def directions(self, uv: torch.Tensor) -> torch.Tensor:
        """``(..., 2)`` pixels to ``(..., 3)`` camera-frame ray directions with z = 1."""
        x = (uv[..., 0] - self.cx) / self.fx
        y = (uv[..., 1] - self.cy) / self.fy
        return torch.stack([x, y, torch.ones_like(x)], dim=-1)

    def project(
        self, p_cam: torch.Tensor, min_depth: float = 1e-3
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., 3)`` camera-frame points to ``(..., 2)`` pixels and a ``(...)`` visibility mask.

        Visible means in front of the camera and inside the image.
        """
        z = p_cam[..., 2]
        zc = z.clamp_min(min_depth)
        x, y = p_cam[..., 0] / zc, p_cam[..., 1] / zc
        if self.distortion is not None:
            x, y = distort_normalized(x, y, self.distortion)
        u = self.fx * x + self.cx
        v = self.fy * y + self.cy
        inside = (
            (z > min_depth)
            & (u >= -0.5)
            & (u < self.width - 0.5)
            & (v >= -0.5)
            & (v < self.height - 0.5)
        )
        return torch.stack([u, v], dim=-1), inside
