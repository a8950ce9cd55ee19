"""Cancel: a queued job never runs; a running one stops through the optimizer's should_stop."""

from __future__ import annotations

import json
import time
from typing import Any

import pytest

from tests.service.conftest import LONG, Service, start_job, wait_state, wait_until_stepping
from tests.service.test_webhooks import Receiver

pytestmark = pytest.mark.slow


def test_cancel_running_then_queued(service: Service, drive_log: dict[str, Any]) -> None:
    receiver = Receiver(fail_first=0)
    try:
        _cancel_running_then_queued(service, drive_log, receiver)
    finally:
        receiver.close()


def _cancel_running_then_queued(
    service: Service, drive_log: dict[str, Any], receiver: Receiver
) -> None:
    hook = {"callback_url": receiver.url}
    with service.client() as c:
        running = start_job(c, drive_log["id"], config=LONG, **hook)
        wait_until_stepping(c, running["id"])
        # The only worker is busy, so this one waits in the queue.
        queued = start_job(c, drive_log["id"], config=LONG, **hook)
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

    # Both endings were webhooked, once each: the queued one by the API, the running one by
    # its worker.
    deadline = time.monotonic() + 30
    while len(receiver.deliveries) < 2 and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1)
    sent = sorted((p["data"]["job_id"], p["type"]) for p in map(_payload, receiver.deliveries))
    assert sent == sorted([(queued["id"], "job.cancelled"), (running["id"], "job.cancelled")])


def _payload(delivery: tuple[dict[str, str], bytes, float]) -> dict[str, Any]:
    return dict(json.loads(delivery[1]))
