"""Pinhole camera model with OpenCV axes (x right, y down, z forward).

Pixel ``(0, 0)`` is the centre of the top-left pixel, as the spec says.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from soac.log.schema import CameraSensor


@dataclass(frozen=True)
class Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_sensor(cls, sensor: CameraSensor) -> Pinhole:
        k = sensor.intrinsics
        return cls(k.fx, k.fy, k.cx, k.cy, sensor.width, sensor.height)

    def scaled(self, factor: float) -> Pinhole:
        """The same camera sampled ``factor`` times more densely in each direction."""
        return Pinhole(
            self.fx * factor,
            self.fy * factor,
            (self.cx + 0.5) * factor - 0.5,
            (self.cy + 0.5) * factor - 0.5,
            round(self.width * factor),
            round(self.height * factor),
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
        u = self.fx * p_cam[..., 0] / zc + self.cx
        v = self.fy * p_cam[..., 1] / zc + self.cy
        inside = (
            (z > min_depth)
            & (u >= -0.5)
            & (u < self.width - 0.5)
            & (v >= -0.5)
            & (v < self.height - 0.5)
        )
        return torch.stack([u, v], dim=-1), inside
