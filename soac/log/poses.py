"""The spec's poses and camera models as geometry: ``SensorPose`` ↔ ``(4, 4)`` transforms and a
``CameraSensor`` as a :class:`~soac.geometry.camera.Pinhole`.

The format sits on the geometry, not the other way round, so these conversions live here.
"""

from __future__ import annotations

import numpy as np
import torch

from soac.geometry.camera import Pinhole
from soac.geometry.se3 import make_transform, quat_to_rotmat, rotmat_to_quat
from soac.log.schema import CameraSensor, SensorPose


def pose_to_matrix(pose: SensorPose, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``T_ref_s`` of a spec pose as a ``(4, 4)`` tensor."""
    R = quat_to_rotmat(torch.tensor(pose.rotation, dtype=dtype))
    t = torch.tensor(pose.translation, dtype=dtype)
    return make_transform(R, t)


def matrix_to_pose(T: torch.Tensor | np.ndarray, time_offset_s: float) -> SensorPose:
    """A spec pose from a ``(4, 4)`` transform and a time offset."""
    T = torch.as_tensor(T, dtype=torch.float64)
    q = rotmat_to_quat(T[:3, :3])
    return SensorPose(
        translation=[float(v) for v in T[:3, 3]],
        rotation=[float(v) for v in q],
        time_offset_s=float(time_offset_s),
    )


def pinhole(sensor: CameraSensor) -> Pinhole:
    """The pinhole model of a spec camera, its OpenCV distortion included."""
    k = sensor.intrinsics
    dist = tuple(sensor.distortion.coeffs) if sensor.distortion is not None else None
    return Pinhole(k.fx, k.fy, k.cx, k.cy, sensor.width, sensor.height, dist)
