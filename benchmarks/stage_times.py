"""Time each stage of one calibration: where a run's minutes go.

    python -m benchmarks.stage_times LOG [--preset cpu | --config F] [--device D] [--json F]

Runs ``soac.calibrate`` on LOG as a user would and splits its wall time by the progress events
that open and close each stage (``soac.pipeline.run_stages``): setup (reading the log, building
the calibrator), scene training (the multi-start counted apart), the registration against the
frozen fields (waiting for the reference draws included) and the assessment. Prints a table and
writes (``--json``) the figures with the run's per-sensor errors where the log has ground truth.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.config_args import add_config_args, config_from
from soac.calib.config import CalibConfig
from soac.calib.progress import ProgressEvent
from soac.calibration import calibration_from
from soac.evaluate import calibration_errors, errors_json
from soac.log import DriveLog, read_log
from soac.pipeline import calibrate

MULTISTART = "multi-start:"
FROZEN = "registration against the frozen NeRFs:"
"""How the progress messages that open those two pieces of work begin."""


@dataclass(frozen=True)
class Mark:
    """One progress event, as the split reads it."""

    phase: str
    message: str
    elapsed_s: float


def split(marks: list[Mark], total_s: float) -> dict[str, float]:
    """Seconds per stage from a run's events in order (``total_s``: the whole call, setup
    included; the events' clock starts after the log is read)."""
    at: dict[str, float] = {}
    for i, m in enumerate(marks):
        if m.phase == "setup":
            at.setdefault("setup", m.elapsed_s)
        elif m.phase == "train" and m.message.startswith(MULTISTART):
            at["multistart_start"] = m.elapsed_s
            # The multi-start ends where the next event comes: the first step after it.
            later = marks[i + 1 :]
            at["multistart_end"] = later[0].elapsed_s if later else m.elapsed_s
        elif m.phase == "train" and m.message.startswith(FROZEN):
            at["frozen_start"] = m.elapsed_s
        elif m.phase == "trained":
            at["trained"] = m.elapsed_s
        elif m.phase == "assess":
            at["assess_start"] = m.elapsed_s
        elif m.phase == "done":
            at["done"] = m.elapsed_s
    trained = at.get("trained", total_s)
    training_end = at.get("frozen_start", trained)
    multistart = at.get("multistart_end", 0.0) - at.get("multistart_start", 0.0)
    done = at.get("done", total_s)
    started = at.get("setup", 0.0)
    return {
        "setup_s": total_s - done + started,
        "scene_training_s": training_end - started - multistart,
        "multistart_s": multistart,
        "frozen_registration_s": trained - training_end,
        "assessment_s": done - at.get("assess_start", done),
        "total_s": total_s,
    }


def time_stages(log_path: Path, cfg: CalibConfig) -> dict[str, Any]:
    """One calibration of the log at ``log_path`` with ``cfg``: its stage times and, where
    the log has ground truth, each sensor's error after it."""
    marks: list[Mark] = []

    def keep(event: ProgressEvent) -> None:
        marks.append(Mark(event.phase, event.message, event.elapsed_s))

    t0 = time.perf_counter()
    log = read_log(log_path)
    result = calibrate(log, cfg, progress=keep)
    total = time.perf_counter() - t0
    figures: dict[str, Any] = {"stages": split(marks, total), "device": result.device}
    figures["errors"] = _errors(log, result.sensors)
    return figures


def _errors(log: DriveLog, sensors: dict[str, Any]) -> dict[str, dict[str, float]]:
    if not log.manifest.ground_truth:
        return {}
    _, truth = calibration_from("ground-truth", log)
    errors = calibration_errors({k: r.pose() for k, r in sensors.items()}, truth, log.reference)
    return errors_json(errors)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path)
    add_config_args(p, "cpu")
    p.add_argument("--device", default="auto")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    extra = {"device": args.device}
    cfg = config_from(args, extra)
    figures = time_stages(args.log, cfg)
    stages = figures["stages"]
    print(f"{args.config or args.preset} on {figures['device']}: {stages['total_s']:.0f} s")
    for name, seconds in stages.items():
        if name != "total_s":
            share = seconds / stages["total_s"] if stages["total_s"] else 0.0
            print(f"  {name[:-2].replace('_', ' ')}: {seconds:.1f} s ({100 * share:.0f}%)")
    for sid, e in figures["errors"].items():
        print(
            f"  {sid}: {e['rotation_deg']:.3f}° / {e['translation_cm']:.2f} cm / "
            f"{e['time_ms']:.2f} ms"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
