"""Page tokens: unit cases on records, then a walk through a running service's job list
while jobs keep arriving."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from service.paging import BadPageToken, page, token_of
from tests.service.conftest import TINY, Service, upload

T0 = datetime(2026, 12, 23, tzinfo=UTC)


@dataclass(frozen=True)
class Item:
    id: str
    created_at: datetime


def _items(n: int) -> list[Item]:
    # Newest first; two share a time, so the id breaks the tie as the storage sorts.
    made = [Item(f"i{k:02d}", T0 + timedelta(seconds=k // 2)) for k in range(n)]
    return sorted(made, key=lambda i: (i.created_at, i.id), reverse=True)


def test_pages_cover_the_list_once_in_order() -> None:
    items = _items(7)
    seen, token = [], None
    while True:
        chosen, token = page(items, token, 3)
        seen += chosen
        if token is None:
            break
    assert seen == items
    assert page(items, None, 7) == (items, None)
    assert page([], None, 5) == ([], None)


def test_an_arrival_shifts_nothing_after_the_first_page() -> None:
    items = _items(6)
    _, token = page(items, None, 2)
    newer = [Item("new", T0 + timedelta(days=1)), *items]
    second, _ = page(newer, token, 2)
    assert second == items[2:4]


def test_a_deleted_item_does_not_lose_the_place() -> None:
    items = _items(6)
    _, token = page(items, None, 2)
    assert page([i for i in items if i is not items[1]], token, 2)[0] == items[2:4]


@pytest.mark.parametrize(
    "token",
    [
        "",
        "!!!",
        "x" * 500,
        token_of(Item("a", T0))[:-3] + "###",
        "WzFd",  # [1]: one value, not two
        "WyJub3QtYS10aW1lIiwieCJd",  # ["not-a-time", "x"]
        "WyIyMDI2LTEyLTIzVDAwOjAwOjAwIiwieCJd",  # a time without its zone
    ],
)
def test_a_token_this_service_did_not_write_is_refused(token: str) -> None:
    with pytest.raises(BadPageToken):
        page(_items(3), token, 2)


def test_the_job_list_pages_by_token_while_jobs_arrive(service: Service, log_archive: Path) -> None:
    with service.new_tenant("pager") as c:
        log_id = upload(c, log_archive)["id"]

        def start() -> str:
            body = {"drive_log_id": log_id, "preset": "paper", "config": TINY}
            resp = c.post("/v1/jobs", json=body)
            assert resp.status_code == 202, resp.text
            return resp.json()["id"]

        made = [start() for _ in range(5)]
        first = c.get("/v1/jobs", params={"limit": 2}).json()
        assert [j["id"] for j in first["items"]] == made[::-1][:2] and first["total"] == 5
        arrived = start()  # a job started between two pages
        seen = [j["id"] for j in first["items"]]
        token = first["next_page_token"]
        while token is not None:
            nxt = c.get("/v1/jobs", params={"limit": 2, "page_token": token}).json()
            seen += [j["id"] for j in nxt["items"]]
            token = nxt["next_page_token"]
        assert seen == made[::-1] and arrived not in seen
        bad = c.get("/v1/jobs", params={"page_token": "not-ours"})
        assert bad.status_code == 422
        assert bad.json()["problems"][0]["where"] == "query.page_token"
        for job_id in [*made, arrived]:
            c.post(f"/v1/jobs/{job_id}:cancel")
