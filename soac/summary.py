"""A short summary of a valid drive log: sensors, frames, duration, coverage, motion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from soac.log.drivelog import DriveLog
from soac.log.schema import CameraSensor


@dataclass(frozen=True)
class SensorSummary:
    id: str
    type: str
    frames: int
    dropped: int
    rate_hz: float
    detail: str


@dataclass(frozen=True)
class LogSummary:
    name: str
    vehicle_id: str | None
    reference: str
    sensors: list[SensorSummary]
    duration_s: float
    """Span of the reference sensor's frames."""
    trajectory_span_s: float
    trajectory_poses: int
    coverage: float
    """Fraction of all frames that the trajectory covers (the rest are dropped)."""
    distance_m: float
    mean_speed_mps: float
    speed_variation: float
    """Standard deviation of speed over its mean, over the frames' span."""
    heading_change_deg: float
    """Range of the reference sensor's heading over the frames' span."""
    has_ground_truth: bool


def summarize(log: DriveLog) -> LogSummary:
    sensors = []
    for s in log.manifest.sensors:
        frames = log.frames[s.id]
        t = np.array([f.t_us for f in frames], dtype=np.float64) * 1e-6
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
        if isinstance(s, CameraSensor):
            masks = sum(1 for f in frames if f.mask)
            detail = f"{s.width}x{s.height}" + (f", {masks} masks" if masks else "")
        else:
            detail = "point clouds"
        sensors.append(
            SensorSummary(s.id, s.type, len(frames), log.dropped.get(s.id, 0), float(rate), detail)
        )
    ref_t = np.array([f.t_us for f in log.frames[log.reference]], dtype=np.int64)
    traj = log.trajectory
    samples = log.trajectory_samples
    lo, hi = ref_t.min(), ref_t.max()
    inside = (samples.t_us >= lo) & (samples.t_us <= hi)
    if inside.sum() < 3:
        inside = np.ones_like(inside)
    seg = traj.speeds()
    seg_inside = inside[1:] & inside[:-1]
    speeds = seg[seg_inside] if seg_inside.any() else seg
    pos = samples.translations[inside]
    dist = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
    # Heading of the reference sensor's optical axis (its z) in the world's horizontal plane.
    R, _ = traj.rotation_translation(traj.time_s(samples.t_us[inside]))
    fwd = R[:, :, 2].numpy()
    heading = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    total = sum(s.frames + s.dropped for s in sensors)
    mean_speed = float(speeds.mean()) if speeds.size else 0.0
    return LogSummary(
        name=log.name,
        vehicle_id=log.manifest.vehicle_id,
        reference=log.reference,
        sensors=sensors,
        duration_s=float(hi - lo) * 1e-6,
        trajectory_span_s=traj.end_s,
        trajectory_poses=len(traj),
        coverage=sum(s.frames for s in sensors) / total if total else 0.0,
        distance_m=dist,
        mean_speed_mps=mean_speed,
        speed_variation=float(speeds.std() / mean_speed) if mean_speed > 1e-6 else 0.0,
        heading_change_deg=float(np.degrees(heading.max() - heading.min())),
        has_ground_truth=log.manifest.ground_truth is not None,
    )
