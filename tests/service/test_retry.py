"""A job whose work horse dies is retried, and the retry resumes from the last checkpoint."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from typing import Any

import pytest

from tests.service.cluster import horses_of
from tests.service.conftest import TINY, Service, start_job, wait_state

pytestmark = pytest.mark.slow


def _horse_pids(service: Service) -> list[int]:
    """This service's work horses only: the children of its workers, which are the children
    of its ``soac serve`` (another pytest process's service has horses of its own)."""
    out = subprocess.run(["pgrep", "-P", str(service.proc.pid)], capture_output=True, text=True)
    return horses_of([int(p) for p in out.stdout.split()])


def test_killed_horse_is_retried_from_its_checkpoint(
    service: Service, drive_log: dict[str, Any]
) -> None:
    config = {**TINY, "epochs": 16, "steps_per_epoch": 4}
    with service.client() as c:
        job = start_job(c, drive_log["id"], config=config)
        deadline = time.monotonic() + 90
        while True:
            got = c.get(f"/v1/jobs/{job['id']}").json()
            if (got["progress"] or {}).get("step", 0) >= 8:  # two checkpoints written
                break
            assert got["state"] in ("queued", "running"), got
            assert time.monotonic() < deadline, got
            time.sleep(0.1)
        pids = _horse_pids(service)
        assert len(pids) == 1, pids
        os.kill(pids[0], signal.SIGKILL)

        done = wait_state(c, job["id"], ("succeeded", "failed"), timeout_s=120)
        assert done["state"] == "succeeded", done
        assert done["attempts"] == 2

    entries = service.redis.xrange(f"soac:events:{job['id']}")
    events = [(f[b"event"].decode(), json.loads(f[b"data"])) for _, f in entries]
    starts = [i for i, (e, d) in enumerate(events) if e == "state" and d["state"] == "running"]
    assert len(starts) == 2
    resumed = next(d for e, d in events[starts[1] :] if e == "progress")
    assert resumed["phase"] == "setup"
    assert resumed["step"] >= 8 and resumed["step"] % 4 == 0
