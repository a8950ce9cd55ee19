from __future__ import annotations

import pytest
import torch

from soac.calib.visibility import VisibilityGrid


def test_mark_query_reset() -> None:
    g = VisibilityGrid(10, torch.device("cpu"))
    pts = torch.tensor([[0.05, 0.05, 0.05], [0.95, 0.95, 0.95]])
    g.mark(pts, torch.tensor([1.0, 0.01]))
    assert g.query(torch.tensor([[0.01, 0.09, 0.02]])).item()
    assert not g.query(torch.tensor([[0.95, 0.95, 0.95]])).item()
    assert g.filled == pytest.approx(1 / 1000)
    g.reset()
    assert g.filled == 0.0


def test_weight_fraction_filters_rays_landing_outside() -> None:
    g = VisibilityGrid(4, torch.device("cpu"))
    g.mark(torch.tensor([[-0.9, -0.9, -0.9]]), torch.tensor([1.0]))
    points = torch.tensor(
        [[[-0.9, -0.9, -0.9], [0.9, 0.9, 0.9]], [[-0.9, -0.9, -0.9], [0.9, 0.9, 0.9]]]
    )
    weights = torch.tensor([[0.9, 0.1], [0.1, 0.9]])
    frac = g.weight_fraction(points, weights)
    assert torch.allclose(frac, torch.tensor([0.9, 0.1]))


def test_state_round_trip() -> None:
    g = VisibilityGrid(4, torch.device("cpu"))
    g.mark(torch.rand(20, 3) * 2 - 1, torch.ones(20))
    h = VisibilityGrid(4, torch.device("cpu"))
    h.load(g.state())
    assert torch.equal(g.grid, h.grid)
