"""Kill and restart every part of the service while jobs run; check each job ends once.

    .venv/bin/python benchmarks/chaos.py [--jobs 8] [--kills 20] [--out chaos-output]

Runs a real ``redis-server``, the API and two workers (``tests/service/cluster.py``), submits
tiny calibration jobs, and meanwhile SIGKILLs a worker (with its horse) every few seconds
(replacing it at once), restarts Redis twice (once gracefully, once by SIGKILL) and the API
twice. At the end every job must be in a terminal state with exactly one terminal event in
its stream, a result file if it succeeded and an error if it failed. Prints the counts and
writes them to ``OUT/chaos.json``.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.private_service import upload_ready
from service.storage import Storage
from soac.log import copy_log, pack_directory, read_log
from soac.perturb import perturb_manifest
from soac.synth import SynthConfig, generate
from tests.calib.conftest import TINY_OVERRIDES
from tests.service.cluster import TERMINAL, Cluster


def make_archive(root: Path) -> Path:
    cfg = SynthConfig(cameras=3, lidar=True, frames=6, width=64, height=40, supersample=1, seed=2)
    clean = read_log(generate(root / "clean", cfg).root)
    manifest = perturb_manifest(clean.manifest, 5.0, 0.5, 100.0, seed=0)
    return pack_directory(copy_log(clean, root / "perturbed", manifest), root / "log.tar.gz")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--every-s", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("chaos-output"))
    args = ap.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(0)
    env = {
        "SOAC_WORKER_HEARTBEAT_S": "2",
        "SOAC_REAPER_INTERVAL_S": "0.5",
        "SOAC_JOB_RETRIES": "25",
        "SOAC_JOB_RETRY_DELAYS_S": "[0]",
    }
    cluster = Cluster(out / "cluster", env).start(workers=2)
    config = {**TINY_OVERRIDES, "epochs": 20, "steps_per_epoch": 4}
    counts: dict[str, Any] = {"worker_kills": 0, "redis_restarts": 0, "redis_crashes": 0,
                              "api_restarts": 0}  # fmt: skip
    started = time.monotonic()
    try:
        archive = make_archive(out / "log")
        with cluster.client(120) as http:
            log_id = upload_ready(http, archive.read_bytes())["id"]
            jobs = []
            for _ in range(args.jobs):
                body = {"drive_log_id": log_id, "preset": "paper", "config": config}
                r = http.post("/v1/jobs", json=body)
                r.raise_for_status()
                jobs.append(r.json()["id"])

        def states() -> dict[str, str]:
            try:
                with cluster.client(10) as http:
                    return {j: http.get(f"/v1/jobs/{j}").json()["state"] for j in jobs}
            except Exception:
                return {}

        next_fault = time.monotonic() + args.every_s
        deadline = time.monotonic() + 1800
        while time.monotonic() < deadline:
            now_states = states()
            if now_states and all(s in TERMINAL for s in now_states.values()):
                break
            if time.monotonic() >= next_fault and counts["worker_kills"] < args.kills:
                # Prefer a worker that is running a job: that is the fault that matters.
                victims = cluster.busy_workers()
                victim = rng.choice(victims or list(cluster.workers))
                cluster.kill_worker(victim)
                cluster.start_worker()
                counts["worker_kills"] += 1
                k = counts["worker_kills"]
                if k == 5 or k == 12:
                    cluster.stop_api(kill=k == 12)
                    cluster.start_api()
                    counts["api_restarts"] += 1
                if k == 8:
                    cluster.restart_redis()
                    counts["redis_restarts"] += 1
                if k == 16:
                    cluster.restart_redis(crash=True)
                    counts["redis_crashes"] += 1
                next_fault = time.monotonic() + args.every_s * rng.uniform(0.6, 1.4)
            time.sleep(0.5)

        report = []
        with cluster.client(30) as http:
            for j in jobs:
                rec = http.get(f"/v1/jobs/{j}").json()
                ends = cluster.end_events(j)
                has_result = Storage(cluster.data_dir).result_path(j).is_file()
                report.append({"job": j, "state": rec["state"], "attempts": rec["attempts"],
                               "terminal_events": ends, "result": has_result,
                               "error": rec["error"]})  # fmt: skip
    finally:
        cluster.stop()
    ok = all(
        r["state"] in TERMINAL
        and len(r["terminal_events"]) == 1
        and r["terminal_events"][0] == r["state"]
        and (r["result"] if r["state"] == "succeeded" else bool(r["error"]))
        for r in report
    )
    summary = {
        **counts,
        "jobs": len(report),
        "succeeded": sum(r["state"] == "succeeded" for r in report),
        "failed": sum(r["state"] == "failed" for r in report),
        "not_ended": sum(r["state"] not in TERMINAL for r in report),
        "attempts": [r["attempts"] for r in report],
        "every_job_ended_exactly_once": ok,
        "wall_s": round(time.monotonic() - started, 1),
        "jobs_detail": report,
    }
    (out / "chaos.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "jobs_detail"}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
