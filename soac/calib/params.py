"""The learned calibration: bounded corrections to each sensor's prior (Sec. 3.6).

``R = exp(ω) · R_prior``, ``t = t_prior + b_t · (2σ(u) - 1)``, ``δ = δ_prior + b_δ · (2σ(v) - 1)``:
the offset, scaled sigmoid keeps translation and time corrections within the bounds, and is
zero at initialisation. The reference sensor has no parameters.
"""

from __future__ import annotations

import torch
from torch import nn

from soac.geometry.se3 import make_transform, rotmat_to_rotvec, rotvec_to_rotmat
from soac.geometry.trajectory import Trajectory
from soac.log.poses import matrix_to_pose, pose_to_matrix
from soac.log.schema import SensorPose


def _unbounded(offset: torch.Tensor, bound: float) -> torch.Tensor:
    """The parameter ``u`` whose ``bound · (2σ(u) - 1)`` is ``offset``, the offset kept
    within 98% of the bound (the inverse of the scaled sigmoid)."""
    share = (offset / bound).clamp(-0.98, 0.98)
    return torch.log((1 + share) / (1 - share))


class SensorCorrection(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.rotvec = nn.Parameter(torch.zeros(3))
        self.u_translation = nn.Parameter(torch.zeros(3))
        self.v_time = nn.Parameter(torch.zeros(1))


class CalibrationModel(nn.Module):
    """``T_ref_s`` and ``δ_s`` of every sensor as differentiable functions of parameters."""

    def __init__(
        self,
        priors: dict[str, SensorPose],
        reference: str,
        trajectory: Trajectory,
        translation_bound_m: float,
        time_bound_s: float,
        learn_time: bool = True,
        fixed_time: frozenset[str] = frozenset(),
    ) -> None:
        super().__init__()
        self.reference = reference
        self.sensor_ids = list(priors)
        self.trajectory = trajectory
        self.translation_bound_m = translation_bound_m
        self.time_bound_s = time_bound_s
        self.corrections = nn.ModuleDict(
            {sid: SensorCorrection() for sid in priors if sid != reference}
        )
        dtype = trajectory.dtype
        for sid, pose in priors.items():
            T = pose_to_matrix(pose).to(dtype)
            self.register_buffer(f"prior_R_{sid}", T[:3, :3].clone())
            self.register_buffer(f"prior_t_{sid}", T[:3, 3].clone())
            self.register_buffer(f"prior_dt_{sid}", torch.tensor(pose.time_offset_s, dtype=dtype))
        self.prior_offsets_s = {sid: pose.time_offset_s for sid, pose in priors.items()}
        self.fixed_time = frozenset(self.corrections) if not learn_time else fixed_time
        for sid in self.fixed_time:
            if sid in self.corrections:
                self.corrections[sid].v_time.requires_grad_(False)

    def _prior(self, sid: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return (
            getattr(self, f"prior_R_{sid}"),
            getattr(self, f"prior_t_{sid}"),
            getattr(self, f"prior_dt_{sid}"),
        )

    def extrinsic(self, sid: str) -> torch.Tensor:
        """``T_ref_s`` as ``(4, 4)``."""
        R0, t0, _ = self._prior(sid)
        if sid == self.reference:
            return make_transform(R0, t0)
        c = self.corrections[sid]
        R = rotvec_to_rotmat(c.rotvec.to(R0.dtype)) @ R0
        t = t0 + self.translation_bound_m * (2 * torch.sigmoid(c.u_translation.to(t0.dtype)) - 1)
        return make_transform(R, t)

    def set_translation(self, sid: str, target: torch.Tensor) -> None:
        """Set the bounded translation correction of ``sid`` so that its translation is
        ``target`` ``(3,)`` (kept within 98% of the bound)."""
        _, t0, _ = self._prior(sid)
        u = self.corrections[sid].u_translation
        with torch.no_grad():
            u.copy_(_unbounded(target.to(t0) - t0, self.translation_bound_m).to(u))

    def set_rotation(self, sid: str, target: torch.Tensor) -> None:
        """Set the rotation correction of ``sid`` so that its ``R_ref_s`` is ``target``
        ``(3, 3)``."""
        R0, _, _ = self._prior(sid)
        rotvec = self.corrections[sid].rotvec
        with torch.no_grad():
            rotvec.copy_(rotmat_to_rotvec(target.to(R0) @ R0.T).to(rotvec))

    def set_time_offset(self, sid: str, target_s: float) -> None:
        """Set the bounded time correction of ``sid`` so that its offset is ``target_s``
        (kept within 98% of the bound); a kept offset stays the prior's."""
        if not self.learns_time(sid):
            return
        _, _, d0 = self._prior(sid)
        v = self.corrections[sid].v_time
        with torch.no_grad():
            v.copy_(_unbounded(torch.tensor([target_s]).to(d0) - d0, self.time_bound_s).to(v))

    def learns_time(self, sid: str) -> bool:
        return sid in self.corrections and sid not in self.fixed_time

    def at_bound(self, sid: str, share: float = 0.98) -> list[str]:
        """Names of the bounded corrections of ``sid`` within ``share`` of their bound."""
        if sid not in self.corrections:
            return []
        c = self.corrections[sid]
        with torch.no_grad():
            used = (2 * torch.sigmoid(c.u_translation) - 1).abs()
            out = [
                f"translation {a}" for a, u in zip("xyz", used.tolist(), strict=True) if u > share
            ]
            if self.learns_time(sid) and float((2 * torch.sigmoid(c.v_time) - 1).abs()) > share:
                out.append("time")
        return out

    def time_offset(self, sid: str) -> torch.Tensor:
        _, _, d0 = self._prior(sid)
        if sid == self.reference:
            return d0
        v = self.corrections[sid].v_time[0].to(d0.dtype)
        return d0 + self.time_bound_s * (2 * torch.sigmoid(v) - 1)

    def poses(self, sid: str, t_rel: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """``(N, 4, 4)`` ``T_world_s`` of frames stamped ``t_rel`` (trajectory seconds)."""
        T_ref_s = self.extrinsic(sid)
        dt = self.time_offset(sid)
        if detach:
            T_ref_s, dt = T_ref_s.detach(), dt.detach()
        return self.trajectory(t_rel + dt) @ T_ref_s

    def calibration_parameters(self, sensor_ids: list[str] | None = None) -> list[nn.Parameter]:
        ids = sensor_ids if sensor_ids is not None else list(self.corrections)
        return [
            p
            for sid in ids
            if sid in self.corrections
            for p in self.corrections[sid].parameters()
            if p.requires_grad
        ]

    def parameter_groups(
        self, sensor_ids: list[str] | None = None
    ) -> dict[str, list[nn.Parameter]]:
        """The learnable corrections (of ``sensor_ids``, or all) by kind (``rotation``,
        ``translation``, ``time``), so each kind can have its own learning rate."""
        kinds = {"rotation": "rotvec", "translation": "u_translation", "time": "v_time"}
        ids = sensor_ids if sensor_ids is not None else list(self.corrections)
        corrections = [self.corrections[sid] for sid in ids if sid in self.corrections]
        return {
            kind: [getattr(c, name) for c in corrections if getattr(c, name).requires_grad]
            for kind, name in kinds.items()
        }

    def estimate(self) -> dict[str, SensorPose]:
        with torch.no_grad():
            return {
                sid: matrix_to_pose(
                    self.extrinsic(sid).double().cpu(),
                    # A kept offset is the prior's to the digit, not its float32 rounding.
                    float(self.time_offset(sid))
                    if self.learns_time(sid)
                    else self.prior_offsets_s[sid],
                )
                for sid in self.sensor_ids
            }
