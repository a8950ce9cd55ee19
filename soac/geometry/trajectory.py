"""The reference trajectory ``T_world_ref(t)``: linear translation, SLERP rotation.

Times are seconds relative to the first trajectory sample (``origin_us``), in float64 by
default: absolute Unix microseconds do not fit a float32 and lose sub-millisecond offsets.
Interpolation is differentiable with respect to ``t``, which is how the time offsets ``δ_s``
are learned.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch

from soac.geometry.se3 import make_transform, quat_to_rotmat, rotmat_to_rotvec, rotvec_to_rotmat


class TrajectoryCoverageError(ValueError):
    """A time asked of the trajectory lies outside its samples; it is never extrapolated."""


class Trajectory:
    """Piecewise linear / SLERP interpolation of ``N >= 2`` poses of the reference sensor.

    Args:
        t_us: ``(N,)`` integer microseconds, strictly increasing.
        translations: ``(N, 3)`` positions of the reference sensor in the world, metres.
        quats_wxyz: ``(N, 4)`` unit quaternions ``[w, x, y, z]`` of ``R_world_ref``.
    """

    def __init__(
        self,
        t_us: np.ndarray,
        translations: np.ndarray,
        quats_wxyz: np.ndarray,
        *,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> None:
        t_us = np.asarray(t_us, dtype=np.int64)
        translations = np.asarray(translations, dtype=np.float64)
        quats_wxyz = np.asarray(quats_wxyz, dtype=np.float64)
        n = t_us.shape[0]
        if t_us.ndim != 1 or n < 2:
            raise ValueError(f"trajectory: need at least 2 samples, got shape {t_us.shape}")
        if translations.shape != (n, 3) or quats_wxyz.shape != (n, 4):
            raise ValueError(
                f"trajectory: translations {translations.shape} and quaternions "
                f"{quats_wxyz.shape} must be ({n}, 3) and ({n}, 4)"
            )
        if np.any(np.diff(t_us) <= 0):
            raise ValueError("trajectory: t_us must be strictly increasing")
        self.origin_us = int(t_us[0])
        self.dtype = dtype
        self.device = torch.device(device)
        # Built in float64 whatever the output dtype: the segment rotations are small
        # differences of nearby poses and lose precision in float32.
        times = torch.from_numpy((t_us - self.origin_us).astype(np.float64) * 1e-6)
        pos = torch.from_numpy(translations)
        R = quat_to_rotmat(
            torch.from_numpy(quats_wxyz / np.linalg.norm(quats_wxyz, axis=1, keepdims=True))
        )
        seg_rotvec = rotmat_to_rotvec(R[:-1].transpose(-1, -2) @ R[1:])
        self._times = times.to(self.device)
        self._times_out = times.to(device=self.device, dtype=dtype)
        self._pos = pos.to(device=self.device, dtype=dtype)
        self._R = R.to(device=self.device, dtype=dtype)
        self._seg_rotvec = seg_rotvec.to(device=self.device, dtype=dtype)
        self._end_s = float(self._times[-1])
        # While deferred (training steps), the earliest and latest times asked for, on the
        # device: checked once an epoch instead of read back to the host at every call.
        self._deferred: list[torch.Tensor] | None = None
        self._pending: list[torch.Tensor] = []

    def __len__(self) -> int:
        return int(self._times.shape[0])

    @property
    def start_s(self) -> float:
        return 0.0

    @property
    def end_s(self) -> float:
        return self._end_s

    @contextmanager
    def deferred_coverage(self) -> Iterator[None]:
        """Inside, a time outside the trajectory is not refused at once, which would read a
        flag back to the host at every call (a GPU would wait for it each time), but
        recorded on the device and its pose taken at the nearest end; :meth:`check_deferred`
        refuses it later. Nested use keeps the outer record."""
        if self._deferred is not None:
            yield
            return
        self._deferred = []
        try:
            yield
        finally:
            self._pending += self._deferred
            self._deferred = None

    def check_deferred(self) -> None:
        """Raise :class:`TrajectoryCoverageError` for the times asked for under
        :meth:`deferred_coverage` since the last check that lay outside the trajectory."""
        pending, self._pending = self._pending, []
        # By dtype: the ends' slack allows for the rounding of each.
        for dtype in {x.dtype for x in pending}:
            t = torch.cat([x for x in pending if x.dtype == dtype])
            outside = ~self.covers(t)
            if bool(outside.any()):
                self._refuse(t[outside])

    def _refuse(self, t: torch.Tensor) -> None:
        bad = t.detach().flatten()[:3].tolist()
        raise TrajectoryCoverageError(
            f"trajectory covers [0, {self.end_s:.6f}] s (relative to t_us={self.origin_us}); "
            f"asked for {', '.join(f'{v:.6f}' for v in bad)} s"
        )

    def time_s(self, t_us: np.ndarray | int) -> torch.Tensor:
        """Absolute stamps in microseconds to this trajectory's relative seconds (float64)."""
        rel = np.asarray(t_us, dtype=np.int64) - self.origin_us
        return torch.as_tensor(np.asarray(rel, dtype=np.float64) * 1e-6, device=self.device)

    def covers(self, t: torch.Tensor) -> torch.Tensor:
        """Boolean mask of the times (relative seconds) the trajectory can interpolate.

        A frame stamped on the first or last sample is inside whatever arithmetic carried
        its time: the ends are widened by half a microsecond (the stamps' resolution) plus
        the rounding of ``t``'s dtype at the trajectory's end (a float32 4.9 s is 95 ns
        past a float64 4.9 s).
        """
        td = t.detach().to(self._times.dtype)
        slack = 0.5e-6
        if t.is_floating_point():
            slack += float(torch.finfo(t.dtype).eps) * max(1.0, self.end_s)
        return (td >= self._times[0] - slack) & (td <= self._times[-1] + slack)

    def rotation_translation(
        self, t: torch.Tensor, *, extrapolate: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(...)`` relative seconds to ``R_world_ref`` ``(..., 3, 3)`` and ``(..., 3)``.

        ``extrapolate`` continues the first and last segments' motion past the ends instead
        of refusing those times: only for short local motion (a LiDAR sweep's deskewing),
        never for a frame's pose.
        """
        if not torch.is_tensor(t):
            t = torch.as_tensor(t, dtype=self.dtype, device=self.device)
        if not extrapolate:
            if self._deferred is not None:
                td = t.detach().reshape(-1)
                if td.numel():
                    self._deferred.append(torch.stack([td.min(), td.max()]))
            else:
                outside = ~self.covers(t)
                if bool(outside.any()):
                    self._refuse(t[outside])
        td = t.detach().to(self._times.dtype).contiguous()
        idx = torch.searchsorted(self._times, td, right=True) - 1
        idx = idx.clamp(0, len(self) - 2)
        t0 = self._times_out[idx]
        t1 = self._times_out[idx + 1]
        alpha = (t.to(self.dtype) - t0) / (t1 - t0)
        if not extrapolate:
            # Within the ends' slack the edge sample itself, not a step past it.
            alpha = alpha.clamp(0.0, 1.0)
        alpha = alpha.unsqueeze(-1)
        pos = self._pos[idx] + alpha * (self._pos[idx + 1] - self._pos[idx])
        R = self._R[idx] @ rotvec_to_rotmat(alpha * self._seg_rotvec[idx])
        return R, pos

    def __call__(self, t: torch.Tensor) -> torch.Tensor:
        """``(...)`` relative seconds to ``T_world_ref`` as ``(..., 4, 4)``."""
        R, pos = self.rotation_translation(t)
        return make_transform(R, pos)

    def speeds(self) -> np.ndarray:
        """``(N-1,)`` mean speed of each segment, m/s."""
        d = torch.linalg.norm(self._pos[1:] - self._pos[:-1], dim=-1)
        dt = self._times_out[1:] - self._times_out[:-1]
        return (d / dt).detach().cpu().double().numpy()
