"""Ray casting against the street's boxes and ground plane.

Camera rays share one origin, so each box is tested only against the pixels inside its
projected screen rectangle (the box clipped to the near plane, then projected): a few
box-rectangles per pixel instead of every box for every pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from soac.geometry.camera import Pinhole
from soac.synth.scene import GROUND_EXTENT, Scene

NEAR = 0.05
_EDGES = torch.tensor(
    [
        [0, 1],
        [2, 3],
        [4, 5],
        [6, 7],
        [0, 2],
        [1, 3],
        [4, 6],
        [5, 7],
        [0, 4],
        [1, 5],
        [2, 6],
        [3, 7],
    ]
)


@dataclass
class Hits:
    """Per-ray result: ``t`` along the (unnormalised) direction, ``box`` (-1 ground, -2 sky)."""

    t: torch.Tensor
    box: torch.Tensor
    point: torch.Tensor
    """``(..., 3)`` world hit points (undefined for sky)."""
    axis: torch.Tensor
    """Axis of the hit face's normal (0, 1, 2)."""
    normal_sign: torch.Tensor
    """+1 or -1 along ``axis``."""


def _slab(
    o: torch.Tensor, inv_d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    t1 = (lo - o) * inv_d
    t2 = (hi - o) * inv_d
    return torch.minimum(t1, t2).amax(-1), torch.maximum(t1, t2).amin(-1)


def _safe_inverse(d: torch.Tensor) -> torch.Tensor:
    tiny = torch.where(d >= 0, torch.full_like(d, 1e-12), torch.full_like(d, -1e-12))
    return 1.0 / torch.where(d.abs() < 1e-12, tiny, d)


def _corners(lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """``(M, 8, 3)`` corners; bit k of the corner index picks hi on axis k."""
    idx = torch.arange(8)
    sel = torch.stack([(idx >> k) & 1 for k in range(3)], dim=-1).bool()
    return torch.where(sel, hi[:, None, :], lo[:, None, :])


def screen_rects(
    lo: torch.Tensor, hi: torch.Tensor, R_cw: torch.Tensor, o: torch.Tensor, cam: Pinhole
) -> torch.Tensor:
    """``(M, 4)`` int pixel rectangles ``[u0, u1, v0, v1)`` that cover each box (empty: u0>=u1)."""
    pc = (_corners(lo, hi) - o) @ R_cw.T
    za = pc[:, _EDGES[:, 0], 2]
    zb = pc[:, _EDGES[:, 1], 2]
    s = ((NEAR - za) / (zb - za)).clamp(0, 1)
    crossing = (za - NEAR) * (zb - NEAR) < 0
    edge_pts = pc[:, _EDGES[:, 0]] + s[..., None] * (pc[:, _EDGES[:, 1]] - pc[:, _EDGES[:, 0]])
    pts = torch.cat([pc, edge_pts], dim=1)
    valid = torch.cat([pc[..., 2] >= NEAR, crossing], dim=1)
    z = pts[..., 2].clamp_min(NEAR)
    u = cam.fx * pts[..., 0] / z + cam.cx
    v = cam.fy * pts[..., 1] / z + cam.cy
    big = torch.tensor(1e9)
    u0 = torch.where(valid, u, big).amin(1)
    u1 = torch.where(valid, u, -big).amax(1)
    v0 = torch.where(valid, v, big).amin(1)
    v1 = torch.where(valid, v, -big).amax(1)
    rect = torch.stack(
        [
            torch.floor(u0 + 0.5).clamp(0, cam.width),
            torch.ceil(u1 + 0.5).clamp(0, cam.width),
            torch.floor(v0 + 0.5).clamp(0, cam.height),
            torch.ceil(v1 + 0.5).clamp(0, cam.height),
        ],
        dim=-1,
    ).to(torch.int64)
    rect[~valid.any(1)] = 0
    return rect


def _finish(
    o: torch.Tensor,
    d: torch.Tensor,
    t: torch.Tensor,
    box: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
) -> Hits:
    """Add the ground plane and sky, then the hit points and face normals."""
    dz = d[..., 2]
    oz = o[..., 2] if o.dim() > 1 else o[2]
    t_ground = torch.where(dz < -1e-9, -oz / dz.clamp(max=-1e-9), torch.full_like(dz, torch.inf))
    point_g = o + t_ground[..., None] * d
    horiz = (point_g[..., :2] - o[..., :2]).norm(dim=-1)
    ground = (t_ground < t) & (horiz < GROUND_EXTENT)
    t = torch.where(ground, t_ground, t)
    box = torch.where(ground, torch.full_like(box, -1), box)
    box = torch.where(torch.isinf(t), torch.full_like(box, -2), box)
    point = o + torch.where(torch.isinf(t), torch.zeros_like(t), t)[..., None] * d
    axis = torch.full_like(box, 2)
    sign = torch.ones_like(box)
    on_box = box >= 0
    if bool(on_box.any()):
        bi = box[on_box]
        p = point[on_box]
        blo, bhi = lo[bi], hi[bi]
        dist_lo = (p - blo).abs()
        dist_hi = (p - bhi).abs()
        dmin = torch.minimum(dist_lo, dist_hi)
        ax = dmin.argmin(-1)
        use_hi = torch.gather(dist_hi < dist_lo, 1, ax[:, None]).squeeze(1)
        axis[on_box] = ax
        sign[on_box] = torch.where(use_hi, 1, -1)
    return Hits(t=t, box=box, point=point, axis=axis, normal_sign=sign)


def cast_camera(
    scene: Scene, t_s: float, R_wc: torch.Tensor, o: torch.Tensor, cam: Pinhole
) -> Hits:
    """Cast one ray per pixel of ``cam`` posed at ``(R_wc, o)``; ``t`` is the z-depth."""
    lo, hi = scene.at(t_s)
    d_cam = cam.directions(cam.pixel_grid())
    d = d_cam @ R_wc.T
    inv_d = _safe_inverse(d)
    depth = torch.full(d.shape[:2], torch.inf)
    box = torch.full(d.shape[:2], -2, dtype=torch.int64)
    rects = screen_rects(lo, hi, R_wc.T, o, cam)
    for i in torch.nonzero((rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2])).flatten():
        u0, u1, v0, v1 = rects[i].tolist()
        sub = inv_d[v0:v1, u0:u1]
        tmin, tmax = _slab(o, sub, lo[i], hi[i])
        cur = depth[v0:v1, u0:u1]
        hit = (tmax >= tmin) & (tmin > NEAR) & (tmin < cur)
        cur[hit] = tmin[hit]
        box[v0:v1, u0:u1][hit] = i
    return _finish(o, d, depth, box, lo, hi)


def cast_rays(scene: Scene, t_s: float, o: torch.Tensor, d: torch.Tensor, max_range: float) -> Hits:
    """Cast ``(N, 3)`` rays from one origin ``o`` against every box within ``max_range``."""
    lo, hi = scene.at(t_s)
    closest = torch.maximum(torch.maximum(lo - o, o - hi), torch.zeros_like(lo)).norm(dim=-1)
    inv_d = _safe_inverse(d)
    t = torch.full(d.shape[:1], torch.inf)
    box = torch.full(d.shape[:1], -2, dtype=torch.int64)
    for i in torch.nonzero(closest < max_range).flatten():
        tmin, tmax = _slab(o, inv_d, lo[i], hi[i])
        hit = (tmax >= tmin) & (tmin > NEAR) & (tmin < t)
        t = torch.where(hit, tmin, t)
        box = torch.where(hit, i, box)
    return _finish(o, d, t, box, lo, hi)
