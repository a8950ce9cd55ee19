"""LiDAR reprojection previews: points coloured by depth over a camera image.

A misaligned calibration shows at a glance as depth colours that spill over object edges;
the before/after panel puts the prior and the result one above the other.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

from soac.calibration import Calibration
from soac.evaluate import calibration_errors
from soac.geometry.se3 import invert, transform_points
from soac.log.drivelog import DriveLog
from soac.log.poses import pinhole, pose_to_matrix

MAX_DEPTH_M = 40.0


@dataclass
class Projection:
    uv: np.ndarray
    """``(N, 2)`` pixels of the visible points."""
    depth: np.ndarray
    """``(N,)`` camera z-depth, metres."""
    intensity: np.ndarray
    """``(N,)`` LiDAR intensity of each visible point."""


def _capture_time(log: DriveLog, sensor_id: str, k: int, calib: Calibration) -> torch.Tensor:
    t = log.trajectory.time_s(log.frames[sensor_id][k].t_us)
    return t + calib[sensor_id].time_offset_s


def nearest_lidar_frame(log: DriveLog, lidar_id: str, t_rel: float, calib: Calibration) -> int:
    t_us = np.array([f.t_us for f in log.frames[lidar_id]], dtype=np.int64)
    times = log.trajectory.time_s(t_us).numpy() + calib[lidar_id].time_offset_s
    return int(np.argmin(np.abs(times - t_rel)))


def project_lidar(
    log: DriveLog, calib: Calibration, camera_id: str, k: int, lidar_ids: list[str] | None = None
) -> Projection:
    """Project each LiDAR's frame nearest in time to camera frame ``k`` into that frame."""
    traj = log.trajectory
    cam = pinhole(log.camera(camera_id))
    t_cam = _capture_time(log, camera_id, k, calib)
    T_world_cam = traj(t_cam) @ pose_to_matrix(calib[camera_id])
    T_cam_world = invert(T_world_cam)
    uvs, depths, intensities = [], [], []
    for lid in lidar_ids or [s.id for s in log.manifest.lidars]:
        j = nearest_lidar_frame(log, lid, float(t_cam), calib)
        t_l = _capture_time(log, lid, j, calib)
        if not bool(traj.covers(t_l)):
            continue
        T_cam_lidar = T_cam_world @ traj(t_l) @ pose_to_matrix(calib[lid])
        raw = log.load_points(lid, j)
        pts = torch.from_numpy(raw[:, :3]).to(torch.float64)
        p_cam = transform_points(T_cam_lidar, pts)
        uv, vis = cam.project(p_cam, min_depth=0.5)
        uvs.append(uv[vis].numpy())
        depths.append(p_cam[vis, 2].numpy())
        intensities.append(raw[vis.numpy(), 3])
    if not uvs:
        return Projection(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    return Projection(np.concatenate(uvs), np.concatenate(depths), np.concatenate(intensities))


def render_preview(
    log: DriveLog,
    camera_id: str,
    panels: list[tuple[str, Calibration]],
    frame: int | None = None,
    out: Path | io.BytesIO | None = None,
) -> bytes:
    """PNG of one panel per ``(label, calibration)``: the image with LiDAR points over it.

    When the log has ground truth, each panel's title gives that calibration's error.
    """
    if not log.manifest.lidars:
        raise ValueError(f"drive log {log.name!r} has no LiDAR to project")
    n_frames = len(log.frames[camera_id])
    k = n_frames // 2 if frame is None else frame
    if not 0 <= k < n_frames:
        raise ValueError(f"--frame {k}: {camera_id} has frames 0 to {n_frames - 1}")
    image = log.load_image(camera_id, k)
    h, w = image.shape[:2]
    scale = max(1.0, 640.0 / w)
    dpi = 100
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(w * scale / dpi, len(panels) * (h * scale + 50) / dpi),
        dpi=dpi,
        squeeze=False,
    )
    gt = log.ground_truth()
    for ax, (label, calib) in zip(axes[:, 0], panels, strict=True):
        proj = project_lidar(log, calib, camera_id, k)
        ax.imshow(image, interpolation="nearest")
        order = np.argsort(-proj.depth)
        ax.scatter(
            proj.uv[order, 0],
            proj.uv[order, 1],
            c=np.minimum(proj.depth[order], MAX_DEPTH_M),
            cmap="turbo_r",
            vmin=0.0,
            vmax=MAX_DEPTH_M,
            s=1.2 * scale,
            linewidths=0,
            alpha=0.9,
        )
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_axis_off()
        title = f"{label}: {camera_id} frame {k}"
        if gt is not None and camera_id in gt:
            shown = {camera_id, *(s.id for s in log.manifest.lidars)}
            parts = [
                f"{sid} {e.rotation_deg:.2f}° {e.translation_cm:.1f} cm {e.time_ms:.1f} ms"
                for sid, e in calibration_errors(calib, gt, log.reference).items()
                if sid in shown
            ]
            if parts:
                title += "\nerror vs ground truth: " + "; ".join(parts)
        ax.set_title(title, fontsize=8, loc="left")
    fig.tight_layout(pad=0.3)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    data = buf.getvalue()
    if isinstance(out, io.BytesIO):
        out.write(data)
    elif out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(data)
    return data
