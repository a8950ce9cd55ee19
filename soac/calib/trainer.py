"""What SOAC and MOISST share: data, calibration model, schedules, checkpoints, the loop."""

from __future__ import annotations

import json
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from soac.calib import checkpoint as ckpt
from soac.calib.budget import image_downscale
from soac.calib.config import CalibConfig
from soac.calib.dataset import (
    CameraData,
    LidarBatch,
    LidarData,
    PatchBatch,
    camera_rays,
    load_camera,
    load_lidar,
)
from soac.calib.draws import DrawSpread
from soac.calib.hop import Hop
from soac.calib.overlap import camera_overlap, default_delay
from soac.calib.params import CalibrationModel
from soac.calib.probes import Target
from soac.calib.progress import CalibrationStopped, ProgressCallback, ProgressEvent, StopCallback
from soac.calib.recipe import FieldRecipe, decayed_lr
from soac.calib.scan_match import (
    NEIGHBOURS,
    ScanTargets,
    build_targets,
    partner_frames,
    scan_consistency,
)
from soac.geometry.se3 import quat_to_rotmat
from soac.geometry.trajectory import Trajectory
from soac.log.digest import log_digest
from soac.log.drivelog import DriveLog, UnusableLogError
from soac.log.observability import time_observability
from soac.log.schema import CameraSensor, SensorPose
from soac.nerf.renderer import RenderOutput, VolumeRenderer
from soac.nerf.sampler import Spacing
from soac.nerf.scenebox import SceneBox, margins_for, up_axis

if TYPE_CHECKING:
    from soac.calib.background import BackgroundDraws

PROGRESS_EVERY_S = 1.0


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r} asked for, but CUDA is not available")
    return dev


class NothingToCalibrateError(UnusableLogError):
    """A valid log without a sensor besides its reference camera."""


class Calibrator(ABC):
    """Holds one calibration run; subclasses define a training step."""

    method = "base"

    def __init__(
        self, log: DriveLog, config: CalibConfig, priors: dict[str, SensorPose] | None = None
    ) -> None:
        if len(log.manifest.sensors) < 2:
            raise NothingToCalibrateError(
                f"drive log {log.name!r} has only its reference camera "
                f"{log.reference!r}: there is no other sensor to calibrate against it"
            )
        self.cfg = config
        self._log_digest: str | None = None
        self.device = resolve_device(config.device)
        torch.manual_seed(config.seed)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.priors = dict(priors or log.priors())
        s = log.trajectory_samples
        self.trajectory = Trajectory(
            s.t_us, s.translations, s.quats_wxyz, dtype=torch.float32, device=self.device
        )
        self.reference = log.reference
        # Decided before optimising (Sec. 4.3): on a drive that cannot tell a time offset
        # from a translation, learning both lets them trade against each other freely.
        self.time_observability = time_observability(
            log, self.priors, config.min_time_signature_mps
        )
        fixed_time = (
            frozenset(sid for sid, o in self.time_observability.items() if not o.observable)
            if config.unobservable_time == "keep-prior"
            else frozenset()
        )
        # The frames this run can place: a sensor whose offset it keeps needs the trajectory
        # at its prior time only, not over the whole time bound.
        reach = {
            sid: 0.0
            if sid == self.reference or not config.learn_time or sid in fixed_time
            else config.time_bound_s
            for sid in self.priors
        }
        log = log.covered({sid: p.time_offset_s for sid, p in self.priors.items()}, reach)
        self.log = log
        self.calib = CalibrationModel(
            self.priors,
            self.reference,
            self.trajectory,
            config.translation_bound_m,
            config.time_bound_s,
            config.learn_time,
            fixed_time,
        ).to(self.device)
        self.downscale = image_downscale(config, log)
        """The images' downscale factor, the config's or the log's (``downscale`` None)."""
        self.cameras: dict[str, CameraData] = {
            c.id: load_camera(log, c.id, self.downscale, self.device) for c in log.manifest.cameras
        }
        self.lidars: dict[str, LidarData] = {
            lid.id: load_lidar(log, lid.id, self.device) for lid in log.manifest.lidars
        }
        rotations = quat_to_rotmat(torch.from_numpy(s.quats_wxyz))
        up = up_axis(rotations, isinstance(log.sensor(log.reference), CameraSensor))
        margins = margins_for(up, config.box_margin_m[:2], config.box_margin_m[2])
        self.box = SceneBox.around(torch.from_numpy(s.translations), margins)
        self.spacing = Spacing(config.near_m, config.far_m, config.unit_m)
        self.recipe = FieldRecipe(config, self.box, self.spacing, self.device)
        scales = {
            "rotation": 1.0,
            "translation": config.lr_translation_scale,
            "time": config.lr_time_scale,
        }
        self.calib_opt = torch.optim.Adam(
            [
                {"params": params, "kind": kind, "lr_scale": scales[kind]}
                for kind, params in self.calib.parameter_groups().items()
                if params
            ],
            lr=config.lr_calib_start,
        )
        self.delays = self._delays()
        self.scan_targets: dict[str, ScanTargets] = {}
        if config.w_lidar_scan > 0:
            # Its own generator: the targets are the same on resume, and the batches drawn
            # from ``self.gen`` are those of a run without the term.
            tgen = torch.Generator().manual_seed(config.seed + 104729)
            self.scan_targets = {
                lid: build_targets(data, config.lidar_scan_targets, NEIGHBOURS, tgen)
                for lid, data in self.lidars.items()
            }
        self.step = 0
        # The last step's loss terms, detached on the device: read (a host sync) only when
        # progress is reported.
        self.losses: dict[str, torch.Tensor] = {}
        self.hops: list[Hop] = []
        """Cameras that moved to a better minimum in a basin hop (SOAC's ``hop_fraction``)."""
        self.draws: dict[str, DrawSpread] = {}
        """Per camera, what SOAC's polish against several reference NeRFs left uncertain."""
        self.background: BackgroundDraws | None = None
        """SOAC's reference NeRF draws, training in a process beside the run."""
        self.pending_epoch_end: int | None = None
        """An ended epoch whose :meth:`after_epoch` work has not run (or was interrupted)."""
        self.epoch_estimates: list[dict[str, dict[str, Any]]] = []
        """The estimates at the end of the last two epochs, for the last-epoch movement."""

    # --- building blocks ------------------------------------------------------------------

    def _delays(self) -> dict[str, int]:
        cfg = self.cfg
        given = cfg.delay_epochs or {}
        unknown = set(given) - set(self.priors)
        if unknown:
            raise ValueError(f"delay_epochs names unknown sensors: {', '.join(sorted(unknown))}")
        # Which camera may register against which NeRF: cameras that share no view (the
        # two front diagonals) have nothing to register against each other's NeRF. Overlap
        # with the reference, which sets the delays, is one column of the same table.
        self.pair_overlap: dict[tuple[str, str], float] = {
            (j, i): camera_overlap(self.calib, self.cameras[j], self.cameras[i])
            for j in self.cameras
            for i in self.cameras
            if i != j
        }
        self.overlaps: dict[str, float] = {
            sid: 1.0 if sid == self.reference else self.pair_overlap[(sid, self.reference)]
            for sid in self.cameras
        }
        out: dict[str, int] = {
            sid: 0
            if sid == self.reference
            else given.get(sid, default_delay(self.overlaps[sid], cfg.epochs))
            for sid in self.cameras
        }
        for sid in self.lidars:
            out[sid] = given.get(sid, round(cfg.lidar_delay_fraction * cfg.epochs))
        return out

    def make_renderer(self) -> VolumeRenderer:
        return self.recipe.make_renderer()

    def field_optimizer(self, renderers: list[VolumeRenderer]) -> torch.optim.Optimizer:
        return self.recipe.optimizer(renderers)

    def epoch_of(self, step: int) -> int:
        return step // self.cfg.steps_per_epoch

    def render_patches(
        self,
        renderer: VolumeRenderer,
        sensor_id: str,
        batch: PatchBatch,
        detach_pose: bool,
        interlevel: bool = True,
    ) -> RenderOutput:
        cam = self.cameras[sensor_id]
        poses = self.calib.poses(sensor_id, cam.t_rel, detach=detach_pose)
        o, d = camera_rays(poses, cam, batch)
        return renderer(o, d, train=True, interlevel=interlevel)

    def lidar_scan_term(
        self, lid: str, batch: LidarBatch, gen: torch.Generator | None = None
    ) -> torch.Tensor | None:
        """The weighted scan-to-scan consistency of ``batch`` (moving the LiDAR's
        calibration), its partner scans drawn from ``gen`` (the run's by default); ``None``
        when the term is off or no point found a partner target."""
        cfg = self.cfg
        if lid not in self.scan_targets:
            return None
        lidar = self.lidars[lid]
        partner = partner_frames(
            batch.frame, len(lidar.t_rel), cfg.lidar_scan_gap_frames, gen or self.gen
        )
        poses = self.calib.poses(lid, lidar.t_rel)
        loss, used = scan_consistency(
            poses,
            batch,
            partner,
            self.scan_targets[lid],
            cfg.lidar_scan_gate_m,
            cfg.lidar_scan_scale_m,
        )
        return cfg.w_lidar_scan * loss if used else None

    # --- the loop -------------------------------------------------------------------------

    @abstractmethod
    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        """One step; returns its loss terms by name, detached 0-d tensors on the device.
        Defined by each method."""

    @abstractmethod
    def field_state(self) -> dict[str, Any]:
        """Defined by each method."""

    @abstractmethod
    def load_field_state(self, state: dict[str, Any]) -> None:
        """Defined by each method."""

    def set_lr(self, step: int) -> None:
        cfg = self.cfg
        lr_c = decayed_lr(cfg.lr_calib_start, cfg.lr_calib_end, step, cfg.total_steps)
        for g in self.calib_opt.param_groups:
            g["lr"] = lr_c * g["lr_scale"]
        lr_f = self.field_lr(step)
        for opt in self.field_optimizers():
            for g in opt.param_groups:
                g["lr"] = lr_f

    def field_lr(self, step: int) -> float:
        """The fields' learning rate at ``step``: ``lr_field`` falling to a tenth."""
        return self.recipe.lr(step)

    @abstractmethod
    def field_optimizers(self) -> list[torch.optim.Optimizer]:
        """Defined by each method."""

    @abstractmethod
    def all_renderers(self) -> list[VolumeRenderer]:
        """Every NeRF of the method."""

    def coarse_to_fine_alpha(self, step: int | None) -> float:
        """How many encoding levels are on at ``step`` (``None``: after training, all)."""
        return self.recipe.coarse_to_fine_alpha(step)

    def prepare_step(self, step: int) -> None:
        """What each step's schedule sets: learning rates, encoding levels, and how far
        proposal sampling has gone from uniform to importance-driven."""
        self.set_lr(step)
        self.set_coarse_to_fine(step)
        for r in self.all_renderers():
            r.anneal = min(1.0, step / max(self.cfg.proposal_warmup_steps, 1))

    def set_coarse_to_fine(
        self, step: int | None, renderers: list[VolumeRenderer] | None = None
    ) -> None:
        """The encoding levels on at ``step`` in ``renderers`` (``None``: the method's)."""
        self.recipe.set_coarse_to_fine(
            step, self.all_renderers() if renderers is None else renderers
        )

    @abstractmethod
    def registration_targets(self, sensor_id: str) -> list[Target]:
        """The NeRFs a sensor's estimate is checked against (as it was registered)."""

    def after_epoch(self, epoch: int, should_stop: StopCallback | None) -> bool:
        """Work due when ``epoch`` (counted from 0) has ended, after its checkpoint;
        ``False`` when ``should_stop`` interrupted it (it then left everything as it found
        it, and runs again on resume)."""
        return True

    def make_background(self) -> BackgroundDraws | None:
        """Work started to run beside the training (SOAC: the polish's draws); the run
        asks once, after any resume. ``None``: none."""
        return None

    def stop_background(self) -> None:
        """End what :meth:`make_background` started, whether the run finished or not."""
        if self.background is not None:
            self.background.close()
            self.background = None

    def epoch_end_work(self, epoch: int) -> str:
        """Words for what :meth:`after_epoch` is about to do at ``epoch``'s end, where it
        takes long enough to report (empty: nothing of note)."""
        return ""

    def self_trained(self, sensor_id: str) -> bool:
        """Whether every NeRF the sensor is checked against was also trained on its own
        data (at its moving pose): then a wrong pose can fit them, and their residual is no
        independent evidence."""
        return True

    def lidar_check(self) -> tuple[str, bool]:
        """How a LiDAR's evidence is rendered, as it was fitted: the probe kind (``depth`` or
        ``surface``) and whether through seen space only."""
        return "depth", False

    def own_target(self, camera_id: str) -> Target | None:
        """The camera's own NeRF, where the method has one: the floor of its residual."""
        return None

    def estimates_json(self) -> dict[str, dict[str, Any]]:
        return {
            sid: p.model_dump() for sid, p in self.calib.estimate().items() if sid != self.reference
        }

    def run_key(self) -> str:
        priors = json.dumps({k: v.model_dump() for k, v in sorted(self.priors.items())})
        if self._log_digest is None:
            # Read once: the frames' bytes, not the log's name, identify the run.
            self._log_digest = log_digest(self.log)
        return ckpt.run_key(self._log_digest, self.cfg.training_json(), priors)

    def state(self) -> dict[str, Any]:
        return {
            "key": self.run_key(),
            "method": self.method,
            "step": self.step,
            "epoch": self.epoch_of(self.step),
            "calib": self.calib.state_dict(),
            "calib_opt": self.calib_opt.state_dict(),
            "epoch_estimates": self.epoch_estimates,
            "fields": self.field_state(),
            "generator": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "pending_epoch_end": self.pending_epoch_end,
            "draws": {cid: d.as_dict() for cid, d in self.draws.items()},
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.step = int(state["step"])
        self.calib.load_state_dict(state["calib"])
        self.calib_opt.load_state_dict(state["calib_opt"])
        self.epoch_estimates = list(state.get("epoch_estimates", []))
        self.load_field_state(state["fields"])
        self.gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.pending_epoch_end = state.get("pending_epoch_end")
        self.draws = {cid: DrawSpread(**d) for cid, d in state.get("draws", {}).items()}
        if self.step > 0:
            # The schedules as the last step left them: a finished run resumed for its
            # assessment renders with the sampling it ended with, not a fresh renderer's.
            self.prepare_step(self.step - 1)

    def progress_event(self, phase: str, elapsed_s: float, message: str = "") -> ProgressEvent:
        """What the run reports now: its step, losses and current estimates."""
        return ProgressEvent(
            phase,
            self.epoch_of(self.step),
            self.cfg.epochs,
            self.step,
            self.cfg.total_steps,
            elapsed_s,
            {k: float(v) for k, v in self.losses.items()},
            self.estimates_json(),
            message,
        )

    def run(
        self,
        progress: ProgressCallback | None = None,
        should_stop: StopCallback | None = None,
        checkpoint_dir: Path | None = None,
        resume: bool = False,
    ) -> dict[str, SensorPose]:
        start = time.perf_counter()
        note = ""
        if resume and checkpoint_dir is not None:
            try:
                state = ckpt.load_checkpoint(checkpoint_dir, self.run_key())
            except ckpt.CheckpointError as exc:
                # A damaged checkpoint costs the work it held, not the run: start over (the
                # next epoch's checkpoint replaces it).
                state, note = None, f"; {exc}: starting from the first step"
            if state is not None:
                self.load_state(state)

        def emit(phase: str, message: str = "") -> None:
            if progress is not None:
                progress(self.progress_event(phase, time.perf_counter() - start, message))

        emit(
            "setup",
            f"{self.method} on {self.device}; images downscaled {self.downscale}x; "
            f"delays {self.delays}{note}",
        )
        self.background = self.make_background()
        try:
            self._loop(emit, should_stop, checkpoint_dir)
        finally:
            self.stop_background()
        # The evidence and previews that follow render with every level.
        self.set_coarse_to_fine(None)
        emit("trained")
        return self.calib.estimate()

    def _loop(
        self,
        emit: Callable[..., None],
        should_stop: StopCallback | None,
        checkpoint_dir: Path | None,
    ) -> None:
        cfg = self.cfg
        total = cfg.total_steps
        last = time.perf_counter()
        while True:
            if should_stop is not None and should_stop():
                if checkpoint_dir is not None:
                    ckpt.save_checkpoint(checkpoint_dir, self.state())
                raise CalibrationStopped(self.step)
            if self.pending_epoch_end is not None:
                # The schedules are as the epoch's last step left them (load_state sets
                # them so after a resume).
                work = self.epoch_end_work(self.pending_epoch_end)
                if work:
                    emit("train", work)
                if not self.after_epoch(self.pending_epoch_end, should_stop):
                    continue  # interrupted: the stop check above saves and raises
                self.pending_epoch_end = None
                if self.step >= total and checkpoint_dir is not None:
                    # The last epoch's end (SOAC's polish) runs once; its checkpoint says so.
                    ckpt.save_checkpoint(checkpoint_dir, self.state())
            if self.step >= total:
                break
            if self.background is not None:
                self.background.tick()
            self.prepare_step(self.step)
            with self.trajectory.deferred_coverage():
                self.losses = self.train_step(self.step)
            self.step += 1
            if self.step % cfg.steps_per_epoch == 0:
                # A pose asked for outside the trajectory fails the run here, before the
                # epoch's checkpoint, rather than at the step (which would wait on the device).
                self.trajectory.check_deferred()
                self.pending_epoch_end = self.epoch_of(self.step) - 1
                self.epoch_estimates = [*self.epoch_estimates[-1:], self.estimates_json()]
                if checkpoint_dir is not None:
                    ckpt.save_checkpoint(checkpoint_dir, self.state())
                emit("checkpoint" if checkpoint_dir is not None else "train")
                last = time.perf_counter()
            elif time.perf_counter() - last >= PROGRESS_EVERY_S:
                emit("train")
                last = time.perf_counter()
