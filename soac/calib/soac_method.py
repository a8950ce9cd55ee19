"""SOAC (Sec. 3): one NeRF per camera, alternating scene training and registration.

Each mini-batch first trains every camera's NeRF on that camera's own patches and on the
LiDAR rays that fall in its seen space, while the LiDAR calibration learns from the depth
loss (Eq. 2, 3, 5); then the same mini-batch registers each non-reference camera against
every NeRF but its own, and each LiDAR against every NeRF, moving only the calibration
(Eq. 4, 6, 7). Visibility grids keep registration to space a NeRF was trained on; NeRFs of
cameras with little overlap join registration late. With ``lidar_nerfs="unshared"`` the
LiDARs train, and are registered against, only the NeRFs no camera registers against; with
``lidar_teaches`` off they train none and are only registered, by ``surface`` (whether their
points fall on the NeRFs' surfaces) where ``lidar_registration_loss`` says so. With
``w_lidar_scan`` a LiDAR's registration also asks its own scans to agree with each other
(:mod:`soac.calib.scan_match`), which fixes what the NeRFs leave loose: its position along
the street and its time offset. With ``hop_fraction`` each camera is, once, registered again
from starts around its estimate and moved where one ends clearly better
(:mod:`soac.calib.multistart`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from soac.calib.dataset import LidarBatch, PatchBatch, lidar_rays, sample_lidar, sample_patches
from soac.calib.draw_process import DrawProcess
from soac.calib.frozen_registration import draws_needed
from soac.calib.multistart import multistart
from soac.calib.probes import Target
from soac.calib.progress import StopCallback
from soac.calib.reference_draws import DrawInputs, draw_seeds
from soac.calib.trainer import Calibrator
from soac.calib.visibility import VisibilityGrid
from soac.nerf import losses
from soac.nerf.renderer import VolumeRenderer, guide_half_width, surface_width

MIN_LIDAR_RAYS = 8
"""A LiDAR's term through a NeRF counts only where at least this many of its rays end in
the NeRF's seen space."""


@dataclass(frozen=True)
class Registration:
    """One sensor's registration loss on a batch, a camera's or a LiDAR's."""

    loss: torch.Tensor
    """Scalar loss summed over the NeRFs registered against (and a LiDAR's scans' term)."""
    terms: dict[str, torch.Tensor]
    """Each term's value by name (``reg/{sensor}@{nerf}``: a camera's photometric L2, a
    LiDAR's NeRF term; ``scan/{lidar}``), detached on the device."""
    rays: torch.Tensor | int
    """Rays the NeRF terms counted, those that crossed seen space: a 0-d tensor on the
    device (reading it is the caller's host sync); 0: no NeRF term has data."""


class SoacCalibrator(Calibrator):
    method = "soac"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.renderers = {cid: self.make_renderer() for cid in self.cameras}
        self.grids = {
            cid: VisibilityGrid(self.cfg.visibility_resolution, self.device) for cid in self.cameras
        }
        # Fixed at the priors, like the overlaps they come from.
        self.camera_nerfs = {
            cid: [
                n
                for n in self.cameras
                if n != cid and self.pair_overlap[(cid, n)] >= self.cfg.min_pair_overlap
            ]
            for cid in self.cameras
        }
        """Per camera, the NeRFs it is registered against."""
        self.lidar_nerfs = self._lidar_nerfs()
        self.trained_nerfs = self._trained_nerfs()
        """The NeRFs the scene step trains (``cfg.train_idle_nerfs``)."""
        self.field_opt = self.field_optimizer([self.renderers[n] for n in self.trained_nerfs])

    def _lidar_nerfs(self) -> list[str]:
        """The NeRFs the LiDARs train and are registered against (``cfg.lidar_nerfs``)."""
        if self.cfg.lidar_nerfs == "all":
            return list(self.cameras)
        if self.cfg.lidar_nerfs == "reference":
            return [self.reference]
        shared = {
            n for cid, nerfs in self.camera_nerfs.items() if cid != self.reference for n in nerfs
        }
        return [n for n in self.cameras if n not in shared] or list(self.cameras)

    def _trained_nerfs(self) -> list[str]:
        """Every NeRF, or (``train_idle_nerfs`` off) those some sensor is registered
        against: the reference's, any other camera's, and the LiDARs'."""
        if self.cfg.train_idle_nerfs:
            return list(self.cameras)
        used = {self.reference, *self.lidar_nerfs}
        for cid, nerfs in self.camera_nerfs.items():
            if cid != self.reference:
                used.update(nerfs)
        return [n for n in self.cameras if n in used]

    def field_optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.field_opt]

    def all_renderers(self) -> list[VolumeRenderer]:
        return list(self.renderers.values())

    def field_state(self) -> dict[str, Any]:
        return {
            "renderers": {k: r.state_dict() for k, r in self.renderers.items()},
            "opt": self.field_opt.state_dict(),
            "grids": {k: g.state() for k, g in self.grids.items()},
        }

    def load_field_state(self, state: dict[str, Any]) -> None:
        for k, r in self.renderers.items():
            r.load_state_dict(state["renderers"][k])
        self.field_opt.load_state_dict(state["opt"])
        for k, g in self.grids.items():
            g.load(state["grids"][k])

    def registration_targets(self, sensor_id: str) -> list[Target]:
        if sensor_id in self.lidars:
            return [Target(n, self.renderers[n], self.grids[n]) for n in self.lidar_nerfs]
        return [Target(n, self.renderers[n], self.grids[n]) for n in self.camera_nerfs[sensor_id]]

    def self_trained(self, sensor_id: str) -> bool:
        # A LiDAR that teaches (Eq. 5) is checked against NeRFs it taught; cameras, and
        # LiDARs that only register, against NeRFs other cameras built.
        return sensor_id in self.lidars and self.cfg.lidar_teaches

    def lidar_check(self) -> tuple[str, bool]:
        return self.cfg.lidar_registration_loss, self.cfg.lidar_seen_only

    def own_target(self, camera_id: str) -> Target | None:
        if camera_id not in self.trained_nerfs:
            return None  # never trained: no floor to compare with
        return Target(camera_id, self.renderers[camera_id], self.grids[camera_id])

    def _set_fields_trainable(self, on: bool) -> None:
        for r in self.renderers.values():
            r.requires_grad_(on)

    def _lidar_through(
        self,
        renderer: VolumeRenderer,
        grid: VisibilityGrid,
        lid: str,
        batch: Any,
        detach_pose: bool,
        depth_weight: float,
        los_weight: float = 0.0,
        register: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The LiDAR's loss through one NeRF: teaching it (Eq. 5) by depth or, with
        ``register``, registering against it (Eq. 7) as :meth:`lidar_check` says; over the
        rays that end in its seen space, and zero where fewer than :data:`MIN_LIDAR_RAYS`
        do; and how many rays it counted (0-d, 0 where it is zero). Every ray is rendered
        and those outside masked, so that nothing is read back to the host."""
        kind, seen_only = self.lidar_check() if register else ("depth", False)
        poses = self.calib.poses(lid, self.lidars[lid].t_rel, detach=detach_pose)
        o, d, rng, end = lidar_rays(poses, batch)
        keep = grid.query(self.box.contract(end.detach()))
        out = renderer(
            o,
            d,
            train=True,
            interlevel=not register,
            guide_m=rng,
            seen=grid.query if seen_only else None,
            ray_mask=keep,
        )
        if kind == "depth":
            fit = losses.depth_l1(out.depth, rng, mask=keep)
        else:
            width = surface_width(rng)
            fit = losses.surface_miss(out.weights, out.distances, rng, width, mask=keep)
        # Without ``interlevel`` (registration) the renderer's proposal loss is zero.
        loss = depth_weight * fit + self.cfg.w_interlevel * out.interlevel
        if los_weight > 0:
            margin = guide_half_width(rng)
            los = losses.line_of_sight(out.weights, out.distances, rng, margin, mask=keep)
            loss = loss + los_weight * los
        counted = keep.sum()
        enough = counted >= MIN_LIDAR_RAYS
        return loss * enough.to(loss.dtype), counted * enough

    def lidar_registration(
        self,
        lid: str,
        batch: LidarBatch,
        usable: list[str],
        gen: torch.Generator,
        with_scans: bool = True,
    ) -> Registration | None:
        """LiDAR ``lid``'s registration loss (Eq. 7) on ``batch`` through each of its NeRFs
        among ``usable``, plus (``with_scans``) its scans' consistency (partners drawn from
        ``gen``); the gradient reaches only its calibration while the fields are frozen.
        ``None`` where it has no term at all."""
        total: torch.Tensor | None = None
        terms: dict[str, torch.Tensor] = {}
        rays: torch.Tensor | int = 0
        for nid in self.lidar_nerfs:
            if nid not in usable:
                continue
            ld, counted = self._lidar_through(
                self.renderers[nid],
                self.grids[nid],
                lid,
                batch,
                detach_pose=False,
                depth_weight=self.cfg.w_depth,
                register=True,
            )
            total = ld if total is None else total + ld
            terms[f"reg/{lid}@{nid}"] = ld.detach()
            rays = rays + counted
        scan = self.lidar_scan_term(lid, batch, gen) if with_scans else None
        if scan is not None:
            total = scan if total is None else total + scan
            terms[f"scan/{lid}"] = scan.detach()
        return None if total is None else Registration(total, terms, rays)

    def usable_nerfs(self, epoch: int) -> list[str]:
        """The NeRFs past their delay at ``epoch``: those registration may use."""
        return [cid for cid in self.renderers if epoch >= self.delays[cid]]

    def camera_registration(
        self, cid: str, patches: PatchBatch, usable: list[str], w_dssim: float | None = None
    ) -> Registration | None:
        """Camera ``cid``'s registration loss (Eq. 4, 6) on ``patches`` against each NeRF
        it is registered against, over the rays that cross that NeRF's seen space; the
        gradient reaches only its calibration while the fields are frozen. ``w_dssim``
        replaces the config's DSSIM weight."""
        cfg = self.cfg
        total: torch.Tensor | None = None
        terms: dict[str, torch.Tensor] = {}
        rays: torch.Tensor | int = 0
        for nid in self.camera_nerfs[cid]:
            if nid not in usable:
                continue
            out = self.render_patches(
                self.renderers[nid], cid, patches, detach_pose=False, interlevel=False
            )
            seen = self.grids[nid].weight_fraction(out.points, out.weights)
            valid = patches.valid & (seen >= cfg.visibility_min_fraction).view_as(patches.valid)
            n = valid.sum()
            loss, l2 = self.field_setup.patch_loss(out, patches, valid, w_dssim)
            # A NeRF no ray crossed in seen space adds nothing (its smoothness term would).
            loss = loss * (n > 0).to(loss.dtype)
            total = loss if total is None else total + loss
            terms[f"reg/{cid}@{nid}"] = l2
            rays = rays + n
        if total is None:
            return None
        return Registration(total, terms, rays)

    def start_draw_process(self) -> DrawProcess | None:
        cfg = self.cfg
        count = draws_needed(self)
        if not (count and not self.frozen_registered and cfg.polish_draws_beside):
            return None
        if not DrawProcess.wanted(self.device):
            return None
        seeds = [draw_seeds(cfg.seed, k) for k in range(1, count + 1)]
        return DrawProcess(DrawInputs.of(self), seeds)

    @property
    def registers_frozen(self) -> bool:
        return self.cfg.polishes

    def epoch_end_work(self, epoch: int) -> str:
        if self.cfg.hop_epoch is not None and epoch == self.cfg.hop_epoch:
            return "multi-start: each camera registered again from starts around it"
        return ""

    def after_epoch(self, epoch: int, should_stop: StopCallback | None) -> bool:
        if self.cfg.hop_epoch is not None and epoch == self.cfg.hop_epoch:
            moves = multistart(self, epoch, should_stop)
            if moves is None:
                return False
            self.multistart_moves.extend(moves)
        return True

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        epoch = self.epoch_of(step)
        if epoch > 0 and step % (cfg.steps_per_epoch * cfg.visibility_rebuild_epochs) == 0:
            for g in self.grids.values():
                g.reset()
        patches = {
            cid: sample_patches(cam, cfg.patches_per_camera, cfg.patch_size, self.gen)
            for cid, cam in self.cameras.items()
        }
        calibrating = epoch >= cfg.warmup_epochs
        # A delayed LiDAR is not used at all: its rays, cast with a wrong extrinsic, would
        # teach every NeRF a geometry that disagrees with the cameras.
        lidar_batches = {
            lid: sample_lidar(self.lidars[lid], cfg.lidar_rays, self.gen)
            for lid in self.lidars
            if epoch >= self.delays[lid]
        }
        moving_lidars = set(lidar_batches) if calibrating else set()
        depth_teachers = [
            lid
            for lid in lidar_batches
            if cfg.lidar_teaches and epoch >= self.delays[lid] + cfg.lidar_depth_delay_epochs
        ]
        log: dict[str, torch.Tensor] = {}

        # Scene representation training (Sec. 3.2, 3.4).
        self._set_fields_trainable(True)
        self.field_opt.zero_grad(set_to_none=True)
        self.calib_opt.zero_grad(set_to_none=True)
        total = torch.zeros((), device=self.device)
        for cid in self.trained_nerfs:
            renderer = self.renderers[cid]
            out = self.render_patches(renderer, cid, patches[cid], detach_pose=True)
            loss, l2 = self.field_setup.patch_loss(out, patches[cid])
            total = total + loss + self.field_setup.regularizer(out)
            self.grids[cid].mark(out.points, out.transmittance)
            log[f"nerf/{cid}"] = l2
            for lid in depth_teachers if cid in self.lidar_nerfs else ():
                taught, _ = self._lidar_through(
                    renderer,
                    self.grids[cid],
                    lid,
                    lidar_batches[lid],
                    detach_pose=lid not in moving_lidars,
                    depth_weight=cfg.depth_weight_scene,
                    los_weight=cfg.w_line_of_sight,
                )
                total = total + taught
        total.backward()
        self.field_opt.step()
        if calibrating:
            self.calib_opt.step()
        if not calibrating:
            return log

        # Extrinsic and temporal optimisation (Sec. 3.3, 3.4), fields frozen.
        self._set_fields_trainable(False)
        self.calib_opt.zero_grad(set_to_none=True)
        usable = self.usable_nerfs(epoch)
        total = torch.zeros((), device=self.device)
        any_term = False
        for cid in self.cameras:
            if cid == self.reference:
                continue
            reg = self.camera_registration(cid, patches[cid], usable)
            if reg is not None:
                total = total + reg.loss
                any_term = True
                log.update(reg.terms)
        for lid, batch in lidar_batches.items():
            if lid not in moving_lidars:
                continue
            lidar_reg = self.lidar_registration(lid, batch, usable, self.gen)
            if lidar_reg is not None:
                total = total + lidar_reg.loss
                any_term = True
                log.update(lidar_reg.terms)
        if any_term:
            total.backward()
            self.calib_opt.step()
        self._set_fields_trainable(True)
        return log
