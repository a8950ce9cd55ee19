"""Load on one machine: pollers and uploads together, then one 2 GB upload's memory.

    .venv/bin/python benchmarks/load.py [--pollers 50] [--rate-hz 0] [--burst] [--uploaders 4]
                                        [--seconds 60] [--big-gb 2] [--no-big]

Starts a private redis-server and ``soac serve --workers 0`` in a temporary directory, then

1. for ``--seconds``: ``--pollers`` clients poll ``GET /v1/jobs/{id}`` (each at most
   ``--rate-hz`` times a second, out of step with each other unless ``--burst``; 0: back
   to back) and ``--uploaders``
   clients post a small valid drive log (and delete it) in a loop; prints per kind the
   request count, errors (non-2xx or transport failures), median and 99th percentile;
2. streams one ``--big-gb`` archive (the small log plus an unnamed padding member, which the
   spec allows) to ``POST /v1/drive-logs`` while sampling the API process's resident memory
   every 20 ms; prints the peak growth over the idle process (the target: under 100 MB).
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import statistics
import sys
import tarfile
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import aiohttp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.private_service import Served, percentile, serve, small_archive, upload_ready
from tests.service.hostile import Filler


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


async def mixed_load(
    srv: Served,
    job_id: str,
    archive: bytes,
    pollers: int,
    uploaders: int,
    seconds: float,
    rate_hz: float = 0.0,
    burst: bool = False,
) -> dict[str, dict[str, float]]:
    stats: dict[str, list[float]] = {"poll": [], "upload": []}
    errors = {"poll": 0, "upload": 0}
    kinds: dict[str, dict[str, int]] = {"poll": {}, "upload": {}}

    def failed(kind: str, what: str) -> None:
        errors[kind] += 1
        kinds[kind][what] = kinds[kind].get(what, 0) + 1

    async with srv.async_client(pollers + uploaders + 4, 120.0) as c:
        stop = time.monotonic() + seconds

        async def poller(phase: float) -> None:
            period = 1.0 / rate_hz if rate_hz > 0 else 0.0
            # Independent clients poll out of step: each starts at its own phase of the period.
            next_at = time.monotonic() + phase * period
            if period and not burst:
                await asyncio.sleep(phase * period)
            while time.monotonic() < stop:
                if period:
                    next_at += period
                t0 = time.perf_counter()
                try:
                    async with c.get(f"/v1/jobs/{job_id}") as r:
                        await r.read()
                        if r.status != 200:
                            failed("poll", f"HTTP {r.status}")
                except (aiohttp.ClientError, TimeoutError) as exc:
                    failed("poll", type(exc).__name__)
                stats["poll"].append(time.perf_counter() - t0)
                if period:
                    await asyncio.sleep(max(0.0, next_at - time.monotonic()))

        async def uploader() -> None:
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                try:
                    gz = {"Content-Type": "application/gzip"}
                    async with c.post("/v1/drive-logs", data=archive, headers=gz) as r:
                        body = await r.json(content_type=None)
                        status = r.status
                    if status == 202:
                        async with c.delete(f"/v1/drive-logs/{body['id']}") as d:
                            await d.read()
                    else:
                        failed("upload", f"HTTP {status}")
                except (aiohttp.ClientError, TimeoutError) as exc:
                    failed("upload", type(exc).__name__)
                stats["upload"].append(time.perf_counter() - t0)

        phases = [0.0 if burst else i / pollers for i in range(pollers)]
        await asyncio.gather(*(poller(phase) for phase in phases),
                             *(uploader() for _ in range(uploaders)))  # fmt: skip
    out = {}
    for kind, lat in stats.items():
        ms = [v * 1e3 for v in lat]
        out[kind] = {
            "requests": len(ms),
            "errors": errors[kind],
            "error_kinds": kinds[kind],
            "rate_per_s": len(ms) / seconds,
            "median_ms": statistics.median(ms) if ms else float("nan"),
            "p99_ms": percentile(ms, 99) if ms else float("nan"),
        }
    return out


def big_archive(small_folder: Path, path: Path, size: int) -> Path:
    """An uncompressed tar: the small log and one ``size``-byte unnamed member."""
    with tarfile.open(path, "w") as tf:
        for p in sorted(small_folder.rglob("*")):
            tf.add(p, arcname=str(p.relative_to(small_folder)), recursive=False)
        info = tarfile.TarInfo("sensors/cam_front/padding.bin")
        info.size = size
        tf.addfile(info, io.BufferedReader(Filler(size, os.urandom(1 << 20)), 1 << 20))
    return path


def stream(path: Path, chunk: int = 1 << 20) -> Iterator[bytes]:
    with path.open("rb") as f:
        while data := f.read(chunk):
            yield data


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pollers", type=int, default=50)
    ap.add_argument("--rate-hz", type=float, default=0.0, help="polls per second per poller")
    ap.add_argument(
        "--burst",
        action="store_true",
        help="every poller polls at the same instant (default: spread over the period)",
    )
    ap.add_argument("--uploaders", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--big-gb", type=float, default=2.0)
    ap.add_argument("--no-big", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="soac-load-", dir=os.environ.get("TMPDIR")) as tmp:
        root = Path(tmp)
        folder, archive = small_archive(root)
        with serve(root, workers=0) as srv, srv.client(600) as c:
            log = upload_ready(c, archive)
            # No worker runs, so the job stays queued: polls read a live, queued job.
            job = c.post("/v1/jobs", json={"drive_log_id": log["id"]}).json()
            load = (args.pollers, args.uploaders, args.seconds, args.rate_hz, args.burst)
            api0, client0 = cpu_s(srv.proc.pid), time.process_time()
            res = asyncio.run(mixed_load(srv, job["id"], archive, *load))
            api, client = cpu_s(srv.proc.pid) - api0, time.process_time() - client0
            for kind, r in res.items():
                print(
                    f"{kind}: {r['requests']} requests in {args.seconds:.0f} s "
                    f"({r['rate_per_s']:.0f}/s), "
                    f"{r['errors']} errors {r['error_kinds'] or ''}, "
                    f"median {r['median_ms']:.1f} ms, "
                    f"p99 {r['p99_ms']:.1f} ms"
                )
            done_requests = sum(r["requests"] for r in res.values())
            print(
                f"CPU: API process {api:.1f} s ({api / max(done_requests, 1) * 1e3:.2f} ms a "
                f"request), the clients {client:.1f} s, over {args.seconds:.0f} s on "
                f"{os.cpu_count()} cores"
            )
            if args.no_big:
                return 0
            size = int(args.big_gb * (1 << 30))
            big = big_archive(folder, root / "big.tar", size)
            base = rss_bytes(srv.proc.pid)
            peak = [base]
            done = threading.Event()

            def sample() -> None:
                while not done.is_set():
                    peak[0] = max(peak[0], rss_bytes(srv.proc.pid))
                    time.sleep(0.02)

            threading.Thread(target=sample, daemon=True).start()
            t0 = time.perf_counter()
            r = c.post("/v1/drive-logs", content=stream(big),
                       headers={"Content-Type": "application/x-tar"})  # fmt: skip
            took = time.perf_counter() - t0
            done.set()
            print(
                f"{big.stat().st_size / (1 << 30):.2f} GiB upload: HTTP {r.status_code} in "
                f"{took:.1f} s; API resident memory {base / 2**20:.0f} MiB idle, peak "
                f"{peak[0] / 2**20:.0f} MiB, growth {(peak[0] - base) / 2**20:.1f} MiB"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
