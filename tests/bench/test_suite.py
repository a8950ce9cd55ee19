from __future__ import annotations

import json
from pathlib import Path

import pytest

from soac.bench.suite import Kitti360Source, run_suite, suite_scenarios
from soac.cli.main import main
from soac.log import read_log
from soac.synth import SynthConfig
from tests.calib.conftest import TINY_OVERRIDES
from tests.real_data import KITTI360, require

BASE = SynthConfig(frames=6, width=64, height=40, supersample=1, seed=4)
WIDE = (88, 24)


def test_every_scenario_has_its_own_streets_and_priors() -> None:
    suite = suite_scenarios(BASE, WIDE)
    names = [s.name for s in suite]
    assert names == ["street", "street-wide", "five-cameras", "exposure", "moving-cars", "kitti360"]
    families = [s.family for s in suite]
    assert len(set(families)) == len(families)
    synth = [s.synth for s in suite if s.synth is not None]
    # No street is the protocol's (seed 0) nor the base's, and no two share one.
    seeds = [c.seed for c in synth]
    assert len(set(seeds)) == len(seeds) and 0 not in seeds and BASE.seed not in seeds
    prior_seeds = {s.prior_seed(i) for s in suite for i in range(5)}
    assert len(prior_seeds) == 5 * len(suite)
    by = {s.name: s for s in suite}
    assert (by["street-wide"].synth.width, by["street-wide"].synth.height) == WIDE
    assert by["five-cameras"].synth.cameras == 5
    assert by["exposure"].synth.exposure_spread > 0
    assert by["moving-cars"].synth.dynamic and by["moving-cars"].synth.masks
    # The real sample: the paper's Tab. 3, no time error.
    assert by["kitti360"].synth is None and by["kitti360"].perturbation == (5.0, 0.5, 0.0)


def test_the_suite_runs_its_scenarios_into_one_table(tmp_path: Path) -> None:
    lines: list[str] = []
    summary = run_suite(
        BASE,
        tmp_path,
        seeds=1,
        preset="paper",
        device="cpu",
        overrides={**TINY_OVERRIDES, "epochs": 1},
        kitti=Kitti360Source(require(KITTI360), frames=(3000, 3007)),
        only=["exposure", "kitti360"],
        wide=WIDE,
        log_line=lines.append,
    )
    assert [(r["scenario"], r["seed"]) for r in summary["runs"]] == [
        ("exposure", 0),
        ("kitti360", 0),
    ]
    kitti = summary["runs"][1]["sensors"]
    assert list(kitti) == ["velodyne"]
    # Tab. 3's priors: 5° and 0.5 m on each axis, the time exact.
    prior = kitti["velodyne"]["prior_error"]
    assert prior["rotation_deg"] > 5.0 and prior["translation_cm"] == pytest.approx(86.6, abs=0.1)
    assert prior["time_ms"] == 0.0
    for run in summary["runs"]:
        assert run["runtime_s"] > 0
        for row in run["sensors"].values():
            assert row["verdict"] in ("ok", "review", "unreliable")
    exposure = read_log(tmp_path / "exposure" / "seed0", time_bound_s=0.0)
    assert exposure.manifest.name.endswith("s104")
    table = (tmp_path / "suite.md").read_text()
    assert "| kitti360 | 0 | velodyne |" in table and "| exposure | 0 | cam_front_left |" in table
    assert json.loads((tmp_path / "suite.json").read_text())["runs"] == summary["runs"]
    assert any(line.startswith("kitti360 seed 0:") for line in lines)
    # A suite run again reads its results instead of calibrating again.
    before = (tmp_path / "kitti360" / "result_seed0.json").stat().st_mtime_ns
    again = run_suite(
        BASE,
        tmp_path,
        preset="paper",
        device="cpu",
        overrides={**TINY_OVERRIDES, "epochs": 1},
        kitti=Kitti360Source(KITTI360, frames=(3000, 3007)),
        only=["kitti360"],
        wide=WIDE,
        log_line=lambda _: None,
    )
    assert (tmp_path / "kitti360" / "result_seed0.json").stat().st_mtime_ns == before
    assert again["runs"] == summary["runs"][1:]


def test_without_the_sample_the_real_scenario_says_why(tmp_path: Path) -> None:
    summary = run_suite(
        BASE, tmp_path, only=["kitti360"], kitti=None, wide=WIDE, log_line=lambda _: None
    )
    assert summary["runs"] == []
    assert "not run: no sample given" in summary["scenarios"][0]["skipped"]
    assert "not run: no sample given" in (tmp_path / "suite.md").read_text()


def test_the_command_refuses_unknown_scenarios_and_misplaced_flags(tmp_path: Path, capsys) -> None:
    assert main(["bench", "--suite", "--scenarios", "nowhere", "--out", str(tmp_path)]) == 1
    assert "--scenarios: unknown nowhere" in capsys.readouterr().err
    assert main(["bench", "--kitti360", str(tmp_path), "--out", str(tmp_path)]) == 1
    assert "--kitti360 is for the suite" in capsys.readouterr().err
    missing = tmp_path / "absent"
    assert main(["bench", "--suite", "--kitti360", str(missing), "--out", str(tmp_path)]) == 1
    assert f"--kitti360 {missing}: not a folder" in capsys.readouterr().err
    assert main(["bench", "--suite", "--trust", "--out", str(tmp_path)]) == 1
    assert "choose one" in capsys.readouterr().err
