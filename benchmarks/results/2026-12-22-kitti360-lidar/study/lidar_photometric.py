"""LiDAR registration by the photometric consistency of its points across camera frames.

A LiDAR point placed by the right extrinsic is a point of a surface, and every camera frame
that sees it sees that surface's colour there. Placed by a wrong one it floats off the
surfaces, and the frames around its scan, which look at it from places a metre or more
apart, see different surfaces through it: their colours disagree. The loss is, per point,
the robust spread of its colours over the frames of each camera within a window of its scan
(every camera at its current estimate), averaged over a fixed sample of points, and
minimised over the LiDAR's extrinsic (and time offset, where the run learns it) by L-BFGS
from coarse images to fine ones.

This replaces registering the LiDAR through the cameras' NeRFs (the paper's Eq. 5 and 7;
``docs/optimizer.md`` says why): on a real drive a NeRF fitted to one forward-moving camera
has no usable geometry to register depth against, while the images themselves, at the
poses the trajectory gives, pin every direction but the one along the street, where the
parallax of side structures still does.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from soac.calib.dataset import load_camera
from soac.geometry.camera import Pinhole
from soac.geometry.se3 import invert, make_transform, rotvec_to_rotmat
from soac.geometry.trajectory import Trajectory
from soac.log.drivelog import UnusableLogError

if TYPE_CHECKING:
    from soac.calib.params import CalibrationModel
    from soac.calib.trainer import Calibrator

MIN_VIEWS = 3
"""A point counts where at least this many frames of one camera see it."""
CANDIDATES = 4
"""Points drawn per point kept: the kept ones are those the cameras see at the start."""
UNITS = float(os.environ.get("UNITS", "1"))
MIN_POINTS = 256
UNSEEN_COST = 1.0
"""What a point that leaves the images counts for: as much as views of unrelated patches
(a correlation of 0), so that moving points out of view, or onto sky, never pays."""
NCC_EPS = 1e-4
"""Keeps a flat patch's correlation near 0 (grey levels in [0, 1])."""
"""Fewer points in view than this is no registration."""


@dataclass(frozen=True)
class Views:
    """One camera's frames at one scale, stacked for a single batched lookup."""

    camera: str
    stack: torch.Tensor
    """``(1, 4, N * H, W)`` RGB and the mask's valid share, the N frames one above another."""
    T_cam_world: torch.Tensor
    """``(N, 4, 4)`` each frame's pose inverted (the camera's current estimate)."""
    pinhole: Pinhole
    """The camera at this scale (its distortion kept: the images are as logged)."""
    times: torch.Tensor
    """``(N,)`` capture times of the frames, reference clock, trajectory seconds."""

    @property
    def frames(self) -> int:
        return int(self.T_cam_world.shape[0])


def levels_for(fx: float, focal_px: tuple[float, ...]) -> list[int]:
    """Downscale factors, coarse to fine, that bring a camera of focal length ``fx`` to
    about each of ``focal_px`` pixels per radian (repeats dropped)."""
    out: list[int] = []
    for f in sorted(focal_px):
        d = max(1, round(fx / f))
        if d not in out:
            out.append(d)
    return out


def camera_views(cal: Calibrator, camera: str, downscale: int) -> Views:
    """``camera``'s frames at ``downscale``, posed by the run's current estimate."""
    data = load_camera(cal.log, camera, downscale, cal.device)
    n, h, w, _ = data.images.shape
    stack = torch.cat([data.images, data.valid[..., None].to(data.images.dtype)], dim=-1)
    stack = stack.permute(3, 0, 1, 2).reshape(1, 4, n * h, w)
    if os.environ.get("F64") == "1":
        stack = stack.double()
    full = Pinhole.from_sensor(cal.log.camera(camera))
    scaled = full.scaled(1.0 / downscale) if downscale > 1 else full
    pin = Pinhole(scaled.fx, scaled.fy, scaled.cx, scaled.cy, w, h, scaled.distortion)
    with torch.no_grad():
        T_world_cam = cal.calib.poses(camera, data.t_rel, detach=True).to(torch.float64)
        times = data.t_rel.to(torch.float64) + float(cal.calib.time_offset(camera))
    return Views(camera, stack, invert(T_world_cam), pin, times.to(cal.device))


def frame_windows(lidar_times: torch.Tensor, views: Views, each_side: int) -> torch.Tensor:
    """``(Nl, 2 * each_side + 1)`` indices of the camera frames around each LiDAR frame
    (nearest in time, then ``each_side`` on either side); ``-1`` past either end."""
    nearest = torch.searchsorted(views.times, lidar_times.to(views.times.dtype).contiguous())
    nearest = nearest.clamp(0, views.frames - 1)
    prev = (nearest - 1).clamp_min(0)
    closer = (views.times[prev] - lidar_times).abs() < (views.times[nearest] - lidar_times).abs()
    nearest = torch.where(closer, prev, nearest)
    lo, hi = (int(v) for v in os.environ.get("WIN", f"{-each_side},{each_side}").split(","))
    offsets = torch.arange(lo, hi + 1, device=nearest.device)
    idx = nearest[:, None] + offsets[None, :]
    return torch.where((idx >= 0) & (idx < views.frames), idx, torch.full_like(idx, -1))


def sample_patches(
    views: Views, windows: torch.Tensor, p_world: torch.Tensor, radius: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Grey patches ``(P, K, S)`` (``S = (2 radius + 1)²`` pixels around each projection)
    and validity ``(P, K)`` of world points ``(P, 3)`` in the frames ``windows`` ``(P, K)``
    (``-1``: none) of one camera; a patch counts where all of it is unmasked."""
    idx = windows.clamp_min(0)
    T = views.T_cam_world[idx]  # (P, K, 4, 4)
    p_cam = (T[..., :3, :3] @ p_world[:, None, :, None].to(T.dtype)).squeeze(-1) + T[..., :3, 3]
    uv, inside = views.pinhole.project(p_cam, min_depth=0.5)
    h, w = views.pinhole.height, views.pinhole.width
    r = torch.arange(-radius, radius + 1, device=uv.device, dtype=uv.dtype)
    du, dv = torch.meshgrid(r, r, indexing="xy")
    u = (uv[..., 0, None] + du.reshape(-1)).clamp(0, w - 1)
    v = (uv[..., 1, None] + dv.reshape(-1)).clamp(0, h - 1) + (idx * h)[..., None]
    grid = torch.stack([u / (w - 1) * 2 - 1, v / (views.frames * h - 1) * 2 - 1], dim=-1)
    got = F.grid_sample(
        views.stack, grid.view(1, -1, 1, 2).to(views.stack.dtype), align_corners=True
    )[0, :, :, 0].T.reshape(*u.shape, 4)
    ok = inside & (windows >= 0) & (got[..., 3] > 0.999).all(-1)
    return got[..., :3].mean(-1), ok


class Consistency:
    """The photometric consistency of a fixed sample of LiDAR points.

    Args:
        points: ``(P, 3)`` in the LiDAR frame.
        frame: ``(P,)`` the LiDAR frame of each point.
        windows: per camera ``(Nl, K)`` frame indices (:func:`frame_windows`).
        views: the cameras at one scale.
        scale: Cauchy scale on the squared RGB distance to a point's mean colour.
    """

    def __init__(
        self,
        points: torch.Tensor,
        frame: torch.Tensor,
        windows: list[torch.Tensor],
        views: list[Views],
        scale: float,
    ) -> None:
        if points.ndim != 2 or points.shape[1] != 3 or frame.shape != points.shape[:1]:
            raise ValueError(f"Consistency: points {points.shape} and frame {frame.shape}")
        self.points, self.frame, self.views, self.scale = points, frame, views, scale
        self.radius = int(os.environ.get("RAD", "1"))
        self.windows = [w[frame] for w in windows]
        self.fallback: torch.Tensor | None = None
        """Per point, what it counts for where no camera sees it (:meth:`anchor`)."""

    def entries(
        self, T_world_lidar: torch.Tensor, seen: list[torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        """Robust squared residuals ``(P, V)`` (0 where unseen), each point's count of the
        views that count ``(P,)``, and per camera which views see each point ``(P, K)``,
        with the LiDAR frames posed by ``T_world_lidar`` ``(Nl, 4, 4)``; ``seen`` fixes
        those views instead (a probe's finite differences must not flip them)."""
        T = T_world_lidar[self.frame]
        p = (T[:, :3, :3] @ self.points[..., None].to(T.dtype)).squeeze(-1) + T[:, :3, 3]
        rho, counts = [], torch.zeros(p.shape[0], dtype=p.dtype, device=p.device)
        oks = []
        for c, (views, windows) in enumerate(zip(self.views, self.windows, strict=True)):
            patch, ok = sample_patches(views, windows, p, self.radius)
            ok = ok if seen is None else seen[c]
            oks.append(ok)
            okf = ok.to(patch.dtype)
            n = okf.sum(1)
            enough = (n >= MIN_VIEWS).to(patch.dtype)
            # Zero-mean, normalised cross-correlation of each view's patch with the views'
            # mean patch: 1 where they agree, about 0 on unrelated or textureless patches.
            mean = (patch * okf[..., None]).sum(1) / n.clamp_min(1)[:, None]
            a = patch - patch.mean(-1, keepdim=True)
            b = (mean - mean.mean(-1, keepdim=True))[:, None]
            ncc = (a * b).sum(-1) / (a.pow(2).sum(-1) * b.pow(2).sum(-1) + NCC_EPS**2).sqrt()
            rho.append((1.0 - ncc) * okf * enough[:, None])
            counts = counts + n * enough
        return torch.cat(rho, dim=1), counts, oks

    def loss(self, T_world_lidar: torch.Tensor) -> torch.Tensor:
        """Mean over the points of their mean robust residual; a point no camera sees
        (enough) counts with its value at :meth:`anchor`'s pose (none anchored: left out),
        so that no move gains by taking points out of the images."""
        rho, counts, _ = self.entries(T_world_lidar)
        used = counts > 0
        per_point = rho.sum(1) / counts.clamp_min(1)
        if self.fallback is None:
            return (per_point * used).sum() / used.sum().clamp_min(1)
        return torch.where(used, per_point, self.fallback).mean()

    def anchor(self, T_world_lidar: torch.Tensor) -> None:
        """Keep only the points seen (enough) with the LiDAR posed so, and their values
        there as what they count for wherever they are not seen."""
        with torch.no_grad():
            rho, counts, _ = self.entries(T_world_lidar)
            used = counts > 0
            keep = torch.nonzero(used)[:, 0]
            self.points, self.frame = self.points[keep], self.frame[keep]
            self.windows = [w[keep] for w in self.windows]
            self.fallback = torch.full_like(keep, UNSEEN_COST, dtype=rho.dtype)

    def used(self, T_world_lidar: torch.Tensor) -> torch.Tensor:
        """``(P,)`` whether some camera sees each point (enough) with the LiDAR posed so."""
        return self.entries(T_world_lidar)[1] > 0

    def residuals(
        self, T_world_lidar: torch.Tensor, seen: list[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """``(P * V,)`` residuals: their squares summed are the loss times the points used
        (each point's weighed by its views); 0 where a view does not count."""
        rho, counts, _ = self.entries(T_world_lidar, seen)
        used = (counts > 0).sum().clamp_min(1)
        w = (1.0 / (counts.clamp_min(1) * used)).sqrt()[:, None]
        return (torch.where(rho > 0, rho, torch.zeros_like(rho)).sqrt() * w).reshape(-1)

    def seen_at(self, T_world_lidar: torch.Tensor) -> list[torch.Tensor]:
        """Per camera the views that see each point with the LiDAR posed so."""
        return self.entries(T_world_lidar)[2]

    def clusters(self) -> torch.Tensor:
        """``(P * V,)`` the LiDAR frame of each residual."""
        v = sum(w.shape[1] for w in self.windows)
        return self.frame[:, None].expand(-1, v).reshape(-1)


@dataclass(frozen=True)
class PhotometricResult:
    lidar: str
    levels: list[int]
    """Downscale factors registered at, coarse to fine."""
    loss_before: float
    loss_after: float
    """The loss at the finest level, at the start and at the end."""
    points: int


def draw_points(cal: Calibrator, lid: str, count: int, gen: torch.Generator) -> torch.Tensor:
    """Indices of ``count`` LiDAR points (of all frames) within ``photometric_max_range_m``,
    drawn with ``gen``: a far point moves little in the images whatever the extrinsic, and
    sky and distant facades agree in every frame, a minimum a loss over seen points alone
    could rotate the cloud into."""
    r = cal.lidars[lid].ranges
    near = torch.nonzero((r <= cal.cfg.photometric_max_range_m) & (r > float(os.environ.get("RMIN", "0"))))[:, 0]
    if near.numel() == 0:
        raise UnusableLogError(
            f"LiDAR {lid!r}: no point within {cal.cfg.photometric_max_range_m:g} m"
        )
    pick = torch.randint(near.numel(), (count,), generator=gen).to(near.device)
    return near[pick]


def build_consistency(
    cal: Calibrator, lid: str, sample: torch.Tensor, downscale: int
) -> Consistency:
    """The consistency of LiDAR ``lid``'s points ``sample`` over every camera's frames at
    ``downscale``, the cameras posed by their current estimates."""
    cfg = cal.cfg
    lidar = cal.lidars[lid]
    views = [camera_views(cal, cid, downscale) for cid in cal.cameras]
    with torch.no_grad():
        times = lidar.t_rel.to(torch.float64) + float(cal.calib.time_offset(lid))
    windows = [frame_windows(times, v, cfg.photometric_window_frames) for v in views]
    return Consistency(
        lidar.points[sample], lidar.frame[sample], windows, views, cfg.photometric_scale
    )


def register_photometric(cal: Calibrator, lid: str) -> PhotometricResult:
    """Register LiDAR ``lid`` by photometric consistency, every camera at its estimate:
    L-BFGS over a correction of its estimate at each level of ``cfg.photometric_focal_px``,
    coarse to fine, on one fixed sample of ``cfg.photometric_points`` points. The time
    offset moves only where the run learns it.

    Solved in float64 on a trajectory of its own: the loss changes by parts in 10⁴ over the
    last centimetres, which L-BFGS's line search cannot resolve in float32."""
    cfg = cal.cfg
    calib: CalibrationModel = cal.calib
    lidar = cal.lidars[lid]
    gen = torch.Generator().manual_seed(cfg.seed + 31337)
    sample = draw_points(cal, lid, CANDIDATES * cfg.photometric_points, gen)
    fx = min(cal.log.camera(cid).intrinsics.fx for cid in cal.cameras)
    levels = levels_for(fx, cfg.photometric_focal_px)
    s = cal.log.trajectory_samples
    trajectory = Trajectory(
        s.t_us, s.translations, s.quats_wxyz, dtype=torch.float64, device=cal.device
    )
    with torch.no_grad():
        T0 = calib.extrinsic(lid).detach().to(torch.float64)
        d0 = float(calib.time_offset(lid))
    t_rel = lidar.t_rel.to(torch.float64)
    f64 = {"dtype": torch.float64, "device": cal.device}
    rot = torch.zeros(3, **f64, requires_grad=True)
    shift = torch.zeros(3, **f64, requires_grad=True)
    late = torch.zeros(1, **f64, requires_grad=calib.learns_time(lid))
    params = [rot, shift, late] if calib.learns_time(lid) else [rot, shift]

    def extrinsic() -> torch.Tensor:
        # In degrees, centimetres and milliseconds: L-BFGS's first step is about one unit
        # long, which in radians and metres throws the cloud out of every basin.
        R = rotvec_to_rotmat(rot * (math.pi / 180 * UNITS + (1 - UNITS))) @ T0[:3, :3]
        return make_transform(R, T0[:3, 3] + shift * (0.01 * UNITS + (1 - UNITS)))

    def poses() -> torch.Tensor:
        return trajectory(t_rel + d0 + 1e-3 * late) @ extrinsic()

    with torch.no_grad():
        seen = build_consistency(cal, lid, sample, levels[0]).used(poses())
    if os.environ.get("PRESEL", "1") == "1":
        sample = sample[seen][: cfg.photometric_points]
    else:
        sample = sample[: cfg.photometric_points]
    if int(seen.sum()) < MIN_POINTS:
        raise UnusableLogError(
            f"LiDAR {lid!r}: {sample.numel()} of its points are in view of the cameras at its "
            f"prior; photometric registration needs {MIN_POINTS}"
        )
    # The cameras stay where they are: every scale's objective can be built now.
    objectives = [build_consistency(cal, lid, sample, level) for level in levels]
    with torch.no_grad():
        before = float(objectives[-1].loss(poses()))
    after = math.nan
    if os.environ.get("GRID"):
        import copy
        coarse = copy.copy(objectives[0])
        coarse.fallback = torch.full((coarse.points.shape[0],), UNSEEN_COST, dtype=torch.float64, device=cal.device)
        step = float(os.environ["GRID"])
        vals = torch.tensor([-2, -1, 0, 1, 2], dtype=torch.float64) * step
        best = []
        with torch.no_grad():
            for a in vals:
                for b in vals:
                    for c in vals:
                        rot.copy_(torch.tensor([a, b, c]) * (1 if UNITS == 1 else math.pi / 180))
                        best.append((float(coarse.loss(poses())), rot.detach().clone()))
        best.sort(key=lambda x: x[0])
        ends = []
        for l0, r0 in best[:3]:
            with torch.no_grad():
                rot.copy_(r0); shift.zero_()
            o = copy.copy(objectives[0]); o.anchor(poses().detach())
            opt = torch.optim.LBFGS(params, lr=1.0, max_iter=cfg.photometric_iterations, line_search_fn="strong_wolfe", tolerance_grad=1e-10, tolerance_change=1e-12)
            def cl(o=o, opt=opt):
                opt.zero_grad(); l = o.loss(poses()); l.backward(); return l
            with torch.enable_grad():
                opt.step(cl)
            with torch.no_grad():
                ends.append((float(coarse.loss(poses())), rot.detach().clone(), shift.detach().clone()))
            print("grid start", l0, "end", ends[-1][0], flush=True)
        ends.sort(key=lambda x: x[0])
        with torch.no_grad():
            rot.copy_(ends[0][1]); shift.copy_(ends[0][2])
    stages = [(objectives[0], [rot])] if os.environ.get("ROTFIRST") == "1" else []
    stages += [(o, params) for o in objectives]
    for objective, group in stages:
        if os.environ.get("ANCHOR", "1") == "1":
            objective.anchor(poses().detach())
        opt = torch.optim.LBFGS(
            group,
            lr=1.0,
            max_iter=cfg.photometric_iterations,
            line_search_fn="strong_wolfe",
            tolerance_grad=1e-10,
            tolerance_change=1e-12,
        )

        def closure(
            objective: Consistency = objective, opt: torch.optim.LBFGS = opt
        ) -> torch.Tensor:
            opt.zero_grad(set_to_none=True)
            loss = objective.loss(poses())
            loss.backward()
            return loss

        with torch.enable_grad():
            opt.step(closure)
        with torch.no_grad():
            after = float(objective.loss(poses()))
    with torch.no_grad():
        T = extrinsic()
        calib.set_rotation(lid, T[:3, :3])
        calib.set_translation(lid, T[:3, 3])
        calib.set_time_offset(lid, d0 + 1e-3 * float(late))
    return PhotometricResult(lid, levels, before, after, int(sample.shape[0]))
