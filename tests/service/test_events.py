"""Server-sent events: every progress and state event of a job, in order, then the end."""

from __future__ import annotations

import json
from typing import Any

import pytest

from tests.service.conftest import Service, start_job

pytestmark = pytest.mark.slow


def _read_events(service: Service, job_id: str, headers: dict[str, str] | None = None):
    events: list[tuple[str, str, dict[str, Any]]] = []
    with (
        service.client() as c,
        c.stream("GET", f"/v1/jobs/{job_id}/events", headers=headers or {}) as resp,
    ):
        assert resp.status_code == 200
        assert resp.headers["content-type"].startswith("text/event-stream")
        ev_id, ev, data = "", "message", []
        for line in resp.iter_lines():
            if line == "":
                if data:
                    events.append((ev_id, ev, json.loads("\n".join(data))))
                ev_id, ev, data = "", "message", []
            elif line.startswith("id:"):
                ev_id = line[3:].strip()
            elif line.startswith("event:"):
                ev = line[6:].strip()
            elif line.startswith("data:"):
                data.append(line[5:].strip())
    return events


def _stream_key(ev_id: str) -> tuple[int, int]:
    ms, seq = ev_id.split("-")
    return int(ms), int(seq)


def test_events_arrive_in_order_and_end_with_the_final_state(
    service: Service, drive_log: dict[str, Any]
) -> None:
    with service.client() as c:
        job = start_job(c, drive_log["id"])
    events = _read_events(service, job["id"])
    states = [d["state"] for _, e, d in events if e == "state"]
    assert states[0] == "queued"
    assert "running" in states
    assert states[-1] == "succeeded"
    assert events[-1][1] == "state"
    ids = [_stream_key(i) for i, _, _ in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    steps = [d["step"] for _, e, d in events if e == "progress"]
    assert steps, "no progress events"
    assert steps == sorted(steps)
    assert steps[-1] == events[-2][2]["steps"]
    phases = [d["phase"] for _, e, d in events if e == "progress"]
    assert phases[0] == "setup" and phases[-1] == "done"
    assert "checkpoint" in phases
    first_progress = next(d for _, e, d in events if e == "progress")
    assert {"cam_front_left", "cam_front_right", "lidar_top"} <= set(first_progress["estimates"])

    # A client that reconnects with Last-Event-ID gets only what came after it.
    middle = events[len(events) // 2][0]
    rest = _read_events(service, job["id"], {"Last-Event-ID": middle})
    assert [i for i, _, _ in rest] == [
        i for i, _, _ in events if _stream_key(i) > _stream_key(middle)
    ]
