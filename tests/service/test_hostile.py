"""Hostile uploads: every case of the corpus ends ``invalid`` with a problem that names it
(and a job on it a 4xx saying the same), nothing lands outside the data directory, and no
partial drive log becomes visible."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.service.conftest import Service, post_log, wait_validated
from tests.service.hostile import CASES, build_case

pytestmark = pytest.mark.slow

REFUSED = sorted(CASES)
MAX_GROWTH_BYTES = 100 << 20
"""No service process may grow by more than this while it refuses a case."""


def _rss(pid: int) -> int:
    """Memory of ``pid`` and its children (the API, its workers and their horses): each
    process's proportional share (PSS), so pages a forked horse shares with its worker are
    counted once, not once per process."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1]) * 1024
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total


def _children(pid: int) -> list[int]:
    found: list[int] = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            for kid in map(int, (task / "children").read_text().split()):
                found += [kid, *_children(kid)]
    except (FileNotFoundError, ProcessLookupError):
        pass  # it ended while being read (a horse that finished)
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
    """Stored at once, the upload ends ``invalid`` on the validation queue: its record names
    the problem in bounded words and never the data folder, nothing of it is kept, and a
    job on it is refused with a 4xx problem saying the same."""
    body = build_case(name, tmp_path / "case")
    before = _snapshot(service)
    with service.client() as c:
        with _peak_growth(service.proc.pid) as growth:
            resp = c.post(
                "/v1/drive-logs", content=body, headers={"Content-Type": "application/gzip"}
            )
            assert resp.status_code == 202, (name, resp.status_code, resp.text[:500])
            log = wait_validated(c, resp.json()["id"])
        # No service process (the API, its validator and its horse) grew past the cap.
        assert growth[0] < MAX_GROWTH_BYTES, (name, growth[0])
        assert log["state"] == "invalid", (name, log)
        refused = c.get(f"/v1/drive-logs/{log['id']}")
        job = c.post("/v1/jobs", json={"drive_log_id": log["id"], "preset": "paper"})
        for answer in (refused, job):
            assert len(answer.content) < 16 << 10, (name, len(answer.content))
            assert str(service.data_dir) not in answer.text, name
            text = answer.text.lower()
            for word in CASES[name].words:
                assert word.lower() in text, (name, word, answer.text[:2000])
        assert job.status_code == 409 and job.headers["content-type"] == "application/problem+json"
        kept = {p.name for p in service.storage.drive_log_dir(log["id"]).iterdir()}
        assert kept <= {"record.json", "record.json.lock"}, (name, kept)
        assert c.delete(f"/v1/drive-logs/{log['id']}").status_code == 204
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
        log = post_log(c, tar_of(root))
        assert log["state"] == "ready", log
        warnings = log["warnings"]
        assert any("sensors/cam_left/notes.exe" in w and "ignored" in w for w in warnings)
        c.delete(f"/v1/drive-logs/{log['id']}")
