from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from soac.bench.parallel import threads_per_job
from soac.bench.protocol import BenchSpec, run_protocol
from soac.cli.main import main
from soac.synth import SynthConfig
from tests.calib.conftest import TINY_OVERRIDES

BASE = SynthConfig(frames=6, width=64, height=40, supersample=1, seed=4)


def test_the_protocol_runs_every_method_on_every_seed_with_the_overrides(tmp_path: Path) -> None:
    spec = BenchSpec(
        seeds=2,
        methods=("soac", "moisst"),
        preset="paper",
        device="cpu",
        synth=BASE,
        overrides={**TINY_OVERRIDES, "quality": False},
    )
    summary = run_protocol(spec, tmp_path, log_line=lambda _: None)
    runs = summary["runs"]
    assert [(r["seed"], r["method"]) for r in runs] == [
        (0, "soac"),
        (0, "moisst"),
        (1, "soac"),
        (1, "moisst"),
    ]
    assert summary["spec"]["overrides"]["epochs"] == TINY_OVERRIDES["epochs"]
    # The overrides reached the runs: quality off leaves every sensor's block empty.
    result = json.loads((tmp_path / "result_soac_seed1.json").read_text())
    assert all(not s["quality"] for s in result["sensors"].values())
    assert set(summary["medians"]) == {"soac", "moisst"}
    assert (tmp_path / "boxplots.png").stat().st_size > 0
    assert "| soac | overall |" in (tmp_path / "summary.md").read_text()


def test_runs_in_parallel_processes_match_the_same_runs_in_one(tmp_path: Path) -> None:
    spec = BenchSpec(
        seeds=2,
        first_seed=3,
        methods=("soac",),
        preset="paper",
        device="cpu",
        synth=BASE,
        overrides={**TINY_OVERRIDES, "quality": False},
    )
    # Float sums depend on the thread count: the serial runs take the threads each of the
    # two parallel processes gets, so that the comparison can be exact on any machine.
    before = torch.get_num_threads()
    torch.set_num_threads(threads_per_job(2))
    try:
        serial = run_protocol(spec, tmp_path / "serial", log_line=lambda _: None)
    finally:
        torch.set_num_threads(before)
    lines: list[str] = []
    parallel = run_protocol(
        BenchSpec(**{**spec.__dict__, "jobs": 2}), tmp_path / "parallel", log_line=lines.append
    )
    assert [r["seed"] for r in parallel["runs"]] == [3, 4]
    assert [r["errors"] for r in parallel["runs"]] == [r["errors"] for r in serial["runs"]]
    assert parallel["medians"] == serial["medians"]
    assert parallel["spec"]["first_seed"] == 3
    assert sum("seed 3 soac" in line or "seed 4 soac" in line for line in lines) == 2
    assert sorted(p.name for p in (tmp_path / "parallel").glob("seed*")) == ["seed3", "seed4"]


@pytest.mark.parametrize(
    ("content", "named"), [('{"epochs": 0}', "epochs"), ("[1]", "JSON object"), ("{", "JSON")]
)
def test_a_bad_bench_config_is_refused_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, named: str
) -> None:
    cfg = tmp_path / "overrides.json"
    cfg.write_text(content)
    out = tmp_path / "bench"
    code = main(["bench", "--config", str(cfg), "--out", str(out), "--device", "cpu"])
    _, err = capsys.readouterr()
    assert code != 0
    assert named in err and str(cfg) in err
    assert not out.exists()
