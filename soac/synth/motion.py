"""The synthetic vehicle's motion: a weaving drive with speed changes, or a straight one.

``curve`` varies both speed and heading, so time offsets and translations can be told
apart; ``straight`` drives at constant speed in a line, the paper's degenerate case
(Sec. 4.3) where they cannot.
"""

from __future__ import annotations

import math

import numpy as np

LANE_Y = -1.75


def body_motion(kind: str, t: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Body positions ``(N, 3)`` and yaw angles ``(N,)`` (radians) at times ``t`` (s, sorted).

    Integrated on a 1 ms grid so that speed and heading changes are smooth.
    """
    rng = np.random.default_rng(seed + 7919)
    grid = np.arange(t[0] - 0.5, t[-1] + 0.5, 1e-3)
    if kind == "straight":
        speed = np.full_like(grid, 9.0)
        yaw = np.zeros_like(grid)
    elif kind == "curve":
        v0 = rng.uniform(7.0, 9.0)
        amp = rng.uniform(2.0, 3.0)
        period = rng.uniform(3.5, 5.0)
        phase = rng.uniform(0, 2 * math.pi)
        speed = v0 + amp * np.sin(2 * math.pi * grid / period + phase)
        yaw_amp = math.radians(rng.uniform(6.0, 9.0))
        yaw_period = rng.uniform(3.0, 4.5)
        yaw = yaw_amp * np.sin(2 * math.pi * grid / yaw_period + rng.uniform(0, 2 * math.pi))
    else:
        raise ValueError(f"motion must be 'curve' or 'straight', got {kind!r}")
    dt = np.diff(grid, prepend=grid[0])
    x = np.cumsum(speed * np.cos(yaw) * dt)
    y = np.cumsum(speed * np.sin(yaw) * dt)
    i0 = np.searchsorted(grid, 0.0)
    x -= x[i0]
    y += LANE_Y - y[i0]
    pos = np.stack([np.interp(t, grid, x), np.interp(t, grid, y), np.zeros_like(t)], axis=-1)
    return pos, np.interp(t, grid, yaw)
