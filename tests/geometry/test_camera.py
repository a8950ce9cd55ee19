"""The OpenCV distortion model: forward in projection, inverted for ray directions."""

from __future__ import annotations

import pytest
import torch

from soac.geometry.camera import Pinhole, distort_normalized, undistort_normalized

K = (0.08, -0.02, 0.003, -0.002, 0.001)


def test_undistort_inverts_distort() -> None:
    x = torch.linspace(-0.6, 0.6, 25, dtype=torch.float64)
    y = torch.linspace(0.4, -0.4, 25, dtype=torch.float64)
    xd, yd = distort_normalized(x, y, K)
    assert not torch.allclose(xd, x)
    xu, yu = undistort_normalized(xd, yd, K)
    assert torch.allclose(xu, x, atol=1e-9) and torch.allclose(yu, y, atol=1e-9)


def test_projection_applies_the_lens_and_directions_do_not() -> None:
    cam = Pinhole(100.0, 90.0, 63.5, 47.5, 128, 96, K)
    p = torch.tensor([[0.9, -0.5, 3.0]], dtype=torch.float64)
    uv, vis = cam.project(p)
    x, y = 0.3, -0.5 / 3.0
    r2 = x * x + y * y
    radial = 1 + K[0] * r2 + K[1] * r2**2 + K[4] * r2**3
    xd = x * radial + 2 * K[2] * x * y + K[3] * (r2 + 2 * x * x)
    yd = y * radial + K[2] * (r2 + 2 * y * y) + 2 * K[3] * x * y
    assert bool(vis[0])
    assert uv[0].tolist() == pytest.approx([100 * xd + 63.5, 90 * yd + 47.5], abs=1e-9)
    plain = Pinhole(100.0, 90.0, 63.5, 47.5, 128, 96)
    assert plain.project(p)[0][0].tolist() == pytest.approx([93.5, 32.5], abs=1e-9)
    assert cam.scaled(2.0).distortion == K
