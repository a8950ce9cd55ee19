"""What a drive can and cannot pin down, from the trajectory and the LiDAR alone (Sec. 4.3).

**Time against translation.** A time offset ``δ`` moves a sensor, in the reference frame, by
``δ · (v_b(t) + ω_b(t) × t_ref_s)`` in position and by ``δ · ω_b(t)`` in orientation, where
``v_b`` and ``ω_b`` are the reference's body-frame velocity and angular rate. The constant part
of either is exactly what a translation or rotation correction does, so only their variation
over the drive tells ``δ`` apart. The *time signature* is that variation in m/s: the RMS
deviation of ``v_b + ω_b × t`` from its mean, with the angular part counted as the
displacement it causes at a typical scene depth. On a straight line at constant speed it is
zero, and the time offset is unobservable.

**Scene structure.** Translation is read from parallax; when most LiDAR returns are far
(open scenes) a few centimetres of translation change almost nothing in any residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from soac.geometry.se3 import rotmat_to_rotvec
from soac.geometry.trajectory import Trajectory
from soac.log.drivelog import DriveLog
from soac.log.poses import pose_to_matrix
from soac.log.schema import SensorPose

SCENE_DEPTH_M = 10.0
"""Depth at which an orientation change is converted to a displacement."""
MIN_TIME_SIGNATURE_MPS = 0.3
"""Below this, a 10 ms offset leaves less than 3 mm that a translation cannot absorb."""
FAR_RANGE_M = 30.0
"""LiDAR returns beyond this count as far."""
MAX_FAR_FRACTION = 0.6
"""Above this share of far returns a scene is open and translation weakly constrained."""
_DIFF_S = 0.02


@dataclass(frozen=True)
class TimeObservability:
    signature_mps: float
    """RMS of the part of a time offset's effect that no constant correction can absorb."""
    speed_std_mps: float
    """Spread of the reference's body-frame velocity over the frames."""
    angular_rate_std_dps: float
    """Spread of its angular rate, degrees per second."""
    threshold_mps: float
    observable: bool
    speed_mps: float
    """RMS speed of the sensor (reference's velocity plus the turn at its lever arm): how
    far an error of one second in its time offset moves it."""
    angular_rate_dps: float
    """RMS angular rate of the reference, degrees per second: how far an error of one
    second in the time offset turns the sensor."""

    def hidden_by_time(self, sigma_s: float) -> tuple[float, float]:
        """Rotation (deg) and translation (cm) that a time-offset error of ``sigma_s``
        moves the sensor by; with the offset kept at the prior, the space-only calibration
        absorbs it, and nothing in the drive tells how much."""
        return self.angular_rate_dps * sigma_s, 100.0 * self.speed_mps * sigma_s

    def describe(self) -> str:
        state = "observable" if self.observable else "unobservable"
        why = (
            ""
            if self.observable
            else " (near-constant velocity: a time offset looks like a translation)"
        )
        return (
            f"time offset {state}{why}: signature {self.signature_mps:.3f} m/s against "
            f"{self.threshold_mps:.2f}; velocity spread {self.speed_std_mps:.2f} m/s, "
            f"angular rate spread {self.angular_rate_std_dps:.2f}°/s"
        )


@dataclass(frozen=True)
class SceneStructure:
    returns: int
    median_range_m: float
    far_fraction: float
    """Share of returns beyond :data:`FAR_RANGE_M`."""
    open_scene: bool

    def describe(self) -> str:
        s = (
            f"{self.returns} returns, median range {self.median_range_m:.1f} m, "
            f"{100 * self.far_fraction:.0f}% beyond {FAR_RANGE_M:.0f} m"
        )
        if self.open_scene:
            s += ": open scene, translation weakly constrained"
        return s


def _body_rates(trajectory: Trajectory, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Body-frame velocity ``(N, 3)`` m/s and angular rate ``(N, 3)`` rad/s at times ``t``."""
    lo = torch.clamp(t - _DIFF_S, min=trajectory.start_s)
    hi = torch.clamp(t + _DIFF_S, max=trajectory.end_s)
    span = (hi - lo).clamp_min(1e-6)[:, None]
    R, _ = trajectory.rotation_translation(t)
    R0, p0 = trajectory.rotation_translation(lo)
    R1, p1 = trajectory.rotation_translation(hi)
    v_world = (p1 - p0) / span
    v_body = (R.transpose(-1, -2) @ v_world[..., None]).squeeze(-1)
    omega = rotmat_to_rotvec(R0.transpose(-1, -2) @ R1) / span
    return v_body, omega


def _rms(x: torch.Tensor) -> float:
    """RMS length of the vectors ``(N, 3)``."""
    return float(x.norm(dim=-1).pow(2).mean().sqrt())


def _rms_spread(x: torch.Tensor) -> float:
    return _rms(x - x.mean(0))


def time_observability(
    log: DriveLog,
    priors: dict[str, SensorPose] | None = None,
    threshold_mps: float = MIN_TIME_SIGNATURE_MPS,
) -> dict[str, TimeObservability]:
    """Per non-reference sensor, whether its time offset can be told from its translation.

    Evaluated at the sensor's own frame times shifted by its prior offset, with the prior's
    lever arm ``t_ref_s``.
    """
    priors = priors or log.priors()
    traj = log.trajectory
    out: dict[str, TimeObservability] = {}
    for sensor in log.manifest.sensors:
        if sensor.id == log.reference:
            continue
        t_us = np.array([f.t_us for f in log.frames[sensor.id]], dtype=np.int64)
        t = traj.time_s(t_us) + priors[sensor.id].time_offset_s
        t = t.clamp(traj.start_s, traj.end_s)
        v_b, omega = _body_rates(traj, t)
        lever = pose_to_matrix(priors[sensor.id])[:3, 3]
        moved = v_b + torch.linalg.cross(omega, lever.expand_as(omega))
        speed_std = _rms_spread(v_b)
        turn_std = _rms_spread(omega)
        signature = math.hypot(_rms_spread(moved), SCENE_DEPTH_M * turn_std)
        out[sensor.id] = TimeObservability(
            signature_mps=signature,
            speed_std_mps=speed_std,
            angular_rate_std_dps=math.degrees(turn_std),
            threshold_mps=threshold_mps,
            observable=signature >= threshold_mps,
            speed_mps=_rms(moved),
            angular_rate_dps=math.degrees(_rms(omega)),
        )
    return out


def scene_structure(log: DriveLog, max_frames: int = 20) -> dict[str, SceneStructure]:
    """Per LiDAR, how far its returns are (a spread of up to ``max_frames`` scans)."""
    out: dict[str, SceneStructure] = {}
    for lidar in log.manifest.lidars:
        n = len(log.frames[lidar.id])
        picks = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
        ranges = []
        for k in picks:
            p = log.load_points(lidar.id, int(k))[:, :3]
            r = np.linalg.norm(p, axis=1)
            ranges.append(r[r > 1.0])
        out[lidar.id] = structure_of(np.concatenate(ranges) if ranges else np.zeros(0))
    return out


def structure_of(ranges: np.ndarray) -> SceneStructure:
    """The structure figures of LiDAR return ranges ``(M,)`` in metres."""
    far = float((ranges > FAR_RANGE_M).mean()) if ranges.size else 1.0
    return SceneStructure(
        returns=int(ranges.size),
        median_range_m=float(np.median(ranges)) if ranges.size else 0.0,
        far_fraction=far,
        open_scene=far > MAX_FAR_FRACTION,
    )
