"""The spec's poses and cameras as geometry objects."""

from __future__ import annotations

import pytest
import torch

from soac.log.poses import matrix_to_pose, pinhole, pose_to_matrix
from soac.log.schema import CameraSensor, SensorPose


def test_pose_matrix_round_trip() -> None:
    pose = SensorPose(
        translation=[0.1, -0.2, 0.3], rotation=[0.5, 0.5, -0.5, 0.5], time_offset_s=0.012
    )
    T = pose_to_matrix(pose)
    # The spec's example result gives this quaternion with this matrix.
    expected = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=torch.float64)
    assert torch.allclose(T[:3, :3], expected, atol=1e-12)
    back = matrix_to_pose(T, pose.time_offset_s)
    assert back.translation == pytest.approx(pose.translation)
    assert back.rotation == pytest.approx(pose.rotation)


def test_pinhole_of_a_spec_camera_keeps_intrinsics_and_distortion() -> None:
    sensor = CameraSensor.model_validate(
        {
            "id": "cam",
            "type": "camera",
            "model": "pinhole",
            "width": 64,
            "height": 48,
            "intrinsics": {"fx": 100.0, "fy": 90.0, "cx": 31.5, "cy": 23.5},
            "distortion": {"model": "opencv", "coeffs": [0.1, -0.01, 0.001, 0.002, 0.0]},
            "prior": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0], "time_offset_s": 0},
        }
    )
    cam = pinhole(sensor)
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (100, 90, 31.5, 23.5, 64, 48)
    assert cam.distortion == (0.1, -0.01, 0.001, 0.002, 0.0)
