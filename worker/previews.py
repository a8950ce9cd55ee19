"""A finished job's LiDAR reprojection previews, written to storage.

Per camera and per chosen frame, one image with the prior's projection and one with the
result's, so that a reviewer can put them side by side; the camera's ``<sensor>.png`` stacks
the two of its middle chosen frame (prior above result), as the API has always served it.
"""

from __future__ import annotations

import io
import logging

import numpy as np
from PIL import Image

from service.storage import Storage, write_bytes_atomic
from soac.log.drivelog import DriveLog
from soac.log.schema import CameraSensor, SensorPose

log = logging.getLogger("soac.worker")


def preview_frames(n_frames: int, count: int) -> list[int]:
    """``count`` frame indices spread evenly inside ``0..n_frames-1``, without the ends
    (the trajectory's edges are where a time offset leaves a frame uncovered)."""
    if n_frames <= 0 or count <= 0:
        return []
    picks = np.linspace(0, n_frames - 1, count + 2)[1:-1]
    return sorted({round(float(k)) for k in picks})


def _stack(top: bytes, bottom: bytes) -> bytes:
    a, b = Image.open(io.BytesIO(top)), Image.open(io.BytesIO(bottom))
    out = Image.new("RGBA", (max(a.width, b.width), a.height + b.height), "white")
    out.paste(a, (0, 0))
    out.paste(b, (0, a.height))
    buf = io.BytesIO()
    out.save(buf, format="PNG")
    return buf.getvalue()


def write_previews(
    storage: Storage,
    job_id: str,
    drive_log: DriveLog,
    prior: dict[str, SensorPose],
    calibrated: dict[str, SensorPose],
    frames_per_camera: int,
) -> dict[str, list[int]]:
    """Render and store the previews; returns, per camera with previews, its frames.

    A camera whose preview fails is left out: a preview must never cost the calibration.
    """
    from soac.preview import render_preview

    if not drive_log.manifest.lidars:
        return {}
    folder = storage.previews_dir(job_id)
    done: dict[str, list[int]] = {}
    for sensor in drive_log.manifest.sensors:
        if not isinstance(sensor, CameraSensor):
            continue
        frames = preview_frames(len(drive_log.frames[sensor.id]), frames_per_camera)
        try:
            pngs = {
                (k, label): render_preview(drive_log, sensor.id, [(label, calib)], frame=k)
                for k in frames
                for label, calib in (("prior", prior), ("calibrated", calibrated))
            }
        except Exception:
            log.exception("preview of %s for job %s", sensor.id, job_id)
            continue
        for (k, label), png in pngs.items():
            write_bytes_atomic(folder / sensor.id / f"{k}-{label}.png", png)
        middle = frames[len(frames) // 2]
        stacked = _stack(pngs[(middle, "prior")], pngs[(middle, "calibrated")])
        write_bytes_atomic(folder / f"{sensor.id}.png", stacked)
        done[sensor.id] = frames
    return done
