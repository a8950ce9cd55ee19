"""Page tokens over the record index: unit cases on stored jobs, then a walk through a
running service's job list while jobs keep arriving."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from redis import Redis

from service.paging import BadPageToken, Page, index_page, position_of, token_of
from service.records import JobRecord
from service.storage import NotFound, Storage
from tests.service.conftest import TINY, Service, indexed, job_record, upload

T0 = datetime(2026, 12, 23, tzinfo=UTC)


def _job(job_id: str, created_at: datetime, tenant: str = "acme") -> JobRecord:
    return job_record(job_id, tenant, created_at)


def _stored(tmp_path: Path, redis: Redis, n: int) -> tuple[Storage, list[JobRecord]]:
    """``n`` jobs, two to a time, so that the id breaks ties; newest first."""
    st = indexed(tmp_path, redis)
    made = [_job(f"i{k:02d}", T0 + timedelta(seconds=k // 2)) for k in range(n)]
    for rec in made:
        st.create_job(rec)
    return st, sorted(made, key=lambda r: (r.created_at, r.id), reverse=True)


def _page(st: Storage, token: str | None, limit: int) -> Page[JobRecord]:
    def load(job_id: str) -> JobRecord | None:
        try:
            return st.job(job_id)
        except NotFound:
            return None

    return index_page(st.index, st.index.jobs_key("acme"), token, limit, load)


def test_pages_cover_the_list_once_in_order(tmp_path: Path, redis: Redis) -> None:
    st, items = _stored(tmp_path, redis, 7)
    seen, token = [], None
    while True:
        got = _page(st, token, 3)
        assert got.total == 7
        seen += got.items
        token = got.next_token
        if token is None:
            break
    assert [r.id for r in seen] == [r.id for r in items]
    whole = _page(st, None, 7)
    assert [r.id for r in whole.items] == [r.id for r in items] and whole.next_token is None
    empty = index_page(st.index, st.index.jobs_key("nobody"), None, 5, st.job)
    assert (empty.items, empty.next_token, empty.total) == ([], None, 0)


def test_an_arrival_shifts_nothing_after_the_first_page(tmp_path: Path, redis: Redis) -> None:
    st, items = _stored(tmp_path, redis, 6)
    token = _page(st, None, 2).next_token
    st.create_job(_job("new", T0 + timedelta(days=1)))
    assert [r.id for r in _page(st, token, 2).items] == [r.id for r in items[2:4]]


def test_a_deleted_item_does_not_lose_the_place(tmp_path: Path, redis: Redis) -> None:
    st, items = _stored(tmp_path, redis, 6)
    token = _page(st, None, 2).next_token
    st.delete_job(items[1].id, lambda r: None)  # the token's own item
    assert [r.id for r in _page(st, token, 2).items] == [r.id for r in items[2:4]]


def test_a_skipped_entry_does_not_shorten_a_page(tmp_path: Path, redis: Redis) -> None:
    st, items = _stored(tmp_path, redis, 6)
    # Entries whose records are gone (a crash between a record's delete and its entry's).
    for rec in items[1:3]:
        (st.job_dir(rec.id) / "job.json").unlink()
    got = _page(st, None, 3)
    assert [r.id for r in got.items] == [r.id for r in (items[0], *items[3:5])]
    assert got.next_token is not None
    assert [r.id for r in _page(st, got.next_token, 3).items] == [items[5].id]


@pytest.mark.parametrize(
    "token",
    [
        "",
        "!!!",
        "x" * 500,
        token_of(_job("a", T0))[:-3] + "###",
        "WzFd",  # [1]: one value, not two
        "WyJub3QtYS10aW1lIiwieCJd",  # ["not-a-time", "x"]
        "WyIyMDI2LTEyLTIzVDAwOjAwOjAwIiwieCJd",  # a time without its zone
    ],
)
def test_a_token_this_service_did_not_write_is_refused(token: str) -> None:
    with pytest.raises(BadPageToken):
        position_of(token)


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
