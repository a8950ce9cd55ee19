"""Materials and lighting of the synthetic street: albedo textures, Lambertian sun, sky.

Every texture is a function of the hit point's surface coordinates in metres, with detail at
several scales (windows and floors, tiles, noise down to a few centimetres), so photometric
registration has something to hold on to at any image size.
"""

from __future__ import annotations

import torch

from soac.synth.noise import fbm, hash2
from soac.synth.raycast import Hits
from soac.synth.scene import Kind, Scene

SUN = torch.nn.functional.normalize(torch.tensor([0.35, 0.55, 0.75]), dim=0)


def _face_uv(p: torch.Tensor, axis: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Surface coordinates: (horizontal, vertical) on walls, (x, y) on horizontal faces."""
    u = torch.where(axis == 0, p[:, 1], p[:, 0])
    v = torch.where(axis == 2, p[:, 1], p[:, 2])
    return u, v


def _road(p: torch.Tensor) -> torch.Tensor:
    x, y = p[:, 0], p[:, 1]
    n = fbm(x, y, 11, (3.0, 0.7, 0.15, 0.04))
    grey = 0.22 + 0.22 * n
    patch = fbm(x, y, 12, (9.0,)) > 0.72
    grey = torch.where(patch, grey * 0.75, grey)
    dash = torch.remainder(x, 6.0) < 3.0
    centre = (y.abs() < 0.08) & dash
    lanes = ((y - 3.5).abs() < 0.07) | ((y + 3.5).abs() < 0.07)
    lanes = lanes & (torch.remainder(x + 1.5, 9.0) < 4.5)
    edges = (y.abs() - 6.6).abs() < 0.08
    cross = ((x - 35.0).abs() < 2.0) & (torch.remainder(y, 1.2) < 0.6) & (y.abs() < 6.4)
    paint = centre | lanes | edges | cross
    grey = torch.where(paint, 0.82 + 0.08 * n, grey)
    return grey[:, None].expand(-1, 3) * torch.tensor([1.0, 1.0, 1.02])


def _sidewalk(p: torch.Tensor, axis: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
    u, v = _face_uv(p, axis)
    n = fbm(u, v, 21, (1.5, 0.3, 0.05))
    grout = (torch.remainder(u, 0.6) < 0.03) | (torch.remainder(v, 0.6) < 0.03)
    shade = torch.where(grout & (axis == 2), 0.7, 0.85 + 0.25 * n)
    curb = axis != 2
    shade = torch.where(curb, 0.75 + 0.2 * n, shade)
    return base * shade[:, None]


def _facade(
    p: torch.Tensor, axis: torch.Tensor, base: torch.Tensor, seed: torch.Tensor
) -> torch.Tensor:
    u, v = _face_uv(p, axis)
    wall = 0.78 + 0.3 * fbm(u, v, seed, (4.0, 1.1, 0.25, 0.06))
    bricks = torch.remainder(v, 0.3) < 0.025
    wall = torch.where(bricks, wall * 0.88, wall)
    spacing = 2.2 + (seed % 7).to(torch.float32) * 0.15
    offset = (seed % 13).to(torch.float32) * 0.3
    cu = torch.remainder(u + offset, spacing) / spacing
    col = torch.floor((u + offset) / spacing).to(torch.int64)
    floor_h = 3.0
    cv = torch.remainder(v, floor_h) / floor_h
    row = torch.floor(v / floor_h).to(torch.int64)
    upper = v > 3.6
    win = upper & (cu > 0.25) & (cu < 0.75) & (cv > 0.28) & (cv < 0.82)
    frame = upper & (cu > 0.2) & (cu < 0.8) & (cv > 0.22) & (cv < 0.88) & ~win
    shop = (v > 0.4) & (v < 2.8) & (cu > 0.08) & (cu < 0.92)
    lit = hash2(col, row, seed)
    glass = torch.stack([0.10 + 0.25 * lit, 0.13 + 0.25 * lit, 0.18 + 0.28 * lit], dim=-1)
    glass = glass * (0.8 + 0.4 * fbm(u, v, seed + 5, (0.5, 0.12))[:, None])
    rgb = base * wall[:, None]
    rgb = torch.where(frame[:, None], torch.full_like(rgb, 0.85), rgb)
    rgb = torch.where((win | shop)[:, None], glass, rgb)
    roof = axis == 2
    rgb = torch.where(
        roof[:, None], (0.3 + 0.2 * fbm(u, v, seed, (1.0, 0.2)))[:, None].expand(-1, 3), rgb
    )
    return rgb


def _car(
    p: torch.Tensor, axis: torch.Tensor, base: torch.Tensor, seed: torch.Tensor, glass: bool
) -> torch.Tensor:
    u, v = _face_uv(p, axis)
    n = fbm(u, v, seed, (0.6, 0.1))
    if glass:
        return base * (0.8 + 0.6 * n)[:, None]
    stripe = (v > 0.55) & (v < 0.6)
    shade = torch.where(stripe, 0.6, 0.85 + 0.25 * n)
    return base * shade[:, None]


def sky(d: torch.Tensor) -> torch.Tensor:
    """Sky colour of world directions ``(N, 3)``: a gradient with clouds, at infinity."""
    dn = torch.nn.functional.normalize(d, dim=-1)
    elev = dn[:, 2].clamp(0, 1)
    horizon = torch.tensor([0.86, 0.89, 0.93])
    zenith = torch.tensor([0.36, 0.55, 0.86])
    base = horizon + (zenith - horizon) * elev.sqrt()[:, None]
    k = 1.0 / (dn[:, 2].clamp_min(0.05))
    clouds = fbm(dn[:, 0] * k * 3, dn[:, 1] * k * 3, 99, (4.0, 1.5, 0.5))
    c = ((clouds - 0.5) * 2.5).clamp(0, 1)[:, None]
    return base * (1 - c) + torch.tensor([0.97, 0.97, 0.98]) * c


def albedo(scene: Scene, hits: Hits) -> torch.Tensor:
    """``(N, 3)`` surface colour of flat hits (sky rows are left at zero)."""
    box = hits.box.reshape(-1)
    p = hits.point.reshape(-1, 3)
    axis = hits.axis.reshape(-1)
    out = torch.zeros(box.shape[0], 3)
    ground = box == -1
    if bool(ground.any()):
        out[ground] = _road(p[ground])
    solid = box >= 0
    kind = torch.full_like(box, -1)
    kind[solid] = scene.kind[box[solid]]
    for k in (Kind.SIDEWALK, Kind.FACADE, Kind.CAR_BODY, Kind.CAR_GLASS, Kind.POLE):
        sel = kind == int(k)
        if not bool(sel.any()):
            continue
        bi = box[sel]
        base = scene.color[bi]
        if k == Kind.SIDEWALK:
            out[sel] = _sidewalk(p[sel], axis[sel], base)
        elif k == Kind.FACADE:
            out[sel] = _facade(p[sel], axis[sel], base, scene.seed[bi])
        elif k in (Kind.CAR_BODY, Kind.CAR_GLASS):
            out[sel] = _car(p[sel], axis[sel], base, scene.seed[bi], k == Kind.CAR_GLASS)
        else:
            u, v = _face_uv(p[sel], axis[sel])
            out[sel] = base * (0.85 + 0.3 * fbm(u, v, scene.seed[bi], (0.5, 0.08)))[:, None]
    return out.clamp(0, 1)


def shade(scene: Scene, hits: Hits, d: torch.Tensor) -> torch.Tensor:
    """``(N, 3)`` linear RGB in [0, 1] of every ray: Lambertian sun plus ambient, or sky."""
    a = albedo(scene, hits)
    axis = hits.axis.reshape(-1)
    sign = hits.normal_sign.reshape(-1).to(torch.float32)
    lambert = (SUN[axis] * sign).clamp_min(0)
    rgb = a * (0.5 + 0.5 * lambert)[:, None]
    is_sky = hits.box.reshape(-1) == -2
    if bool(is_sky.any()):
        rgb[is_sky] = sky(d.reshape(-1, 3)[is_sky])
    return rgb.clamp(0, 1)
