"""``soac bench --suite``: one preset over a fixed set of scenarios, so that no setting is
fitted to one street.

Each scenario draws its street and its priors from its own seed family (street seed
``family``, prior seeds ``1000 * family + i``), none of them the protocol's seed 0: a
setting that helps only the protocol's street shows as a loss elsewhere. The real
KITTI-360 sample runs the paper's Tab. 3 protocol (LiDAR against the camera, 5° / 0.5 m
per axis off, no time error); its run is left out, and says so, where the sample is absent.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from soac.bench.parallel import side_by_side
from soac.calib import make_config
from soac.calibration import calibration_from, read_result
from soac.evaluate import calibration_errors
from soac.log import copy_log, read_log
from soac.perturb import perturb_manifest
from soac.pipeline import calibrate
from soac.synth import SynthConfig, generate

KITTI360_SEQUENCE = "2013_05_28_drive_0000_sync"
KITTI360_FRAMES = (3000, 3024)
"""The frames of ``../shared/data/kitti360-sample``."""


@dataclass(frozen=True)
class Kitti360Source:
    """Where the real scenario's log comes from: a KITTI-360 folder laid out as the data
    set ships it."""

    root: Path
    sequence: str = KITTI360_SEQUENCE
    frames: tuple[int, int] = KITTI360_FRAMES


@dataclass(frozen=True)
class SuiteScenario:
    name: str
    what: str
    family: int
    """Seeds the street (synthetic scenarios) and, as ``1000 * family + i``, the priors."""
    perturbation: tuple[float, float, float]
    """Per-axis rotation (deg), translation (m) and time (ms) errors of the prior."""
    synth: SynthConfig | None
    """The synthetic log; ``None`` for the real KITTI-360 sample."""

    def prior_seed(self, i: int) -> int:
        return 1000 * self.family + i


PROTOCOL = (5.0, 0.5, 100.0)
"""The paper's synthetic protocol (Sec. 4.2): ±5° / 0.5 m / 100 ms per axis."""
TAB3 = (5.0, 0.5, 0.0)
"""The paper's KITTI-360 protocol (Tab. 3): the LiDAR from the camera, no time error."""


def suite_scenarios(base: SynthConfig, wide: tuple[int, int] = (704, 188)) -> list[SuiteScenario]:
    """The suite, synthetic scenarios derived from ``base`` (its street seed replaced by
    each scenario's family); ``wide`` is the second image size (KITTI-360's aspect)."""

    def street(family: int, **changes: Any) -> SynthConfig:
        return replace(base, seed=family, **changes)

    return [
        SuiteScenario(
            "street", f"{base.width}x{base.height}, 3 cameras + LiDAR", 101, PROTOCOL, street(101)
        ),
        SuiteScenario(
            "street-wide",
            f"{wide[0]}x{wide[1]}, 3 cameras + LiDAR",
            102,
            PROTOCOL,
            street(102, width=wide[0], height=wide[1]),
        ),
        SuiteScenario(
            "five-cameras", "5 cameras (sides added) + LiDAR", 103, PROTOCOL, street(103, cameras=5)
        ),
        SuiteScenario(
            "exposure",
            "each camera at its own exposure (gains 0.7-1.3)",
            104,
            PROTOCOL,
            street(104, exposure_spread=0.3),
        ),
        SuiteScenario(
            "moving-cars", "moving cars, with masks", 105, PROTOCOL, street(105, dynamic=True)
        ),
        SuiteScenario(
            "kitti360",
            "real KITTI-360 sample: image_00 and the Velodyne, 25 frames",
            106,
            TAB3,
            None,
        ),
    ]


def _prepare_log(sc: SuiteScenario, log_dir: Path, kitti: Kitti360Source | None) -> str | None:
    """Writes the scenario's clean log to ``log_dir`` unless it is there; returns why the
    scenario cannot run, or ``None``."""
    if (log_dir / "manifest.json").is_file():
        return None
    if sc.synth is not None:
        generate(log_dir, sc.synth)
        return None
    if kitti is None or not Path(kitti.root).is_dir():
        where = "no sample given (--kitti360)" if kitti is None else f"no folder {kitti.root}"
        return f"not run: {where}"
    from soac.convert.kitti360 import convert_kitti360

    convert_kitti360(kitti.root, kitti.sequence, log_dir, kitti.frames, cameras=("image_00",))
    return None


def run_suite(
    base: SynthConfig,
    out: Path,
    seeds: int = 1,
    preset: str = "cpu",
    device: str = "auto",
    overrides: dict[str, Any] | None = None,
    kitti: Kitti360Source | None = None,
    only: list[str] | None = None,
    wide: tuple[int, int] = (704, 188),
    jobs: int = 1,
    log_line: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Runs every scenario (or those in ``only``) on ``seeds`` prior seeds and writes
    ``suite.json`` and ``suite.md`` to ``out``. A run whose result file is there is read,
    not run again, so an interrupted suite continues where it stopped."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks: list[tuple[SuiteScenario, int]] = []
    skipped: dict[str, str] = {}
    chosen = [sc for sc in suite_scenarios(base, wide) if not only or sc.name in only]
    for sc in chosen:
        log_dir = out / sc.name / "log"
        why = _prepare_log(sc, log_dir, kitti)
        if why is not None:
            skipped[sc.name] = why
            log_line(f"{sc.name}: {why}")
            continue
        clean = read_log(log_dir, time_bound_s=0.0)  # copies keep every frame
        for i in range(seeds):
            seed_dir = out / sc.name / f"seed{i}"
            if not (seed_dir / "manifest.json").is_file():
                manifest = perturb_manifest(clean.manifest, *sc.perturbation, sc.prior_seed(i))
                copy_log(clean, seed_dir, manifest)
            tasks.append((sc, i))
    job = _SuiteJob(out, preset, device, overrides or {})
    rows: list[dict[str, Any]] = []
    for (sc, i), _ in zip(tasks, side_by_side(job.run, tasks, jobs), strict=True):
        row = _row(out, sc, i)
        rows.append(row)
        log_line(
            f"{sc.name} seed {i}: {row['runtime_s']:.0f} s, "
            + ", ".join(
                f"{sid} {s['verdict']} {s['error']['rotation_deg']:.2f}°/"
                f"{s['error']['translation_cm']:.1f}cm/{s['error']['time_ms']:.1f}ms"
                for sid, s in row["sensors"].items()
            )
        )
    summary = {
        "preset": preset,
        "overrides": overrides or {},
        "seeds": seeds,
        "scenarios": [
            {
                "name": sc.name,
                "what": sc.what,
                "family": sc.family,
                "perturbation": list(sc.perturbation),
                "synth": None if sc.synth is None else sc.synth.__dict__,
                "skipped": skipped.get(sc.name),
            }
            for sc in chosen
        ],
        "runs": rows,
    }
    (out / "suite.json").write_text(json.dumps(summary, indent=2))
    (out / "suite.md").write_text(markdown(summary))
    return summary


def _row(out: Path, sc: SuiteScenario, i: int) -> dict[str, Any]:
    clean = read_log(out / sc.name / "log", time_bound_s=0.0)
    _, truth = calibration_from("ground-truth", clean)
    priors = read_log(out / sc.name / f"seed{i}", time_bound_s=0.0).priors()
    prior = calibration_errors(priors, truth, clean.reference)
    result = read_result(out / sc.name / f"result_seed{i}.json")
    errors = calibration_errors(
        {k: r.pose() for k, r in result.sensors.items()}, truth, clean.reference
    )
    return {
        "scenario": sc.name,
        "seed": i,
        "prior_seed": sc.prior_seed(i),
        "runtime_s": result.runtime_s,
        "device": result.device,
        "sensors": {
            sid: {
                "prior_error": asdict(prior[sid]),
                "error": asdict(e),
                "verdict": result.sensors[sid].quality["verdict"],
                "reasons": result.sensors[sid].quality["reasons"],
            }
            for sid, e in errors.items()
        },
    }


@dataclass(frozen=True)
class _SuiteJob:
    """One suite run's settings, sent whole to a worker process."""

    out: Path
    preset: str
    device: str
    overrides: dict[str, Any]

    def run(self, sc: SuiteScenario, i: int) -> None:
        result_file = self.out / sc.name / f"result_seed{i}.json"
        if result_file.is_file():
            return
        cfg = make_config(
            self.preset, {**self.overrides, "device": self.device, "seed": sc.prior_seed(i)}
        )
        result = calibrate(read_log(self.out / sc.name / f"seed{i}", time_bound_s=0.0), cfg)
        result_file.write_text(json.dumps(result.model_dump(mode="json"), indent=2))


def markdown(s: dict[str, Any]) -> str:
    """The suite's table: one row per scenario, seed and sensor, then the scenarios left out."""
    lines = [
        f"Preset `{s['preset']}`"
        + (f" with {json.dumps(s['overrides'])}" if s["overrides"] else "")
        + f", {s['seeds']} prior seed(s) per scenario.",
        "",
        "| scenario | seed | sensor | prior error (°, cm, ms) | error (°, cm, ms) | verdict "
        "| run time (s) |",
        "| --- | ---: | --- | --- | --- | --- | ---: |",
    ]

    def three(e: dict[str, float]) -> str:
        return f"{e['rotation_deg']:.2f}, {e['translation_cm']:.1f}, {e['time_ms']:.1f}"

    for r in s["runs"]:
        for sid, row in r["sensors"].items():
            lines.append(
                f"| {r['scenario']} | {r['seed']} | {sid} | {three(row['prior_error'])} | "
                f"{three(row['error'])} | {row['verdict']} | {r['runtime_s']:.0f} |"
            )
    lines += ["", "| scenario | what | seed family | prior per axis (°, m, ms) |"]
    lines += ["| --- | --- | ---: | --- |"]
    for sc in s["scenarios"]:
        p = sc["perturbation"]
        what = sc["what"] + (f" ({sc['skipped']})" if sc["skipped"] else "")
        lines.append(f"| {sc['name']} | {what} | {sc['family']} | {p[0]:g}, {p[1]:g}, {p[2]:g} |")
    return "\n".join(lines) + "\n"
