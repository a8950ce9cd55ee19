"""The paper's perturbation protocol (Sec. 4.2): priors = ground truth plus a fixed error.

Each non-reference sensor gets ``rotation_deg`` about each of its own axes, ``translation_m``
along each axis of the reference frame and ``time_ms`` on its offset, each with a random
sign drawn from the seed. The reference sensor stays exact.
"""

from __future__ import annotations

import numpy as np
import torch

from soac.geometry.se3 import euler_xyz_to_rotmat
from soac.log.poses import matrix_to_pose, pose_to_matrix
from soac.log.schema import Manifest, SensorPose


class PerturbError(ValueError):
    pass


def perturb_pose(
    gt: SensorPose, signs: np.ndarray, rotation_deg: float, translation_m: float, time_ms: float
) -> SensorPose:
    """``signs`` is 7 values of ±1: rotation x, y, z, translation x, y, z, time."""
    T = pose_to_matrix(gt)
    R_err = euler_xyz_to_rotmat(torch.tensor(signs[:3] * rotation_deg, dtype=torch.float64))
    T_new = T.clone()
    T_new[:3, :3] = T[:3, :3] @ R_err
    T_new[:3, 3] = T[:3, 3] + torch.tensor(signs[3:6] * translation_m, dtype=torch.float64)
    return matrix_to_pose(T_new, gt.time_offset_s + float(signs[6]) * time_ms * 1e-3)


def perturb_manifest(
    manifest: Manifest, rotation_deg: float, translation_m: float, time_ms: float, seed: int
) -> Manifest:
    """A copy of ``manifest`` whose priors follow the protocol; needs ``ground_truth``."""
    gt = manifest.ground_truth or {}
    rng = np.random.default_rng(seed)
    sensors = []
    for s in manifest.sensors:
        if s.id == manifest.reference_sensor:
            sensors.append(s.model_copy(update={"prior": SensorPose.identity()}))
            continue
        if s.id not in gt:
            raise PerturbError(f"ground_truth.{s.id}: missing; the protocol perturbs ground truth")
        signs = rng.choice([-1.0, 1.0], size=7)
        prior = perturb_pose(gt[s.id], signs, rotation_deg, translation_m, time_ms)
        sensors.append(s.model_copy(update={"prior": prior}))
    return manifest.model_copy(update={"sensors": sensors})
