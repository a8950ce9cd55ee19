"""``soac bench --trust``: does the verdict tell good results from bad ones without ground truth?

Runs SOAC over scenarios that include good cases and the known failure modes (a straight
constant-speed drive, moving objects without masks, very bad priors, a camera with little
overlap), then sets each run's verdict against its actual error.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from soac.bench.parallel import side_by_side
from soac.calib import make_config
from soac.calibration import Calibration, calibration_from, read_result
from soac.evaluate import SensorError, calibration_errors
from soac.log import copy_log, read_log
from soac.perturb import perturb_manifest
from soac.pipeline import calibrate
from soac.synth import SynthConfig, generate
from soac.trust.schema import worst

BAD = SensorError(1.0, 10.0, 10.0)
"""A run with any sensor beyond these must not be ``ok``."""
GOOD = SensorError(0.3, 3.0, 3.0)
"""Runs with every sensor within these should be ``ok``."""


@dataclass(frozen=True)
class Scenario:
    name: str
    synth: SynthConfig
    perturbation: tuple[float, float, float]
    """Per-axis rotation (deg), translation (m) and time (ms) errors of the prior."""
    what: str


def scenarios(base: SynthConfig) -> list[Scenario]:
    # 20° and 2 m composed over three axes: 20/√3 per axis.
    bad = 20.0 / math.sqrt(3)
    return [
        Scenario("good", base, (5.0, 0.5, 100.0), "curve drive, the protocol's ±5°/0.5 m/100 ms"),
        Scenario(
            "small-drift", base, (0.2, 0.02, 2.0), "curve drive, a nearly right prior (re-check)"
        ),
        Scenario(
            "straight",
            replace(base, motion="straight"),
            (5.0, 0.5, 100.0),
            "straight line at constant speed",
        ),
        Scenario(
            "dynamic-unmasked",
            replace(base, dynamic=True, masks=False),
            (5.0, 0.5, 100.0),
            "moving cars, no masks",
        ),
        Scenario("bad-prior", base, (bad, 2.0 / math.sqrt(3), 100.0), "prior off by 20° and 2 m"),
        Scenario(
            "low-overlap",
            replace(base, cameras=4),
            (5.0, 0.5, 100.0),
            "a side camera that shares no view with the reference",
        ),
    ]


@dataclass
class TrustRun:
    scenario: str
    seed: int
    verdict: str
    sensors: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def bad(self) -> bool:
        return any(s["bad"] for s in self.sensors.values())

    @property
    def good(self) -> bool:
        return all(s["good"] for s in self.sensors.values())


def _beyond(e: SensorError, limit: SensorError) -> bool:
    return (
        e.rotation_deg > limit.rotation_deg
        or e.translation_cm > limit.translation_cm
        or e.time_ms > limit.time_ms
    )


def _covered(e: SensorError, q: dict[str, Any]) -> bool | None:
    """Error within 3σ on every parameter the sensor estimated; ``None`` without σ."""
    u = q.get("uncertainty") or {}
    if u.get("rotation_deg") is None or u.get("translation_cm") is None:
        return None
    ok = e.rotation_deg <= 3 * u["rotation_deg"] and e.translation_cm <= 3 * u["translation_cm"]
    if q.get("time_offset") == "estimated" and u.get("time_ms") is not None:
        ok = ok and e.time_ms <= 3 * u["time_ms"]
    return ok


PARTS = (
    "statistical",
    "optimum_offset",
    "last_epoch_change",
    "time_compensation",
    "restart_spread",
    "prior_bound",
)
"""The parts of a quality block's uncertainty kept beside it in the table's JSON, with the
draws' standard error: what a σ was made of, for study once the runs are gone."""


def _parts(q: dict[str, Any]) -> dict[str, Any]:
    parts = {k: q[k] for k in PARTS if q.get(k) is not None}
    draws = q.get("reference_draws") or {}
    if draws.get("standard_error") is not None:
        parts["draws_standard_error"] = draws["standard_error"]
    if draws.get("disagreement") is not None:
        parts["draws_disagreement"] = draws["disagreement"]
    return parts


def sensor_row(e: SensorError, q: dict[str, Any]) -> dict[str, Any]:
    u = q.get("uncertainty") or {}
    return {
        "verdict": q["verdict"],
        "reasons": q["reasons"],
        "error": {
            "rotation_deg": e.rotation_deg,
            "translation_cm": e.translation_cm,
            "time_ms": e.time_ms,
        },
        "sigma": u,
        "sigma_parts": _parts(q),
        "time_offset": q.get("time_offset"),
        "bad": _beyond(e, BAD),
        "good": not _beyond(e, GOOD),
        "covered": _covered(e, q),
    }


def run_trust(
    base: SynthConfig,
    seeds: int,
    out: Path,
    preset: str = "cpu",
    device: str = "auto",
    only: list[str] | None = None,
    reassess: bool = False,
    overrides: dict[str, Any] | None = None,
    log_line: Callable[[str], None] = print,
    jobs: int = 1,
    good_seeds: int | None = None,
    first_seed: int = 0,
) -> dict[str, Any]:
    """Every scenario (or those in ``only``) on ``seeds`` seeds from ``first_seed``, the
    ``good`` scenario on ``good_seeds`` seeds from there where that is given; a run whose
    result file is there is read, not run again. ``first_seed`` lets a later command add
    good seeds to a table without running the earlier ones again.

    The rule that runs within :data:`GOOD` should be ``ok`` needs such runs to count: on
    one seed of each scenario none was (2026-12-20, AMD EPYC), while the protocol's
    seeds 1 and 2, the ``good`` scenario's own, were. ``good_seeds`` adds them without
    repeating every failure mode on every seed. With ``jobs`` > 1 the runs go side by side in
    spawned processes (:func:`soac.bench.parallel.side_by_side`): each is the run it would
    be alone with that many threads (the assessment's sums, rounded otherwise with another
    count, can move an ill-conditioned sigma)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    truths: dict[str, tuple[Calibration, str]] = {}
    tasks: list[tuple[str, int]] = []
    for sc in scenarios(base):
        if only and sc.name not in only:
            continue
        log_dir = out / sc.name / "log"
        if not (log_dir / "manifest.json").is_file():
            generate(log_dir, sc.synth)
        clean = read_log(log_dir, time_bound_s=0.0)  # copies keep every frame
        truths[sc.name] = (calibration_from("ground-truth", clean)[1], clean.reference)
        count = good_seeds if sc.name == "good" and good_seeds else seeds
        for seed in range(first_seed, first_seed + count):
            seed_dir = out / sc.name / f"seed{seed}"
            if not (seed_dir / "manifest.json").is_file():
                copy_log(clean, seed_dir, perturb_manifest(clean.manifest, *sc.perturbation, seed))
            tasks.append((sc.name, seed))
    job = _TrustJob(out, preset, device, overrides or {}, reassess)
    runs: list[TrustRun] = []

    def collect(name: str, seed: int) -> None:
        truth, reference = truths[name]
        result = read_result(out / name / f"result_seed{seed}.json")
        errors = calibration_errors(
            {k: r.pose() for k, r in result.sensors.items()}, truth, reference
        )
        run = TrustRun(
            name,
            seed,
            worst([result.sensors[s].quality["verdict"] for s in errors]),
            {s: sensor_row(e, result.sensors[s].quality) for s, e in errors.items()},
        )
        runs.append(run)
        log_line(
            f"{name} seed {seed}: verdict {run.verdict}, "
            + ", ".join(
                f"{s} {r['verdict']} {r['error']['rotation_deg']:.2f}°/"
                f"{r['error']['translation_cm']:.1f}cm/{r['error']['time_ms']:.1f}ms"
                for s, r in run.sensors.items()
            )
        )

    for (name, seed), _ in zip(tasks, side_by_side(job.run, tasks, jobs), strict=True):
        collect(name, seed)
    summary = summarize(runs)
    write_summary(out, summary)
    return summary


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    """``trust.json`` and ``trust.md`` of a :func:`summarize` result, in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "trust.json").write_text(json.dumps(summary, indent=2))
    (out / "trust.md").write_text(markdown(summary))


@dataclass(frozen=True)
class _TrustJob:
    """One trust run's settings, sent whole to a worker process."""

    out: Path
    preset: str
    device: str
    overrides: dict[str, Any]
    reassess: bool

    def run(self, name: str, seed: int) -> None:
        """Calibrates ``name``'s seed ``seed`` into its result file, unless that file is
        there and this is no reassessment."""
        result_file = self.out / name / f"result_seed{seed}.json"
        if result_file.is_file() and not self.reassess:
            return
        cfg = make_config(self.preset, {**self.overrides, "device": self.device, "seed": seed})
        # With the final checkpoint kept, ``reassess`` recomputes only the quality block
        # (the run resumes at its last step), so the trust model can be revised without
        # retraining.
        result = calibrate(
            read_log(self.out / name / f"seed{seed}", time_bound_s=0.0),
            cfg,
            checkpoint_dir=self.out / name / f"checkpoints_seed{seed}",
            resume=self.reassess,
        )
        result_file.write_text(json.dumps(result.model_dump(mode="json"), indent=2))


def summarize(runs: list[TrustRun]) -> dict[str, Any]:
    bad = [r for r in runs if r.bad]
    good = [r for r in runs if r.good]
    rows = [s for r in runs for s in r.sensors.values()]
    judged = [s for s in rows if s["covered"] is not None]
    table: dict[str, dict[str, int]] = {}
    for r in runs:
        cls = "bad" if r.bad else ("good" if r.good else "between")
        table.setdefault(cls, {"ok": 0, "review": 0, "unreliable": 0})[r.verdict] += 1
    return {
        "criteria": {"bad": BAD.__dict__, "good": GOOD.__dict__},
        "runs": [r.__dict__ | {"bad": r.bad, "good": r.good} for r in runs],
        "verdict_by_error": table,
        "bad_runs": len(bad),
        "bad_runs_flagged": sum(r.verdict != "ok" for r in bad),
        "good_runs": len(good),
        "good_runs_ok": sum(r.verdict == "ok" for r in good),
        "sensor_runs": len(rows),
        "sensor_runs_with_sigma": len(judged),
        "sensor_runs_covered": sum(bool(s["covered"]) for s in judged),
    }


def markdown(s: dict[str, Any]) -> str:
    lines = [
        "| scenario | seed | run verdict | sensor | verdict | error (°, cm, ms) | 3σ (°, cm, ms) "
        "| within 3σ |",
        "| --- | ---: | --- | --- | --- | --- | --- | --- |",
    ]

    def f(v: float | None) -> str:
        return "–" if v is None else f"{v:.2f}"

    for r in s["runs"]:
        for sid, row in r["sensors"].items():
            e, u = row["error"], row["sigma"]
            three = [
                None if u.get(k) is None else 3 * u[k]
                for k in ("rotation_deg", "translation_cm", "time_ms")
            ]
            lines.append(
                f"| {r['scenario']} | {r['seed']} | {r['verdict']} | {sid} | {row['verdict']} | "
                f"{e['rotation_deg']:.2f}, {e['translation_cm']:.1f}, {e['time_ms']:.1f} | "
                f"{', '.join(f(v) for v in three)} | "
                f"{'–' if row['covered'] is None else ('yes' if row['covered'] else 'no')} |"
            )
    lines += ["", "| actual error | ok | review | unreliable |", "| --- | ---: | ---: | ---: |"]
    for cls in ("good", "between", "bad"):
        c = s["verdict_by_error"].get(cls, {"ok": 0, "review": 0, "unreliable": 0})
        lines.append(f"| {cls} | {c['ok']} | {c['review']} | {c['unreliable']} |")
    lines += [
        "",
        f"- runs beyond 1°/10 cm/10 ms on some sensor: {s['bad_runs']}, flagged review or "
        f"unreliable: {s['bad_runs_flagged']}",
        f"- runs within 0.3°/3 cm/3 ms on every sensor: {s['good_runs']}, ok: {s['good_runs_ok']}",
        f"- sensor-runs with an uncertainty: {s['sensor_runs_with_sigma']} of {s['sensor_runs']}, "
        f"error within 3σ: {s['sensor_runs_covered']}",
    ]
    return "\n".join(lines) + "\n"
