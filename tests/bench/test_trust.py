from __future__ import annotations

import json
from pathlib import Path

import torch

from soac.bench.parallel import threads_per_job
from soac.bench.trust import run_trust, scenarios
from soac.synth import SynthConfig
from tests.calib.conftest import TINY_OVERRIDES

BASE = SynthConfig(frames=6, width=64, height=40, supersample=1, seed=4)


def test_scenarios_cover_the_failure_modes() -> None:
    by_name = {s.name: s for s in scenarios(BASE)}
    assert {"good", "straight", "dynamic-unmasked", "bad-prior", "low-overlap"} <= set(by_name)
    assert by_name["straight"].synth.motion == "straight"
    assert by_name["dynamic-unmasked"].synth.dynamic and not by_name["dynamic-unmasked"].synth.masks
    rot, trans, _ = by_name["bad-prior"].perturbation
    # Per-axis errors that compose to 20° and 2 m.
    assert abs(rot * 3**0.5 - 20.0) < 1e-9 and abs(trans * 3**0.5 - 2.0) < 1e-9
    assert by_name["low-overlap"].synth.cameras == 4


def test_trust_table_sets_verdicts_against_error(tmp_path: Path) -> None:
    out = tmp_path / "trust"
    summary = run_trust(
        BASE,
        1,
        out,
        preset="paper",
        device="cpu",
        only=["good", "straight"],
        overrides=TINY_OVERRIDES,
        log_line=lambda _: None,
        good_seeds=2,
    )
    # The good scenario runs its extra seed; the failure mode only the one.
    assert [(r["scenario"], r["seed"]) for r in summary["runs"]] == [
        ("good", 0),
        ("good", 1),
        ("straight", 0),
    ]
    # Six steps of training cannot calibrate: every run is bad, and every one is flagged.
    assert summary["bad_runs"] == 3 and summary["bad_runs_flagged"] == 3
    assert summary["sensor_runs"] == 9
    straight = summary["runs"][2]["sensors"]
    assert all(s["time_offset"] == "kept-prior" for s in straight.values())
    # What each σ was made of is kept beside it.
    for sid, row in summary["runs"][0]["sensors"].items():
        if row["sigma"]:
            parts = row["sigma_parts"]
            assert {"statistical", "optimum_offset", "last_epoch_change"} <= parts.keys(), sid
            assert parts["statistical"]["translation_cm"] <= row["sigma"]["translation_cm"]
    assert all("time_compensation" in s["sigma_parts"] for s in straight.values() if s["sigma"])
    table = (out / "trust.md").read_text()
    assert "| good | 1 |" in table and "| straight | 0 |" in table
    assert "flagged review or unreliable: 3" in table
    assert json.loads((out / "trust.json").read_text())["bad_runs"] == 3
    # Re-assessing from the kept checkpoints reproduces the estimates without retraining;
    # from a first seed on, the table holds that seed's runs and no earlier one's.
    first = (out / "good" / "result_seed1.json").read_text()
    again = run_trust(
        BASE,
        1,
        out,
        preset="paper",
        device="cpu",
        only=["good"],
        overrides=TINY_OVERRIDES,
        reassess=True,
        log_line=lambda _: None,
        first_seed=1,
    )
    a, b = json.loads(first), json.loads((out / "good" / "result_seed1.json").read_text())
    for sid in a["sensors"]:
        assert a["sensors"][sid]["matrix"] == b["sensors"][sid]["matrix"]
    assert [(r["scenario"], r["seed"]) for r in again["runs"]] == [("good", 1)]
    assert again["runs"][0]["sensors"].keys() == summary["runs"][1]["sensors"].keys()


def test_unknown_scenario_is_named(tmp_path: Path, capsys) -> None:
    from soac.cli.main import main

    code = main(["bench", "--trust", "--scenarios", "good,nope", "--out", str(tmp_path)])
    assert code != 0
    assert "nope" in capsys.readouterr().err


def test_good_seeds_needs_the_trust_bench_and_one_seed(tmp_path: Path, capsys) -> None:
    from soac.cli.main import main

    assert main(["bench", "--trust", "--good-seeds", "0", "--out", str(tmp_path)]) != 0
    assert "--good-seeds" in capsys.readouterr().err
    assert main(["bench", "--good-seeds", "3", "--out", str(tmp_path)]) != 0
    assert "--good-seeds" in capsys.readouterr().err


def test_trust_runs_in_parallel_processes_match_the_same_runs_in_one(tmp_path: Path) -> None:
    kwargs = dict(
        preset="paper",
        device="cpu",
        only=["good", "straight"],
        overrides=TINY_OVERRIDES,
        log_line=lambda _: None,
    )
    # The workers run with cpu_count // jobs threads; the assessment's covariance of a
    # six-step run is ill-conditioned enough that another thread count changes its sums'
    # rounding and so its sigma, so the serial runs use the same count.
    threads = torch.get_num_threads()
    torch.set_num_threads(threads_per_job(2))
    try:
        serial = run_trust(BASE, 1, tmp_path / "serial", **kwargs)
    finally:
        torch.set_num_threads(threads)
    lines: list[str] = []
    parallel = run_trust(
        BASE, 1, tmp_path / "parallel", **{**kwargs, "log_line": lines.append}, jobs=2
    )
    assert [(r["scenario"], r["seed"]) for r in parallel["runs"]] == [("good", 0), ("straight", 0)]
    assert parallel["runs"] == serial["runs"]
    assert [line.split(":")[0] for line in lines] == ["good seed 0", "straight seed 0"]
    for name in ("good", "straight"):
        a = json.loads((tmp_path / "serial" / name / "result_seed0.json").read_text())
        b = json.loads((tmp_path / "parallel" / name / "result_seed0.json").read_text())
        assert {k: v["matrix"] for k, v in a["sensors"].items()} == {
            k: v["matrix"] for k, v in b["sensors"].items()
        }
