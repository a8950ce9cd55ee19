"""A drive log's content digest: what identifies it for checkpoints, whatever its name."""

from __future__ import annotations

import hashlib
from pathlib import Path

from soac.log.drivelog import DriveLog

_CHUNK = 1 << 20


def log_digest(log: DriveLog) -> str:
    """SHA-256 (hex) of the manifest, the trajectory and every frame the log holds, each
    frame's stamp and file names with its files' bytes, sensor by sensor in id order.

    Two logs with the same name and priors but other images or scans differ here, so a
    checkpoint of one is never resumed for the other. The frames are those of ``log`` as
    it is (after :meth:`DriveLog.covered`, the ones a calibration uses)."""
    h = hashlib.sha256()

    def add_file(path: Path) -> None:
        with path.open("rb") as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)

    h.update(log.manifest.model_dump_json().encode())
    t = log.trajectory_samples
    for array in (t.t_us, t.translations, t.quats_wxyz):
        h.update(array.tobytes())
    for sid in sorted(log.frames):
        h.update(f"\0sensor {sid}\0".encode())
        folder = log.sensor_dir(sid)
        for frame in log.frames[sid]:
            h.update(f"{frame.t_us},{frame.path},{frame.mask or ''}\0".encode())
            add_file(folder / frame.path)
            if frame.mask is not None:
                add_file(folder / frame.mask)
    return h.hexdigest()
