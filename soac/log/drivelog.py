"""The in-memory drive log: manifest, trajectory samples and per-sensor frames.

Only what the validator accepted is held here; file contents are loaded on demand, so a
long log costs little memory until its frames are used.
"""

from __future__ import annotations

import dataclasses
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from soac.geometry.trajectory import Trajectory
from soac.log import media
from soac.log.schema import CameraSensor, LidarSensor, Manifest, SensorPose


@dataclass(frozen=True)
class Frame:
    """One row of ``frames.csv``: the sensor-clock stamp and the file(s) it names."""

    t_us: int
    path: str
    """Image (camera) or point file (LiDAR), relative to the sensor folder."""
    mask: str | None = None


@dataclass(frozen=True)
class TrajectorySamples:
    """The rows of ``trajectory.csv``: ``T_world_ref`` at reference-clock times."""

    t_us: np.ndarray
    """``(N,)`` int64 microseconds."""
    translations: np.ndarray
    """``(N, 3)`` float64 metres."""
    quats_wxyz: np.ndarray
    """``(N, 4)`` float64 unit quaternions."""

    def __post_init__(self) -> None:
        n = self.t_us.shape[0]
        if self.translations.shape != (n, 3) or self.quats_wxyz.shape != (n, 4):
            raise ValueError("trajectory samples: inconsistent shapes")


class UnusableLogError(ValueError):
    """A valid log that a calibration cannot use (a sensor left without frames, nothing
    besides the reference to calibrate); the message names the sensor."""


def covered_frames(
    frames: list[Frame], offset_s: float, reach_s: float, lo_us: int, hi_us: int
) -> list[Frame]:
    """The frames whose ``t + offset ± reach`` lies within ``[lo_us, hi_us]`` (the rule of
    the format: frames outside are dropped, never extrapolated)."""
    offset_us, widen_us = round(offset_s * 1e6), round(reach_s * 1e6)
    return [f for f in frames if f.t_us + offset_us - widen_us >= lo_us
            and f.t_us + offset_us + widen_us <= hi_us]  # fmt: skip


@dataclass
class DriveLog:
    root: Path
    manifest: Manifest
    trajectory_samples: TrajectorySamples
    frames: dict[str, list[Frame]]
    dropped: dict[str, int] = field(default_factory=dict)
    """Frames outside the trajectory's coverage, per sensor: dropped, not extrapolated."""
    _tmp: tempfile.TemporaryDirectory[str] | None = field(default=None, repr=False)
    _trajectory: Trajectory | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def reference(self) -> str:
        return self.manifest.reference_sensor

    def sensor(self, sensor_id: str) -> CameraSensor | LidarSensor:
        s = self.manifest.sensor(sensor_id)
        if s is None:
            raise KeyError(f"no sensor {sensor_id!r} in drive log {self.name!r}")
        return s

    def camera(self, sensor_id: str) -> CameraSensor:
        s = self.sensor(sensor_id)
        if not isinstance(s, CameraSensor):
            raise KeyError(f"sensor {sensor_id!r} is not a camera")
        return s

    def sensor_dir(self, sensor_id: str) -> Path:
        return self.root / "sensors" / sensor_id

    @property
    def trajectory(self) -> Trajectory:
        if self._trajectory is None:
            s = self.trajectory_samples
            self._trajectory = Trajectory(s.t_us, s.translations, s.quats_wxyz)
        return self._trajectory

    def priors(self) -> dict[str, SensorPose]:
        return {s.id: s.prior for s in self.manifest.sensors}

    def ground_truth(self) -> dict[str, SensorPose] | None:
        gt = self.manifest.ground_truth
        if gt is None:
            return None
        full = dict(gt)
        full.setdefault(self.reference, SensorPose.identity())
        return full

    def covered(self, offsets_s: dict[str, float], reach_s: dict[str, float]) -> DriveLog:
        """This log with only the frames a job can place: those whose ``t + offset ± reach``
        the trajectory covers, ``reach`` being how far the job may move that sensor's time
        offset (0 where it keeps it). The dropped frames are counted; the files are shared.

        Raises:
            UnusableLogError: naming a sensor left without frames.
        """
        lo, hi = int(self.trajectory_samples.t_us[0]), int(self.trajectory_samples.t_us[-1])
        frames, dropped = {}, dict(self.dropped)
        for sid, got in self.frames.items():
            kept = covered_frames(got, offsets_s.get(sid, 0.0), reach_s.get(sid, 0.0), lo, hi)
            if got and not kept:
                raise UnusableLogError(
                    f"sensor {sid!r}: none of its {len(got)} frames lies inside the "
                    f"trajectory with its time offset ±{reach_s.get(sid, 0.0) * 1e3:.0f} ms"
                )
            if len(kept) < len(got):
                dropped[sid] = dropped.get(sid, 0) + len(got) - len(kept)
            frames[sid] = kept
        return dataclasses.replace(self, frames=frames, dropped=dropped, _tmp=None)

    def load_image(self, sensor_id: str, k: int) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB of frame ``k``."""
        cam = self.camera(sensor_id)
        path = self.sensor_dir(sensor_id) / self.frames[sensor_id][k].path
        return media.load_image(path, cam.width, cam.height)

    def load_mask(self, sensor_id: str, k: int) -> np.ndarray | None:
        """``(H, W)`` bool (True = ignore) of frame ``k``, or ``None`` when it has no mask."""
        cam = self.camera(sensor_id)
        frame = self.frames[sensor_id][k]
        if frame.mask is None:
            return None
        return media.load_mask(self.sensor_dir(sensor_id) / frame.mask, cam.width, cam.height)

    def load_points(self, sensor_id: str, k: int) -> np.ndarray:
        """``(N, 4)`` float32 points of LiDAR frame ``k`` in the LiDAR's frame."""
        return media.load_points(self.sensor_dir(sensor_id) / self.frames[sensor_id][k].path)

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> DriveLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
