"""Mapping world points into the fields' unit space, with a scene contraction.

The inner box (the trajectory's surroundings) maps to ``[-1, 1]^3`` per axis, so a long
street uses its grid cells evenly; everything beyond is contracted (mip-NeRF 360, L∞ form)
into ``[-2, 2]^3`` and the result is halved, so fields see ``[-1, 1]^3`` throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class SceneBox:
    center: tuple[float, float, float]
    half_extent: tuple[float, float, float]

    @classmethod
    def around(cls, positions: torch.Tensor, margin_m: tuple[float, float, float]) -> SceneBox:
        """The box around ``(N, 3)`` positions grown by ``margin_m`` (per world axis) on
        each side."""
        lo = positions.min(0).values.double()
        hi = positions.max(0).values.double()
        center = (lo + hi) / 2
        half = (hi - lo) / 2 + torch.tensor(margin_m, dtype=torch.float64)
        return cls(tuple(center.tolist()), tuple(half.tolist()))  # type: ignore[arg-type]

    def normalize(self, p: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world points to box units (the inner box is ``[-1, 1]^3``)."""
        c = torch.tensor(self.center, dtype=p.dtype, device=p.device)
        h = torch.tensor(self.half_extent, dtype=p.dtype, device=p.device)
        return (p - c) / h

    def contract(self, p: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` world points to the fields' ``[-1, 1]^3``; differentiable everywhere."""
        x = self.normalize(p)
        n = x.abs().amax(-1, keepdim=True).clamp_min(1e-6)
        outside = (2.0 - 1.0 / n) * (x / n)
        return torch.where(n <= 1.0, x, outside) / 2.0


def up_axis(rotations: torch.Tensor, reference_is_camera: bool) -> int:
    """The world axis (0, 1 or 2) nearest the reference sensor's mean up direction over
    ``(N, 3, 3)`` ``R_world_ref``: a camera's up is its -y (OpenCV axes), a LiDAR's its +z.

    A drive's world may be east-north-up (z up) or the first camera frame (y down, as the
    KITTI-360 poses are); the box's vertical margin belongs on the axis that is up."""
    if rotations.ndim != 3 or rotations.shape[1:] != (3, 3):
        raise ValueError(f"rotations must be (N, 3, 3), got {tuple(rotations.shape)}")
    up = -rotations[:, :, 1] if reference_is_camera else rotations[:, :, 2]
    return int(up.double().mean(0).abs().argmax())


def margins_for(
    up: int, horizontal_m: tuple[float, float], vertical_m: float
) -> tuple[float, float, float]:
    """Per-world-axis margins: ``vertical_m`` on axis ``up``, the horizontal ones on the
    other two in order."""
    if up not in (0, 1, 2):
        raise ValueError(f"up must be 0, 1 or 2, got {up}")
    a, b = horizontal_m
    if up == 0:
        return (vertical_m, a, b)
    if up == 1:
        return (a, vertical_m, b)
    return (a, b, vertical_m)
