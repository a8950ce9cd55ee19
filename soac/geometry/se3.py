"""SE(3) and quaternion helpers on ``roma``.

Quaternions in this project are ``[w, x, y, z]`` (the spec's convention); ``roma`` works in
``[x, y, z, w]``, so every conversion goes through the two functions here. All functions
take batched tensors ``(..., k)`` and keep autograd intact.
"""

from __future__ import annotations

import roma
import torch


def wxyz_to_xyzw(q: torch.Tensor) -> torch.Tensor:
    return roma.quat_wxyz_to_xyzw(q)


def xyzw_to_wxyz(q: torch.Tensor) -> torch.Tensor:
    return roma.quat_xyzw_to_wxyz(q)


def quat_to_rotmat(q_wxyz: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` unit quaternions ``[w, x, y, z]`` to ``(..., 3, 3)`` rotation matrices."""
    _check_last(q_wxyz, 4, "q_wxyz")
    return roma.unitquat_to_rotmat(wxyz_to_xyzw(q_wxyz))


def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrices to ``(..., 4)`` quaternions ``[w, x, y, z]``, w >= 0."""
    q = xyzw_to_wxyz(roma.rotmat_to_unitquat(R))
    return torch.where(q[..., :1] < 0, -q, q)


def rotvec_to_rotmat(v: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` axis-angle vectors (radians) to ``(..., 3, 3)``; smooth at zero."""
    _check_last(v, 3, "rotvec")
    return roma.rotvec_to_rotmat(v)


def rotmat_to_rotvec(R: torch.Tensor) -> torch.Tensor:
    return roma.rotmat_to_rotvec(R)


def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Stack ``(..., 3, 3)`` rotations and ``(..., 3)`` translations into ``(..., 4, 4)``."""
    if R.shape[-2:] != (3, 3) or t.shape[-1] != 3 or R.shape[:-2] != t.shape[:-1]:
        raise ValueError(f"make_transform: got R {tuple(R.shape)} and t {tuple(t.shape)}")
    top = torch.cat([R, t.unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(*R.shape[:-2], 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def invert(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid ``(..., 4, 4)`` transforms."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return make_transform(Rt, -(Rt @ t.unsqueeze(-1)).squeeze(-1))


def transform_points(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Apply ``(..., 4, 4)`` transforms to ``(..., 3)`` points (broadcasting batch dims)."""
    return (T[..., :3, :3] @ p.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]


def rotation_angle_deg(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """Angle of ``Ra^T · Rb`` in degrees (the spec's rotation error)."""
    return torch.rad2deg(roma.rotmat_geodesic_distance(Ra, Rb))


def euler_xyz_to_rotmat(angles_deg: torch.Tensor) -> torch.Tensor:
    """Extrinsic x, then y, then z rotations, ``(..., 3)`` degrees to ``(..., 3, 3)``."""
    return roma.euler_to_rotmat("xyz", angles_deg, degrees=True)


def _check_last(x: torch.Tensor, n: int, name: str) -> None:
    if x.shape[-1] != n:
        raise ValueError(f"{name}: expected shape (..., {n}), got {tuple(x.shape)}")
