"""What SOAC and MOISST share: data, calibration model, schedules, checkpoint state, epochs."""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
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
from soac.calib.field_setup import FieldSetup, decayed_lr
from soac.calib.multistart import Move
from soac.calib.overlap import camera_overlap, default_delay
from soac.calib.params import CalibrationModel
from soac.calib.probes import Target
from soac.calib.progress import ProgressEvent, StopCallback
from soac.calib.reference_draws import DrawSpread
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
    from soac.calib.draw_process import DrawProcess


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
        # On the run's device, so that a step's patches and rays are drawn there.
        self.gen = torch.Generator(device=self.device).manual_seed(config.seed)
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
        self.field_setup = FieldSetup(config, self.box, self.spacing, self.device)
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
        self.multistart_moves: list[Move] = []
        """Cameras the multi-start moved to a better minimum (SOAC's ``hop_fraction``)."""
        self.draws: dict[str, DrawSpread] = {}
        """Per sensor, what SOAC's registration against several reference NeRF draws left
        uncertain (stage 2)."""
        self.draw_process: DrawProcess | None = None
        """SOAC's reference NeRF draws, training in a process beside the run."""
        self.pending_epoch_end: int | None = None
        """An ended epoch whose :meth:`after_epoch` work has not run (or was interrupted)."""
        self.frozen_registered = False
        """Whether the registration against the frozen fields (stage 2) has run."""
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
        return self.field_setup.make_renderer()

    def field_optimizer(self, renderers: list[VolumeRenderer]) -> torch.optim.Optimizer:
        return self.field_setup.optimizer(renderers)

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
        when the term is off, zero where no point found a partner target."""
        cfg = self.cfg
        if lid not in self.scan_targets:
            return None
        lidar = self.lidars[lid]
        partner = partner_frames(
            batch.frame, len(lidar.t_rel), cfg.lidar_scan_gap_frames, gen or self.gen
        )
        poses = self.calib.poses(lid, lidar.t_rel)
        loss, _ = scan_consistency(
            poses,
            batch,
            partner,
            self.scan_targets[lid],
            cfg.lidar_scan_gate_m,
            cfg.lidar_scan_scale_m,
        )
        # No point matched: the loss is zero, and so is its gradient.
        return cfg.w_lidar_scan * loss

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
        return self.field_setup.lr(step)

    @abstractmethod
    def field_optimizers(self) -> list[torch.optim.Optimizer]:
        """Defined by each method."""

    @abstractmethod
    def all_renderers(self) -> list[VolumeRenderer]:
        """Every NeRF of the method."""

    def coarse_to_fine_alpha(self, step: int | None) -> float:
        """How many encoding levels are on at ``step`` (``None``: after training, all)."""
        return self.field_setup.coarse_to_fine_alpha(step)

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
        self.field_setup.set_coarse_to_fine(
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

    @property
    def registers_frozen(self) -> bool:
        """Whether the method registers its sensors once more against the frozen fields
        after training (:mod:`soac.calib.frozen_registration`)."""
        return False

    def start_draw_process(self) -> DrawProcess | None:
        """Work started to run beside the stages (SOAC: the reference NeRF draws that the
        registration against the frozen fields uses); asked once, after any resume.
        ``None``: none."""
        return None

    def stop_draw_process(self) -> None:
        """End what :meth:`start_draw_process` started, whether the run finished or not."""
        if self.draw_process is not None:
            self.draw_process.close()
            self.draw_process = None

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
            "frozen_registered": self.frozen_registered,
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
        # A checkpoint from before the flag: the last epoch's end work was the registration.
        finished = self.step >= self.cfg.total_steps and self.pending_epoch_end is None
        self.frozen_registered = bool(state.get("frozen_registered", finished))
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

    def resume_from(self, checkpoint_dir: Path) -> str:
        """Load the checkpoint in ``checkpoint_dir`` where it belongs to this run; returns a
        note for the setup event (empty: nothing to say). A damaged checkpoint costs the
        work it held, not the run: it is reported and the run starts over (the next epoch's
        checkpoint replaces it)."""
        try:
            state = ckpt.load_checkpoint(checkpoint_dir, self.run_key())
        except ckpt.CheckpointError as exc:
            return f"; {exc}: starting from the first step"
        if state is not None:
            self.load_state(state)
        return ""

    def setup_message(self, note: str = "") -> str:
        return (
            f"{self.method} on {self.device}; images downscaled {self.downscale}x; "
            f"delays {self.delays}{note}"
        )

    @contextmanager
    def draws_beside(self) -> Iterator[None]:
        """Inside, the work :meth:`start_draw_process` starts runs beside the stages;
        ended on the way out, whether they finished or not."""
        self.draw_process = self.start_draw_process()
        try:
            yield
        finally:
            self.stop_draw_process()

    def end_epoch(self) -> None:
        """What the step that ends an epoch leaves for its end work and checkpoint."""
        # A pose asked for outside the trajectory fails the run here, before the epoch's
        # checkpoint, rather than at the step (which would wait on the device).
        self.trajectory.check_deferred()
        self.pending_epoch_end = self.epoch_of(self.step) - 1
        self.epoch_estimates = [*self.epoch_estimates[-1:], self.estimates_json()]
