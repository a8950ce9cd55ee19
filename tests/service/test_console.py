"""The web console in a real headless Chromium (Playwright from PyPI, Debian's ``chromium``)
against the real service: sign in, upload, start a job, watch it finish, read it, accept it,
and the messages for a wrong key, another tenant's job, a failed job and an invalid upload.

Each page's screenshot is kept under ``$SOAC_TEST_ARTIFACTS/console`` (default
``test-artifacts/console``); ``docs/console.md`` shows them.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import tarfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect, sync_playwright

from tests.service.conftest import (
    LONG,
    TINY,
    Service,
    start_job,
    upload,
    wait_state,
    wait_until_stepping,
)

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(os.environ.get("SOAC_TEST_ARTIFACTS", ROOT / "test-artifacts")) / "console"
# Without these, Chromium keeps trying to reach Google's hosts, which a closed network refuses.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _chromium() -> str:
    path = os.environ.get("SOAC_CHROMIUM") or shutil.which("chromium")
    if not path:
        pytest.fail(
            "Chromium not found: make setup installs Debian's chromium (or set SOAC_CHROMIUM)"
        )
    return path


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=_chromium(), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        yield pg
    finally:
        context.close()
    assert not errors, f"the console threw: {errors}"


def shot(page: Page, name: str) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def sign_in(page: Page, service: Service, key: str) -> None:
    page.goto(f"{service.url}/console/")
    page.get_by_label("API key").fill(key)
    page.get_by_role("button", name="Sign in").click()
    expect(page.get_by_role("heading", name="Jobs", exact=True)).to_be_visible()


def bad_archive(folder: Path) -> Path:
    """A log whose manifest is not the format: the validator names what is wrong."""
    path = folder / "bad.tar.gz"
    body = json.dumps({"format": "soac.drive-log", "version": 1, "sensors": []}).encode()
    with tarfile.open(path, "w:gz") as tar:
        info = tarfile.TarInfo("bad-log/manifest.json")
        info.size = len(body)
        tar.addfile(info, io.BytesIO(body))
    return path


def test_review_a_calibration_from_upload_to_accept(
    page: Page, service: Service, log_archive: Path
) -> None:
    page.goto(f"{service.url}/console/")
    page.get_by_label("API key").fill("soac_0123456789ab_not-a-real-key")
    page.get_by_role("button", name="Sign in").click()
    expect(page.get_by_role("alert")).to_contain_text("not accepted")
    assert "soac_" not in page.url
    shot(page, "sign-in-refused")

    sign_in(page, service, service.keys["acme"])
    assert page.evaluate("sessionStorage.getItem('soac.apiKey')") == service.keys["acme"]
    assert page.evaluate("document.cookie") == ""
    shot(page, "jobs")

    page.get_by_role("link", name="Upload").click()
    expect(page.get_by_role("heading", name="Upload a drive log")).to_be_focused()
    page.set_input_files("#archive", str(log_archive))
    expect(page.get_by_role("heading", name="Drive log log_")).to_be_visible(timeout=60_000)
    expect(page.get_by_role("table", name="Sensors")).to_contain_text("lidar_top")
    page.get_by_label("Preset").select_option("paper")
    page.get_by_label("Config overrides").fill(json.dumps(TINY))
    shot(page, "upload")
    page.get_by_role("button", name="Start a calibration job").click()

    expect(page.get_by_role("heading", name="Job job_")).to_be_visible()
    job_id = page.url.rsplit("/", 1)[-1]
    expect(page.locator(".facts .state")).to_have_text("succeeded", timeout=120_000)
    expect(page.locator(".facts progress")).to_have_attribute("value", "1")

    table = page.get_by_role("table", name="Estimates against cam_front")
    expect(table).to_be_visible(timeout=30_000)
    rows = table.locator("tbody tr")
    expect(rows).to_have_count(4)
    for sensor in ("cam_front_left", "cam_front_right", "lidar_top"):
        row = table.get_by_role("row", name=sensor)
        expect(row).to_contain_text("cm")  # change, error against ground truth, uncertainty
        expect(row.locator(".verdict")).to_have_text(re.compile(r"^(ok|review|unreliable)$"))
    # The synthetic log has ground truth: its error column holds numbers, not a dash.
    expect(table.get_by_role("row", name="lidar_top")).to_contain_text("°")

    prior = page.get_by_role("img", name="placed with the prior")
    result = page.get_by_role("img", name="placed with the result")
    expect(prior).to_be_visible()
    for img in (prior, result):
        assert img.evaluate("i => i.complete && i.naturalWidth") > 0
    first_src = result.get_attribute("src")
    frames = page.get_by_label("Frame").locator("option").all_inner_texts()
    assert len(frames) >= 2, frames
    page.get_by_label("Frame").select_option(label=frames[0])
    expect(result).to_have_accessible_name(
        f"LiDAR points over cam_front {frames[0]}, placed with the result"
    )
    assert result.get_attribute("src") != first_src
    page.get_by_label("Camera").select_option("cam_front_left")
    expect(result).to_have_accessible_name(re.compile("over cam_front_left frame"))

    plot = page.get_by_role("img", name="Training losses by step")
    expect(plot.locator("polyline").first).to_be_attached()
    shot(page, "job")
    # At tablet width the page reflows: nothing wider than the window but the tables, which
    # scroll inside their own frames.
    page.set_viewport_size({"width": 768, "height": 1024})
    assert page.evaluate("document.documentElement.scrollWidth") <= 768
    shot(page, "job-tablet")
    page.set_viewport_size({"width": 1280, "height": 900})

    page.get_by_role("button", name="Accept this result").click()
    dialog = page.get_by_role("dialog")
    expect(dialog).to_contain_text("synth-0002")
    shot(page, "accept")
    if dialog.get_by_label("Why accept it anyway").count():
        # An unreliable verdict needs a reason: without one the dialog says so and stays.
        dialog.get_by_role("button", name="Accept", exact=True).click()
        expect(dialog.get_by_role("alert")).to_contain_text("Say why")
        dialog.get_by_label("Why accept it anyway").fill("checked against the previews")
    dialog.get_by_role("button", name="Accept", exact=True).click()
    expect(page.locator(".success")).to_contain_text("synth-0002")
    with service.client() as c:
        vehicle = c.get("/v1/vehicles/synth-0002/calibrations").json()
    assert vehicle["current"]["job_id"] == job_id

    page.locator(".success").get_by_role("link", name="synth-0002").click()
    expect(page.get_by_role("heading", name="Vehicle synth-0002")).to_be_visible()
    expect(page.get_by_role("link", name=job_id).first).to_be_visible()
    shot(page, "vehicle")

    # The jobs list shows the job, and the state filter keeps it or drops it.
    page.goto(f"{service.url}/console/#/jobs?state=succeeded")
    expect(page.get_by_role("link", name=job_id)).to_be_visible()
    page.get_by_label("State").select_option("failed")
    expect(page.get_by_role("link", name=job_id)).to_have_count(0)


def test_messages_for_what_goes_wrong(
    page: Page, service: Service, log_archive: Path, tmp_path: Path
) -> None:
    sign_in(page, service, service.keys["acme"])
    page.get_by_role("link", name="Upload").click()
    # Dropped on the page, as a reviewer drags a file from their desktop.
    data = list(bad_archive(tmp_path).read_bytes())
    dropped = page.evaluate_handle(
        """bytes => {
            const d = new DataTransfer();
            const type = {type: "application/gzip"};
            d.items.add(new File([new Uint8Array(bytes)], "bad.tar.gz", type));
            return d;
        }""",
        data,
    )
    page.locator(".dropzone").dispatch_event("drop", {"dataTransfer": dropped})
    alert = page.get_by_role("alert")
    expect(alert).to_contain_text("bad.tar.gz was not accepted")
    expect(alert.locator("li").first).to_be_visible()
    shot(page, "upload-refused")

    # A failed job: its stored log vanished before a worker read it.
    with service.client() as c:
        log = upload(c, log_archive)
        shutil.rmtree(service.storage.drive_log_root(log["id"]))
        job = start_job(c, log["id"])
        failed = wait_state(c, job["id"], ("succeeded", "failed"))
    assert failed["state"] == "failed"
    # The tenant reads what went wrong, not where the service keeps its files.
    assert "drive log " + log["id"] in failed["error"]
    assert str(service.data_dir) not in failed["error"]
    page.goto(f"{service.url}/console/#/jobs/{job['id']}")
    expect(page.get_by_role("alert")).to_contain_text("The job failed.")
    expect(page.get_by_role("alert")).to_contain_text(failed["error"][:40])
    shot(page, "job-failed")

    # Another tenant's job is not there for this key.
    page.get_by_role("button", name="Sign out").click()
    sign_in(page, service, service.keys["other"])
    page.goto(f"{service.url}/console/#/jobs/{job['id']}")
    expect(page.get_by_role("alert")).to_contain_text("belongs to another tenant")
    expect(page.get_by_role("alert")).not_to_contain_text("failed")


def test_a_revoked_key_sends_back_to_sign_in(page: Page, service: Service) -> None:
    sign_in(page, service, service.keys["acme"])
    page.evaluate("sessionStorage.setItem('soac.apiKey', 'soac_0123456789ab_revoked')")
    page.get_by_role("link", name="Upload").click()
    page.get_by_role("link", name="Jobs").click()
    expect(page.get_by_role("heading", name="Sign in")).to_be_visible()
    expect(page.get_by_role("alert")).to_contain_text("not accepted")


def test_console_pages_carry_a_strict_content_security_policy(service: Service) -> None:
    for path in ("/console/", "/console/js/app.js", "/console/console.css"):
        resp = httpx.get(service.url + path)
        assert resp.status_code == 200, path
        csp = resp.headers["content-security-policy"]
        assert "script-src 'self'" in csp and "default-src 'none'" in csp
        assert resp.headers["x-content-type-options"] == "nosniff"
    assert httpx.get(service.url + "/console/%2e%2e/keys.json").status_code == 404
    root = httpx.get(service.url + "/", follow_redirects=False)
    assert root.status_code == 307 and root.headers["location"] == "/console/"


def _progress(page: Page, where: str) -> float:
    return float(page.locator(f"{where} progress").first.get_attribute("value") or 0)


def _moves(page: Page, where: str, timeout_s: float = 60.0) -> None:
    """The progress bar at ``where`` grows (read from Python: the page's CSP allows no eval)."""
    before = _progress(page, where)
    deadline = time.monotonic() + timeout_s
    while _progress(page, where) <= before:
        assert time.monotonic() < deadline, f"progress of {where} stuck at {before}"
        page.wait_for_timeout(200)


def test_progress_is_live_and_a_running_job_can_be_cancelled(
    page: Page, service: Service, drive_log: dict[str, object]
) -> None:
    with service.client() as c:
        job = start_job(c, str(drive_log["id"]), config=LONG)
        wait_until_stepping(c, job["id"])
    sign_in(page, service, service.keys["acme"])
    # The list also re-reads itself every few seconds; the job page never polls, so a bar that
    # moves there was moved by the event stream.
    _moves(page, f"tr[data-job='{job['id']}']")
    page.get_by_role("link", name=job["id"]).click()
    expect(page.locator(".facts .state")).to_have_text("running")
    _moves(page, ".facts")
    shot(page, "job-running")
    page.get_by_role("button", name=f"Cancel job {job['id']}").click()
    expect(page.locator(".facts .state")).to_have_text("cancelled", timeout=60_000)
    expect(page.get_by_role("status").first).to_contain_text("cancelled")
