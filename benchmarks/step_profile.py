"""Time a run's training steps and what they spend reading values back to the host.

    python -m benchmarks.step_profile LOG [--preset gpu | --config F] [--device cuda]

Builds the run's calibrator on LOG and trains ``--steps`` timed steps (200; after
``--warmup`` more) from the first step at which every sensor is past its delay and the
warm-up, so that every term runs, then ``--profiled`` more under torch's profiler, whose own
cost would swamp the timing. Prints and writes (``--json``) the time per step and, from the
profiler, the host syncs per step: the operators that hand a value or a data-dependent size
back from the device (``aten::_local_scalar_dense`` behind ``item``/``float``/``bool``,
``nonzero``, ``masked_select``, ``unique``; torch's own included, such as a non-fused Adam
reading its step counters) and the time spent in them, which on a GPU is time the host waits
for it (docs/optimizer.md, "Host synchronisation").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import torch
from torch.profiler import ProfilerActivity, profile

from benchmarks.config_args import add_config_args, config_from
from soac.calib.config import CalibConfig
from soac.calib.trainer import Calibrator
from soac.log import read_log
from soac.pipeline import calibrator_for

SYNC_OPS = (
    "aten::_local_scalar_dense",
    "aten::nonzero",
    "aten::masked_select",
    "aten::_unique2",
    "aten::unique_dim",
    "aten::unique_consecutive",
)
"""Operators that hand a value or a size computed on the device back to the host."""


def first_full_step(cal: Calibrator) -> int:
    """The first step at which every sensor is used and the calibration is learned."""
    cfg = cal.cfg
    epoch = max([cfg.warmup_epochs, *cal.delays.values()])
    return min(epoch, cfg.epochs - 1) * cfg.steps_per_epoch


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def profile_steps(cal: Calibrator, steps: int, warmup: int, profiled: int = 20) -> dict[str, Any]:
    """``warmup`` training steps of ``cal`` from :func:`first_full_step`, then ``steps``
    timed, then ``profiled`` (at most ``steps``) under torch's profiler, whose own cost would
    swamp the time per step: the host syncs per step and the time spent in them."""
    if steps < 1 or warmup < 0 or profiled < 1:
        raise ValueError(
            f"need steps >= 1, warmup >= 0 and profiled >= 1, got {steps}, {warmup}, {profiled}"
        )
    profiled = min(profiled, steps)
    first = first_full_step(cal)
    total = cal.cfg.total_steps
    done = 0

    def run(n: int) -> None:
        nonlocal done
        for _ in range(n):
            s = min(first + done, total - 1)
            cal.prepare_step(s)
            with cal.trajectory.deferred_coverage():
                cal.train_step(s)
            done += 1

    run(warmup)
    _synchronize(cal.device)
    t0 = time.perf_counter()
    run(steps)
    _synchronize(cal.device)
    wall = time.perf_counter() - t0
    activities = [ProfilerActivity.CPU]
    if cal.device.type == "cuda":
        activities.append(ProfilerActivity.CUDA)
    with profile(activities=activities) as prof:
        run(profiled)
        _synchronize(cal.device)
    syncs: dict[str, dict[str, float]] = {}
    for event in prof.key_averages():
        if event.key in SYNC_OPS:
            syncs[event.key] = {
                "per_step": event.count / profiled,
                "ms_per_step": event.cpu_time_total / 1e3 / profiled,
            }
    return {
        "device": str(cal.device),
        "method": cal.cfg.method,
        "steps": steps,
        "from_step": first + warmup,
        "ms_per_step": 1e3 * wall / steps,
        "profiled_steps": profiled,
        "host_syncs_per_step": sum(v["per_step"] for v in syncs.values()),
        "host_sync_ms_per_step": sum(v["ms_per_step"] for v in syncs.values()),
        "by_operator": syncs,
    }


def calibrator(log_path: Path, cfg: CalibConfig) -> Calibrator:
    # As a calibration reads it: the frames its time-offset reach leaves are dropped by it.
    return calibrator_for(read_log(log_path, time_bound_s=0.0), cfg)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path)
    add_config_args(p, "gpu")
    p.add_argument("--method", choices=("soac", "moisst"), default="soac")
    p.add_argument("--device", default="auto")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--profiled", type=int, default=20, help="steps under the profiler")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    extra = {"method": args.method, "device": args.device}
    cfg = config_from(args, extra)
    figures = profile_steps(calibrator(args.log, cfg), args.steps, args.warmup, args.profiled)
    print(
        f"{figures['method']} on {figures['device']}, {args.config or args.preset}: "
        f"{figures['ms_per_step']:.1f} ms per step over {figures['steps']} steps from step "
        f"{figures['from_step']}; over {figures['profiled_steps']} profiled steps "
        f"{figures['host_syncs_per_step']:.1f} host syncs per step, "
        f"{figures['host_sync_ms_per_step']:.2f} ms per step in them"
    )
    for op, v in sorted(figures["by_operator"].items()):
        print(f"  {op}: {v['per_step']:.1f} per step, {v['ms_per_step']:.2f} ms per step")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
