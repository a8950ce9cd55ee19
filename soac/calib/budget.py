"""What a run's budget takes from the log rather than from the preset."""

from __future__ import annotations

import math

from soac.calib.config import CalibConfig
from soac.log.drivelog import DriveLog


def image_downscale(cfg: CalibConfig, log: DriveLog) -> int:
    """The config's ``downscale``, or where it is ``None`` the smallest whole factor that
    brings the reference camera's focal length to at most ``cfg.focal_px`` (pixels per
    radian): every camera of a log is downscaled alike, so the reference, which the others
    are registered against, sets it."""
    if cfg.downscale is not None:
        return cfg.downscale
    k = log.camera(log.reference).intrinsics
    return max(1, math.ceil(max(k.fx, k.fy) / cfg.focal_px - 1e-9))
