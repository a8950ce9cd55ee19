"""Visibility grids (Sec. 3.5): which part of space each camera's NeRF has been trained on.

A boolean grid per NeRF, in contracted space, filled by the samples of its own camera's rays
that the camera actually sees (transmittance above a threshold): free space and the first
surfaces. Rays of other sensors are used against that NeRF only where they land in such
space. Grids are emptied and refilled every few epochs as the calibration moves.
"""

from __future__ import annotations

import torch

SEEN_TRANSMITTANCE = 0.1


class VisibilityGrid:
    def __init__(self, resolution: int, device: torch.device) -> None:
        self.resolution = resolution
        # One cell more than the grid: unseen samples are marked there, so that marking
        # indexes by a tensor of fixed shape, with no boolean selection that would read
        # the count back to the host.
        self._cells = torch.zeros(resolution**3 + 1, dtype=torch.bool, device=device)

    @property
    def grid(self) -> torch.Tensor:
        """``(resolution³,)`` bool: the cells seen."""
        return self._cells[:-1]

    def _index(self, x: torch.Tensor) -> torch.Tensor:
        r = self.resolution
        cell = ((x.detach() + 1.0) * 0.5 * r).long().clamp(0, r - 1)
        return (cell[..., 0] * r + cell[..., 1]) * r + cell[..., 2]

    def reset(self) -> None:
        self.grid.zero_()

    def mark(self, points: torch.Tensor, transmittance: torch.Tensor) -> None:
        """Mark the cells of ``(..., 3)`` contracted points seen with ``(...)`` transmittance."""
        seen = transmittance >= SEEN_TRANSMITTANCE
        self._cells[torch.where(seen, self._index(points), self.grid.numel())] = True

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """``(...)`` bool: each contracted point lies in seen space."""
        return self.grid[self._index(points)]

    def weight_fraction(self, points: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """``(R,)`` share of each ray's rendering weight ``(R, S)`` that lies in seen space."""
        vis = self.query(points).to(weights.dtype)
        w = weights.detach()
        return (w * vis).sum(-1) / w.sum(-1).clamp_min(1e-6)

    @property
    def filled(self) -> float:
        return float(self.grid.float().mean())

    def state(self) -> torch.Tensor:
        return self.grid.clone()

    def load(self, state: torch.Tensor) -> None:
        self.grid.copy_(state.to(self.grid.device))
