from __future__ import annotations

import math

import pytest
import roma
import torch

from soac.geometry.camera import Pinhole
from soac.geometry.se3 import (
    invert,
    make_transform,
    quat_to_rotmat,
    rotmat_to_quat,
    transform_points,
)


def test_quaternion_is_w_first() -> None:
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    R = quat_to_rotmat(torch.tensor([c, 0.0, 0.0, s], dtype=torch.float64))
    x = R @ torch.tensor([1.0, 0, 0], dtype=torch.float64)
    assert torch.allclose(x, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), atol=1e-12)


def test_quaternion_round_trip_with_positive_w() -> None:
    q = roma.quat_xyzw_to_wxyz(roma.random_unitquat(100, dtype=torch.float64))
    q2 = rotmat_to_quat(quat_to_rotmat(q))
    assert (q2[:, 0] >= 0).all()
    assert torch.allclose(q2, torch.where(q[:, :1] < 0, -q, q), atol=1e-9)


def test_invert_and_transform_points() -> None:
    R = roma.random_rotmat(5, dtype=torch.float64)
    t = torch.randn(5, 3, dtype=torch.float64)
    T = make_transform(R, t)
    eye = T @ invert(T)
    assert torch.allclose(eye, torch.eye(4, dtype=torch.float64).expand(5, 4, 4), atol=1e-12)
    p = torch.randn(5, 3, dtype=torch.float64)
    assert torch.allclose(transform_points(invert(T), transform_points(T, p)), p, atol=1e-12)


def test_make_transform_checks_shapes() -> None:
    with pytest.raises(ValueError, match="make_transform"):
        make_transform(torch.eye(3), torch.zeros(2))


def test_pinhole_projection_round_trip() -> None:
    cam = Pinhole(100.0, 90.0, 31.5, 23.5, 64, 48)
    uv = cam.pixel_grid(torch.float64).reshape(-1, 2)
    p = cam.directions(uv) * 7.0
    uv2, vis = cam.project(p)
    assert vis.all()
    assert torch.allclose(uv2, uv, atol=1e-9)
    _, vis_behind = cam.project(-p)
    assert not vis_behind.any()
    fine = cam.scaled(2)
    # The centre of the top-left fine pixel sits a quarter pixel inside the coarse one.
    d = fine.directions(torch.tensor([[0.0, 0.0]], dtype=torch.float64))
    uv_coarse, _ = cam.project(d, min_depth=0.0)
    assert torch.allclose(uv_coarse, torch.tensor([[-0.25, -0.25]], dtype=torch.float64))
