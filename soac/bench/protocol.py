"""The paper's protocol (Sec. 4.2) on a synthetic log: one scene, N seeds of random-signed
fixed errors, every method on every seed, per-sensor medians."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from soac.bench.parallel import side_by_side
from soac.calib import make_config
from soac.calibration import calibration_from
from soac.evaluate import SensorError, calibration_errors, errors_json, median_errors
from soac.log import copy_log, read_log
from soac.perturb import perturb_manifest
from soac.pipeline import calibrate
from soac.synth import SynthConfig, generate


@dataclass(frozen=True)
class BenchSpec:
    seeds: int = 5
    methods: tuple[str, ...] = ("soac", "moisst")
    preset: str = "cpu"
    synth: SynthConfig = field(default_factory=SynthConfig)
    rotation_deg: float = 5.0
    translation_m: float = 0.5
    time_ms: float = 100.0
    device: str = "auto"
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config fields set on top of ``preset`` for every method and seed."""
    first_seed: int = 0
    """The seeds are ``first_seed`` to ``first_seed + seeds - 1``: a bench split across
    machines or commands perturbs each seed exactly as the whole one would."""
    jobs: int = 1
    """Runs at once, each in its own process with ``cpu_count // jobs`` torch threads; the
    runs are independent, so their estimates are those of one run at a time."""


def initial_error(spec: BenchSpec) -> SensorError:
    """The protocol's error on every sensor: ``d`` on each of three axes, composed."""
    import math

    import torch

    from soac.geometry.se3 import euler_xyz_to_rotmat, rotation_angle_deg

    R = euler_xyz_to_rotmat(torch.tensor([spec.rotation_deg] * 3, dtype=torch.float64))
    angle = float(rotation_angle_deg(torch.eye(3, dtype=torch.float64), R))
    return SensorError(angle, spec.translation_m * math.sqrt(3) * 100, spec.time_ms)


def run_protocol(
    spec: BenchSpec, out: Path, log_line: Callable[[str], None] = print
) -> dict[str, object]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log_dir = out / "log"
    if not (log_dir / "manifest.json").is_file():
        t = time.perf_counter()
        generate(log_dir, spec.synth)
        log_line(f"synthetic log {log_dir} in {time.perf_counter() - t:.1f} s")
    clean = read_log(log_dir, time_bound_s=0.0)  # copies keep every frame
    seeds = range(spec.first_seed, spec.first_seed + spec.seeds)
    for seed in seeds:
        seed_dir = out / f"seed{seed}"
        if not (seed_dir / "manifest.json").is_file():
            manifest = perturb_manifest(
                clean.manifest, spec.rotation_deg, spec.translation_m, spec.time_ms, seed
            )
            copy_log(clean, seed_dir, manifest)
    tasks = [(seed, method) for seed in seeds for method in spec.methods]
    done = []
    for one in side_by_side(_run_one, [(spec, s, m, out) for s, m in tasks], spec.jobs):
        done.append(one)
        log_line(one[2])
    runs: dict[str, list[dict[str, SensorError]]] = {m: [] for m in spec.methods}
    for (_, method), (_, errors, _) in zip(tasks, done, strict=True):
        runs[method].append(errors)
    records = [record for record, _, _ in done]
    medians = {m: errors_json(median_errors(r)) for m, r in runs.items()}
    summary = {
        "spec": {
            "seeds": spec.seeds,
            "first_seed": spec.first_seed,
            "methods": list(spec.methods),
            "preset": spec.preset,
            "overrides": spec.overrides,
            "synth": spec.synth.__dict__,
            "perturbation": [spec.rotation_deg, spec.translation_m, spec.time_ms],
        },
        "initial_error": errors_json({"all": initial_error(spec)})["all"],
        "medians": medians,
        "runs": records,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(markdown_table(medians, summary["initial_error"]))
    from soac.bench.plots import box_plots

    box_plots(runs, initial_error(spec), out / "boxplots.png")
    return summary


def _run_one(
    spec: BenchSpec, seed: int, method: str, out: Path
) -> tuple[dict[str, Any], dict[str, SensorError], str]:
    """One method on one seed: writes its result file; returns its record, its errors and
    its log line."""
    clean = read_log(out / "log")
    _, truth = calibration_from("ground-truth", clean)
    log = read_log(out / f"seed{seed}", time_bound_s=0.0)
    cfg = make_config(
        spec.preset, {**spec.overrides, "method": method, "device": spec.device, "seed": seed}
    )
    result = calibrate(log, cfg)
    errors = calibration_errors(
        {k: r.pose() for k, r in result.sensors.items()}, truth, clean.reference
    )
    (out / f"result_{method}_seed{seed}.json").write_text(
        json.dumps(result.model_dump(mode="json"), indent=2)
    )
    record = {
        "seed": seed,
        "method": method,
        "runtime_s": result.runtime_s,
        "device": result.device,
        "errors": errors_json(errors),
    }
    worst = max(errors.values(), key=lambda e: e.rotation_deg)
    line = (
        f"seed {seed} {method}: {result.runtime_s:.0f} s, worst sensor "
        f"{worst.rotation_deg:.2f}° / "
        f"{max(e.translation_cm for e in errors.values()):.1f} cm / "
        f"{max(e.time_ms for e in errors.values()):.1f} ms"
    )
    return record, errors, line


def markdown_table(
    medians: dict[str, dict[str, dict[str, float]]], initial: dict[str, float]
) -> str:
    lines = [
        "| method | sensor | rotation (°) | translation (cm) | time (ms) |",
        "| --- | --- | ---: | ---: | ---: |",
        f"| initial | every sensor | {initial['rotation_deg']:.2f} | "
        f"{initial['translation_cm']:.2f} | {initial['time_ms']:.2f} |",
    ]
    for method, per in medians.items():
        for sid, e in per.items():
            lines.append(
                f"| {method} | {sid} | {e['rotation_deg']:.3f} | "
                f"{e['translation_cm']:.2f} | {e['time_ms']:.2f} |"
            )
    return "\n".join(lines) + "\n"
