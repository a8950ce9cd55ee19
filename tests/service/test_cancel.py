"""Cancel: a queued job never runs; a running one stops through the optimizer's should_stop."""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.service.conftest import LONG, Service, start_job, wait_state, wait_until_stepping

pytestmark = pytest.mark.slow


def test_cancel_running_then_queued(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        running = start_job(c, drive_log["id"], config=LONG)
        wait_until_stepping(c, running["id"])
        # The only worker is busy, so this one waits in the queue.
        queued = start_job(c, drive_log["id"], config=LONG)
        assert c.get(f"/v1/jobs/{queued['id']}").json()["queue_position"] == 0

        resp = c.post(f"/v1/jobs/{queued['id']}:cancel")
        assert resp.status_code == 200, resp.text
        assert resp.json()["state"] == "cancelled"

        t0 = time.monotonic()
        resp = c.post(f"/v1/jobs/{running['id']}:cancel")
        assert resp.status_code == 202, resp.text
        assert resp.json()["cancel_requested"] is True
        done = wait_state(c, running["id"], ("cancelled", "failed", "succeeded"), timeout_s=30)
        stop_s = time.monotonic() - t0
        assert done["state"] == "cancelled", done
        assert stop_s < 15.0, f"stop took {stop_s:.1f} s"
        assert 0 < done["progress"]["step"] < done["progress"]["steps"]
        # The stopped run left its checkpoint behind (a resubmission could resume from it).
        assert any(service.storage.checkpoint_dir(running["id"]).iterdir())

        # The worker is free again and skips the cancelled job: it never starts.
        after = start_job(c, drive_log["id"])
        assert wait_state(c, after["id"], ("succeeded", "failed"))["state"] == "succeeded"
        never = c.get(f"/v1/jobs/{queued['id']}").json()
        assert never["state"] == "cancelled"
        assert never["started_at"] is None and never["attempts"] == 0

        assert c.post(f"/v1/jobs/{running['id']}:cancel").status_code == 409
        assert c.post(f"/v1/jobs/{after['id']}:cancel").status_code == 409
        assert c.get(f"/v1/jobs/{running['id']}/result").status_code == 409
        assert c.post(f"/v1/jobs/{running['id']}:accept").status_code == 409
