"""The MOISST baseline: one NeRF trained on every sensor while the calibration is learned
jointly through it. Same field, sampler, losses and batches as SOAC, for a fair comparison;
the LiDAR scan consistency (``w_lidar_scan``), where on, joins its joint step.
"""

from __future__ import annotations

from typing import Any

import torch

from soac.calib.dataset import lidar_rays, sample_lidar, sample_patches
from soac.calib.probes import Target
from soac.calib.trainer import Calibrator
from soac.nerf import losses
from soac.nerf.renderer import VolumeRenderer


class MoisstCalibrator(Calibrator):
    method = "moisst"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.renderer = self.make_renderer()
        self.field_opt = self.field_optimizer([self.renderer])

    def field_optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.field_opt]

    def all_renderers(self) -> list[VolumeRenderer]:
        return [self.renderer]

    def field_state(self) -> dict[str, Any]:
        return {"renderer": self.renderer.state_dict(), "opt": self.field_opt.state_dict()}

    def load_field_state(self, state: dict[str, Any]) -> None:
        self.renderer.load_state_dict(state["renderer"])
        self.field_opt.load_state_dict(state["opt"])

    def registration_targets(self, sensor_id: str) -> list[Target]:
        # One NeRF holds every sensor, its own rays included: that is how MOISST registers.
        return [Target("nerf", self.renderer, None)]

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        calibrating = self.epoch_of(step) >= cfg.warmup_epochs
        self.field_opt.zero_grad(set_to_none=True)
        self.calib_opt.zero_grad(set_to_none=True)
        total = torch.zeros((), device=self.device)
        log: dict[str, torch.Tensor] = {}
        for cid, cam in self.cameras.items():
            batch = sample_patches(cam, cfg.patches_per_camera, cfg.patch_size, self.gen)
            out = self.render_patches(self.renderer, cid, batch, detach_pose=not calibrating)
            loss, l2 = self.field_setup.patch_loss(out, batch)
            total = total + loss + self.field_setup.regularizer(out)
            log[f"nerf/{cid}"] = l2
        for lid, lidar in self.lidars.items():
            batch = sample_lidar(lidar, cfg.lidar_rays, self.gen)
            poses = self.calib.poses(lid, lidar.t_rel, detach=not calibrating)
            o, d, rng, _ = lidar_rays(poses, batch)
            out = self.renderer(o, d, train=True, guide_m=rng)
            ld = losses.depth_l1(out.depth, rng)
            total = total + cfg.w_depth * ld + cfg.w_interlevel * out.interlevel
            log[f"depth/{lid}"] = ld.detach()
            scan = self.lidar_scan_term(lid, batch) if calibrating else None
            if scan is not None:
                total = total + scan
                log[f"scan/{lid}"] = scan.detach()
        total.backward()
        self.field_opt.step()
        if calibrating:
            self.calib_opt.step()
        return log
