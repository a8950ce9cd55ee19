"""The polish's reference NeRF draws, trained in a process of their own while the run trains.

A draw reads nothing the run changes (the reference camera's images and its poses, which
never move, and the config), so it can be trained from the run's start. On a CPU that
is most of what the draws cost: one step of a small NeRF is many small tensor operations,
and a second thread hardly speeds them up (a draw on the bench log, AMD EPYC, 2 cores: 158 s
on one thread, 110 s on two) while a second process runs beside the first at nearly its
full speed. So where the run has at least two threads, one is lent to a spawned process
that trains every draw in turn and writes each, as a plain tensor file, into a folder of
its own; the run keeps the others until its scene training ends. The polish then loads the
draws instead of training them. If the process fails, the polish trains what is missing
itself, as it would without one.
"""

from __future__ import annotations

import multiprocessing as mp
import shutil
import tempfile
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from soac.calib.descent import RegistrationStopped
from soac.calib.progress import StopCallback
from soac.calib.reference_draws import DrawInputs, train_reference_draw
from soac.calib.visibility import VisibilityGrid

if TYPE_CHECKING:
    from multiprocessing.process import BaseProcess

    from soac.nerf.renderer import VolumeRenderer

POLL_S = 0.1
"""How often a wait for a draw looks for it (and asks ``should_stop``)."""


def _draw_file(folder: Path, k: int) -> Path:
    return folder / f"draw{k}.pt"


def _train_all(inputs: DrawInputs, seeds: list[tuple[int, int]], folder: str) -> None:
    """The process's work: each draw in turn, written whole before it is named."""
    torch.set_num_threads(1)
    out = Path(folder)
    try:
        for k, (torch_seed, patch_seed) in enumerate(seeds, start=1):
            renderer, grid = train_reference_draw(inputs, torch_seed, patch_seed)
            part = out / f"draw{k}.part"
            torch.save({"renderer": renderer.state_dict(), "grid": grid.state()}, part)
            part.replace(_draw_file(out, k))
    except Exception:
        (out / "failed.txt").write_text(traceback.format_exc())
        raise


class DrawProcess:
    """Draws ``1..len(seeds)`` (draw 0 is the run's own NeRF) trained by a spawned process.

    Args:
        inputs: what the draws are trained from.
        seeds: each draw's ``(torch seed, patch seed)``, draw 1 first.
    """

    def __init__(self, inputs: DrawInputs, seeds: list[tuple[int, int]]) -> None:
        self.inputs = inputs
        self.count = len(seeds)
        self.folder = Path(tempfile.mkdtemp(prefix="soac-draws-"))
        self._threads = torch.get_num_threads()
        # Spawned, not forked: a fork of a process whose OpenMP pool has run can hang.
        ctx = mp.get_context("spawn")
        self.process: BaseProcess | None = ctx.Process(
            target=_train_all, args=(inputs, seeds, str(self.folder)), daemon=True
        )
        self.process.start()
        torch.set_num_threads(max(1, self._threads - 1))
        self._lent = True

    @staticmethod
    def wanted(device: torch.device) -> bool:
        """Whether draws are better trained beside the run: on a CPU with a thread to lend,
        in a process that may have children (a daemonic one may not)."""
        return (
            device.type == "cpu"
            and torch.get_num_threads() >= 2
            and not mp.current_process().daemon
        )

    @property
    def failed(self) -> str | None:
        """The process's traceback, or how it ended, where it ended without its draws."""
        note = self.folder / "failed.txt"
        if note.is_file():
            return note.read_text()
        p = self.process
        if p is not None and not p.is_alive() and p.exitcode not in (0, None):
            return f"draw process ended with exit code {p.exitcode}"
        return None

    def give_thread_back(self) -> None:
        """The lent thread back to the run, at the end of scene training whether or not the
        process has ended: a run's float sums depend on its thread count, so the count
        changes at the same step of every run however fast the process is, and the same run
        ends in the same place on a loaded machine as on an idle one."""
        if self._lent:
            torch.set_num_threads(self._threads)
            self._lent = False

    def _reap(self) -> None:
        assert self.process is not None
        self.process.join()
        self.process = None

    def get(
        self, k: int, should_stop: StopCallback | None = None
    ) -> tuple[VolumeRenderer, VisibilityGrid] | None:
        """Draw ``k`` (1-based), frozen, waiting for it; ``None`` when the process failed
        before writing it (the caller then trains it itself). Raises :class:`RegistrationStopped`
        when ``should_stop`` asks while waiting."""
        if not 1 <= k <= self.count:
            raise IndexError(f"draw {k}: this process trains draws 1 to {self.count}")
        path = _draw_file(self.folder, k)
        while not path.is_file():
            if should_stop is not None and should_stop():
                raise RegistrationStopped
            if self.failed is not None:
                return None
            time.sleep(POLL_S)
        field_setup = self.inputs.field_setup
        state = torch.load(path, map_location=field_setup.device, weights_only=True)
        # The weights are overwritten: the initialisation must not draw on the run's seed.
        with torch.random.fork_rng(devices=[]):
            renderer = field_setup.make_renderer()
        renderer.load_state_dict(state["renderer"])
        renderer.requires_grad_(False)
        grid = VisibilityGrid(field_setup.cfg.visibility_resolution, field_setup.device)
        grid.load(state["grid"])
        return renderer, grid

    def close(self) -> None:
        """Stop the process if it still runs, give its thread back, remove its files."""
        if self.process is not None:
            if self.process.is_alive():
                self.process.terminate()
            self._reap()
        self.give_thread_back()
        shutil.rmtree(self.folder, ignore_errors=True)
