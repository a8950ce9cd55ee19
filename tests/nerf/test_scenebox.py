from __future__ import annotations

import math

import pytest
import torch

from soac.geometry.se3 import rotvec_to_rotmat
from soac.nerf.scenebox import SceneBox, margins_for, up_axis

# OpenCV camera axes (x right, y down, z forward) in an east-north-up world, looking north.
CAM_IN_ENU = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _turning(base: torch.Tensor, about: torch.Tensor, n: int = 20) -> torch.Tensor:
    """``n`` orientations of ``base`` turned up to 90° about ``about`` (world), jittered."""
    out = []
    for k in range(n):
        turn = rotvec_to_rotmat(about * (k / n) * math.pi / 2 + 0.02 * torch.randn(3))
        out.append(turn @ base)
    return torch.stack(out)


def test_the_up_axis_of_a_camera_in_an_enu_world_is_z() -> None:
    torch.manual_seed(0)
    assert up_axis(_turning(CAM_IN_ENU, torch.tensor([0.0, 0.0, 1.0])), True) == 2


def test_the_up_axis_of_a_world_that_is_the_first_camera_frame_is_y() -> None:
    # World = the first camera's frame (y down): the camera turns about -y as the car turns.
    torch.manual_seed(1)
    assert up_axis(_turning(torch.eye(3), torch.tensor([0.0, -1.0, 0.0])), True) == 1


def test_a_lidar_reference_is_up_along_its_z() -> None:
    torch.manual_seed(2)
    lidar_in_enu = torch.eye(3)  # x forward, y left, z up
    assert up_axis(_turning(lidar_in_enu, torch.tensor([0.0, 0.0, 1.0])), False) == 2
    # The same orientations read as a camera's would put its up (-y) horizontal.
    assert up_axis(_turning(lidar_in_enu, torch.tensor([0.0, 0.0, 1.0])), True) != 2


def test_the_vertical_margin_goes_on_the_up_axis() -> None:
    assert margins_for(2, (15.0, 14.0), 8.0) == (15.0, 14.0, 8.0)
    assert margins_for(1, (15.0, 14.0), 8.0) == (15.0, 8.0, 14.0)
    assert margins_for(0, (15.0, 14.0), 8.0) == (8.0, 15.0, 14.0)
    with pytest.raises(ValueError, match="up must be"):
        margins_for(3, (1.0, 1.0), 1.0)
    with pytest.raises(ValueError, match=r"\(N, 3, 3\)"):
        up_axis(torch.eye(3), True)


def test_a_y_down_drive_gets_its_height_margin_on_y() -> None:
    # A 20 m drive along z in a y-down world: 8 m of margin up and down, 15 m along and across.
    positions = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 20.0]])
    up = up_axis(_turning(torch.eye(3), torch.tensor([0.0, -1.0, 0.0]), 4), True)
    box = SceneBox.around(positions, margins_for(up, (15.0, 15.0), 8.0))
    assert box.center == (0.0, 0.0, 10.0)
    assert box.half_extent == (15.0, 8.0, 25.0)
