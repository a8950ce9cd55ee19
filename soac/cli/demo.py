"""``make demo``'s second half: the whole product on this machine.

Starts ``soac serve`` (private Redis, API, one worker), makes an API key, uploads the
drive log, starts a job, follows its progress, prints the per-sensor result with its error
against the log's ground truth, saves result and previews, and stops everything.

    python -m soac.cli.demo LOG --out DIR [--preset cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from service.auth import create_key
from service.redis_server import free_port
from service.serve import wait_ready
from service.storage import Storage
from soac.calibration import calibration_from
from soac.cli.common import console
from soac.cli.service import print_result
from soac.client import SoacClient
from soac.evaluate import calibration_errors
from soac.log import read_log


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m soac.cli.demo")
    ap.add_argument("log", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--preset", default="cpu", choices=("paper", "cpu", "gpu"))
    args = ap.parse_args(argv)

    t_start = time.monotonic()
    data_dir = args.out / "service"
    shutil.rmtree(data_dir, ignore_errors=True)
    key = create_key(Storage(data_dir), "demo")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if k != "SOAC_REDIS_URL"}
    serve_log = (args.out / "serve.log").open("wb")
    cmd = [sys.executable, "-m", "soac.cli.main", "serve", "--port", str(port),
           "--data-dir", str(data_dir), "--workers", "1"]  # fmt: skip
    console.print(f"$ soac serve --port {port} --data-dir {data_dir} --workers 1")
    proc = subprocess.Popen(cmd, env=env, stdout=serve_log, stderr=subprocess.STDOUT)
    try:
        wait_ready(url, proc)
        console.print(f"service ready at {url} after {time.monotonic() - t_start:.1f} s")
        with SoacClient(url, key) as client:
            log = client.upload(args.log)
            console.print(
                f"uploaded drive log {log['id']} ({log['name']}, vehicle {log['vehicle_id']}, "
                f"{log['size_bytes'] / 1e6:.1f} MB)"
            )
            job = client.submit(log["id"], preset=args.preset)
            console.print(f"job {job['id']} {job['state']} (preset {args.preset})")
            job = client.wait(job["id"], progress=True)
            created = datetime.fromisoformat(job["created_at"])
            started = datetime.fromisoformat(job["started_at"])
            finished = datetime.fromisoformat(job["finished_at"])
            console.print(
                f"job {job['id']} {job['state']}: queued→running "
                f"{(started - created).total_seconds():.2f} s, running→done "
                f"{(finished - started).total_seconds():.1f} s"
            )
            if job["state"] != "succeeded":
                console.print(f"error: {job['error']}")
                return 1
            result = client.result(job["id"])
            (args.out / "result.json").write_text(json.dumps(result, indent=2))
            local = read_log(args.log)
            gt = local.ground_truth()
            _, estimate = calibration_from(args.out / "result.json", local)
            errors = calibration_errors(estimate, gt, local.reference) if gt else None
            print_result(result, errors)
            if gt:
                prior_err = calibration_errors(local.priors(), gt, local.reference)
                for sid, e in prior_err.items():
                    console.print(
                        f"  prior error {sid}: {e.rotation_deg:.3f}° {e.translation_cm:.2f} cm "
                        f"{e.time_ms:.2f} ms"
                    )
            for path in client.download_previews(job["id"], args.out):
                console.print(f"preview {path}")
            console.print(f"result {args.out / 'result.json'}")
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
        serve_log.close()
    console.print(f"demo service part: {time.monotonic() - t_start:.1f} s; service stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
