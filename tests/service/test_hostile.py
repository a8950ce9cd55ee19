"""Hostile uploads: every case of the corpus is refused with a 4xx that names the problem,
nothing lands outside the data directory, and no partial drive log becomes visible."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.service.conftest import Service
from tests.service.hostile import CASES, build_case

pytestmark = pytest.mark.slow

REFUSED = sorted(CASES)
MAX_GROWTH_BYTES = 100 << 20
"""No service process may grow by more than this while it refuses a case."""


def _rss(pid: int) -> int:
    """Resident bytes of ``pid`` and its children (the API and its workers), from /proc."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
        except (FileNotFoundError, ProcessLookupError):
            continue
    return total


def _children(pid: int) -> list[int]:
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids = (task / "children").read_text().split()
        for kid in map(int, kids):
            found += [kid, *_children(kid)]
    return found


@contextmanager
def _peak_growth(pid: int) -> Iterator[list[int]]:
    """Samples the service's resident size every 10 ms; yields a list that holds, after the
    block, the largest growth over the size before it."""
    base = _rss(pid)
    peak = [base]
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.01):
            peak[0] = max(peak[0], _rss(pid))

    t = threading.Thread(target=sample, daemon=True)
    t.start()
    growth = [0]
    try:
        yield growth
    finally:
        done.set()
        t.join()
        growth[0] = max(peak[0], _rss(pid)) - base


def _snapshot(service: Service) -> tuple[set[str], list[Path], set[str]]:
    logs = {p.name for p in (service.data_dir / "drive-logs").iterdir()}
    staging = list((service.data_dir / "uploads").iterdir())
    beside = {p.name for p in service.data_dir.parent.iterdir()}
    return logs, staging, beside


@pytest.mark.parametrize("name", REFUSED)
def test_hostile_upload_is_refused_and_leaves_nothing(
    service: Service, tmp_path: Path, name: str
) -> None:
    body = build_case(name, tmp_path / "case")
    before = _snapshot(service)
    with service.client() as c:
        listed = c.get("/v1/drive-logs", params={"limit": 500}).json()["total"]
        with _peak_growth(service.proc.pid) as growth:
            resp = c.post(
                "/v1/drive-logs", content=body, headers={"Content-Type": "application/gzip"}
            )
        assert growth[0] < MAX_GROWTH_BYTES, (name, growth[0])
        assert 400 <= resp.status_code < 500, (name, resp.status_code, resp.text[:500])
        # A problem of bounded size that names the member, never where the service keeps it.
        assert resp.headers["content-type"] == "application/problem+json", name
        assert len(resp.content) < 16 << 10, (name, len(resp.content))
        assert str(service.data_dir) not in resp.text, name
        text = resp.text.lower()
        for word in CASES[name].words:
            assert word.lower() in text, (name, word, resp.text)
        assert c.get("/v1/drive-logs", params={"limit": 500}).json()["total"] == listed
    after = _snapshot(service)
    assert after[0] == before[0], name  # no drive log, partial or whole
    assert after[1] == [], name  # the staging area is cleaned up
    assert after[2] == before[2], name  # nothing written beside the data directory
    assert not list((tmp_path / "case").rglob("escaped.txt"))
    assert not Path("/tmp/soac-absolute-escape.txt").exists()
    assert not (service.data_dir.parent.parent / "escaped.txt").exists()


def test_unnamed_extra_files_are_accepted_with_a_warning(service: Service, tmp_path: Path) -> None:
    # The spec does not forbid them, so refusing them would break its readers' promise.
    from tests.helpers import write_tiny_log
    from tests.service.hostile import tar_of

    root = write_tiny_log(tmp_path / "log")
    (root / "sensors" / "cam_left" / "notes.exe").write_bytes(b"MZ")
    with service.client() as c:
        resp = c.post("/v1/drive-logs", content=tar_of(root),
                      headers={"Content-Type": "application/gzip"})  # fmt: skip
        assert resp.status_code == 201, resp.text
        warnings = resp.json()["warnings"]
        assert any("sensors/cam_left/notes.exe" in w and "ignored" in w for w in warnings)
        c.delete(f"/v1/drive-logs/{resp.json()['id']}")
