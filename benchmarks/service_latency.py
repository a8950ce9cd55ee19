"""Service latency on this machine: job start on an idle worker, and polling under load.

    .venv/bin/python benchmarks/service_latency.py [--pollers 50] [--seconds 20] [--starts 5]

Starts its own private redis-server and ``soac serve`` (one worker) in a temporary data
directory, uploads a small synthetic log, then measures

1. POST /v1/jobs → the job running: the job record's ``created_at`` to ``started_at``
   (the worker spawned a work horse and took the job) over ``--starts`` tiny jobs, each
   on an idle worker;
2. GET /v1/jobs/{id} latency with ``--pollers`` concurrent clients for ``--seconds``,
   first of a finished job with the worker idle, then of a running job while the worker
   trains on the same cores: median, p90, p99, max. The pollers run on this machine too.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.private_service import Served, percentile, serve, small_archive, upload_ready
from tests.calib.conftest import TINY_OVERRIDES as TINY


def wait_state(c: httpx.Client, job_id: str, states: set[str]) -> dict:
    while True:
        job = c.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in states:
            return job
        time.sleep(0.1)


async def poll(srv: Served, job_id: str, n: int, seconds: float) -> list[float]:
    lat: list[float] = []
    async with srv.async_client(n, 30.0) as c:
        stop = time.monotonic() + seconds

        async def one() -> None:
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                async with c.get(f"/v1/jobs/{job_id}") as r:
                    await r.read()
                lat.append(time.perf_counter() - t0)
                r.raise_for_status()

        await asyncio.gather(*(one() for _ in range(n)))
    return lat


def report(lat: list[float], args: argparse.Namespace, what: str) -> None:
    ms = [v * 1e3 for v in lat]
    print(
        f"GET /v1/jobs/{{id}} of {what}, {args.pollers} concurrent pollers for "
        f"{args.seconds:.0f} s: {len(ms)} requests ({len(ms) / args.seconds:.0f}/s), "
        f"median {statistics.median(ms):.1f} ms, p90 {percentile(ms, 90):.1f} ms, "
        f"p99 {percentile(ms, 99):.1f} ms, max {max(ms):.1f} ms"
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pollers", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--starts", type=int, default=5)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="soac-bench-") as tmp:
        root = Path(tmp)
        _, archive = small_archive(root)
        with serve(root, workers=1) as srv, srv.client() as c:
            log = upload_ready(c, archive)
            starts = []
            for _ in range(args.starts):
                time.sleep(1.0)  # the worker is idle, waiting on the queue
                body = {"drive_log_id": log["id"], "preset": "paper", "config": TINY}
                job = c.post("/v1/jobs", json=body).json()
                job = wait_state(c, job["id"], {"succeeded", "failed"})
                created = datetime.fromisoformat(job["created_at"])
                started = datetime.fromisoformat(job["started_at"])
                starts.append((started - created).total_seconds())
            print(
                f"POST /v1/jobs -> running on an idle worker over {len(starts)} jobs: "
                f"median {statistics.median(starts):.2f} s, "
                f"min {min(starts):.2f} s, max {max(starts):.2f} s"
            )
            lat = asyncio.run(poll(srv, job["id"], args.pollers, args.seconds))
            report(lat, args, "a finished job, idle worker")
            # Long enough to outlast the polling, within the service's bounds on a request.
            long = {**TINY, "epochs": 80, "steps_per_epoch": 25}
            resp = c.post(
                "/v1/jobs", json={"drive_log_id": log["id"], "preset": "paper",
                                  "config": long},
            )  # fmt: skip
            resp.raise_for_status()
            job = resp.json()
            wait_state(c, job["id"], {"running"})
            lat = asyncio.run(poll(srv, job["id"], args.pollers, args.seconds))
            c.post(f"/v1/jobs/{job['id']}:cancel")
            report(lat, args, "a running job, the worker training on the same cores")
            wait_state(c, job["id"], {"cancelled", "failed", "succeeded"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
