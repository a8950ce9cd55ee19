"""What every converter shares: sensor specs, the manifest, ids, poses, dropped frames."""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from soac.geometry.se3 import quat_to_rotmat
from soac.log.drivelog import TrajectorySamples
from soac.log.poses import matrix_to_pose
from soac.log.schema import (
    CameraSensor,
    Distortion,
    Intrinsics,
    LidarSensor,
    Manifest,
    SensorPose,
)


class ConvertError(ValueError):
    """A source that cannot be converted; the message names the file or field."""


@dataclass
class CameraSpec:
    id: str
    width: int
    height: int
    K: np.ndarray
    """``(3, 3)`` pinhole matrix."""
    T_ref_s: np.ndarray
    """``(4, 4)`` camera (OpenCV axes) to reference camera."""
    distortion: list[float] | None = None
    """OpenCV ``[k1, k2, p1, p2, k3]``; ``None`` for undistorted images."""


@dataclass
class LidarSpec:
    id: str
    T_ref_s: np.ndarray
    """``(4, 4)`` LiDAR frame to reference camera."""


@dataclass
class Dropped:
    """Frames left out, per sensor and reason, and what a converter did to the data."""

    counts: Counter[tuple[str, str]] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)
    """Changes made on the way (a LiDAR's sweeps deskewed, say), one line each."""

    def add(self, sensor: str, reason: str, n: int = 1) -> None:
        self.counts[(sensor, reason)] += n

    def note(self, line: str) -> None:
        self.notes.append(line)

    def lines(self) -> list[str]:
        dropped = [f"{s}: {n} frame(s) dropped ({r})" for (s, r), n in sorted(self.counts.items())]
        return [*self.notes, *dropped]


def sensor_id(name: str) -> str:
    """A source's sensor name as a spec id (``[a-z0-9_-]``, at most 64)."""
    out = re.sub(r"[^a-z0-9_-]+", "_", name.lower()).strip("_")[:64]
    if not out:
        raise ConvertError(f"sensor name {name!r} gives an empty id")
    return out


def pose(T: np.ndarray) -> SensorPose:
    """A ``(4, 4)`` (or ``(3, 4)``) transform as the spec's pose, offset 0."""
    return matrix_to_pose(homogeneous(T), 0.0)


def make_manifest(
    name: str,
    vehicle_id: str | None,
    reference: str,
    cameras: list[CameraSpec],
    lidars: list[LidarSpec],
) -> Manifest:
    sensors: list[CameraSensor | LidarSensor] = []
    truth: dict[str, SensorPose] = {}
    for cam in cameras:
        p = pose(np.eye(4)) if cam.id == reference else pose(cam.T_ref_s)
        sensors.append(
            CameraSensor(
                id=cam.id,
                type="camera",
                width=cam.width,
                height=cam.height,
                intrinsics=Intrinsics(
                    fx=float(cam.K[0, 0]),
                    fy=float(cam.K[1, 1]),
                    cx=float(cam.K[0, 2]),
                    cy=float(cam.K[1, 2]),
                ),
                distortion=(
                    Distortion(model="opencv", coeffs=[float(c) for c in cam.distortion])
                    if cam.distortion is not None and any(cam.distortion)
                    else None
                ),
                prior=p,
            )
        )
        if cam.id != reference:
            truth[cam.id] = p
    for lid in lidars:
        p = pose(lid.T_ref_s)
        sensors.append(LidarSensor(id=lid.id, type="lidar", prior=p))
        truth[lid.id] = p
    cams = [c.id for c in cameras]
    if reference not in cams or cams[0] != reference:
        raise ConvertError(f"reference camera {reference!r} must be the first camera")
    return Manifest(
        format="soac.drive-log",
        version=1,
        name=name[:128],
        vehicle_id=vehicle_id,
        reference_sensor=reference,
        sensors=sensors,
        ground_truth=truth,
    )


def trajectory(t_us: list[int], T_world_ref: list[np.ndarray]) -> TrajectorySamples:
    """Samples sorted by time, duplicates of one stamp kept once."""
    order = np.argsort(np.asarray(t_us, dtype=np.int64), kind="stable")
    ts, trans, quats = [], [], []
    last = None
    for i in order:
        if t_us[i] == last:
            continue
        p = pose(T_world_ref[i])
        ts.append(int(t_us[i]))
        trans.append(p.translation)
        quats.append(p.rotation)
        last = t_us[i]
    if len(ts) < 2:
        raise ConvertError("fewer than two trajectory poses in the chosen range")
    return TrajectorySamples(np.asarray(ts, dtype=np.int64), np.asarray(trans), np.asarray(quats))


def read_matrix(values: list[float], rows: int, cols: int, where: str) -> np.ndarray:
    if len(values) != rows * cols:
        raise ConvertError(f"{where}: expected {rows * cols} numbers, got {len(values)}")
    return np.asarray(values, dtype=np.float64).reshape(rows, cols)


def homogeneous(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape == (4, 4):
        return T
    if T.shape == (3, 4):
        return np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape == (3, 3):
        out = np.eye(4)
        out[:3, :3] = T
        return out
    raise ConvertError(f"not a transform: shape {T.shape}")


def quat_wxyz_to_R(q: list[float]) -> np.ndarray:
    """Rotation matrix of a w-first quaternion (normalised; through roma)."""
    qt = torch.tensor([float(v) for v in q], dtype=torch.float64)
    if not float(torch.linalg.norm(qt)) > 0:
        raise ConvertError(f"zero quaternion {q}")
    return quat_to_rotmat(qt / torch.linalg.norm(qt)).numpy()


def transform(R: np.ndarray, t: list[float] | np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def ensure_empty(out: Path) -> None:
    if out.exists() and any(out.iterdir()):
        raise ConvertError(f"{out}: output folder exists and is not empty")
