"""A Python client of the SOAC service: upload a drive log, start a job, wait, download.

from soac.client import SoacClient
with SoacClient("http://localhost:8000", api_key) as c:
    log = c.upload("drive-log/")            # a folder is packed to .tar.gz on the fly
    job = c.submit(log["id"], preset="cpu")
    job = c.wait(job["id"], progress=True)  # rich progress bar from the event stream
    result = c.result(job["id"])
    c.download_previews(job["id"], "previews/")
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx

from soac.log.archive import is_archive, pack_directory

TERMINAL = ("succeeded", "failed", "cancelled")


class ServiceError(RuntimeError):
    """The service answered with an error; ``status`` and ``body`` say which."""

    def __init__(self, status: int, body: Any) -> None:
        detail = body.get("detail") if isinstance(body, dict) else body
        problems = body.get("problems") if isinstance(body, dict) else None
        text = f"HTTP {status}: {detail}"
        if problems:
            text += "".join(f"\n  {p['severity']}: {p['where']}: {p['message']}" for p in problems)
        super().__init__(text)
        self.status = status
        self.body = body


class SoacClient:
    def __init__(
        self, base_url: str | None = None, api_key: str | None = None, timeout_s: float = 60.0
    ) -> None:
        base_url = base_url or os.environ.get("SOAC_URL", "http://127.0.0.1:8000")
        api_key = api_key or os.environ.get("SOAC_API_KEY")
        if not api_key:
            raise ValueError("an API key is needed: pass api_key or set SOAC_API_KEY")
        self.http = httpx.Client(
            base_url=base_url.rstrip("/"),
            headers={"Authorization": f"Bearer {api_key}"},
            timeout=httpx.Timeout(timeout_s, read=None),
        )

    def __enter__(self) -> SoacClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    @staticmethod
    def _json(resp: httpx.Response) -> Any:
        try:
            body = resp.json()
        except ValueError:
            body = resp.text
        if resp.status_code >= 400:
            raise ServiceError(resp.status_code, body)
        return body

    # -- drive logs ----------------------------------------------------------------------
    def upload(
        self, path: str | Path, wait_s: float | None = 3600.0, poll_s: float = 0.5
    ) -> dict[str, Any]:
        """Upload a drive-log folder or archive (the body is streamed from disk) and, unless
        ``wait_s`` is ``None``, wait up to that long for the service to validate it.

        Returns the log, ``ready`` (or ``validating`` where it did not wait).

        Raises:
            ServiceError: the upload was refused, or the log is ``invalid`` (422 with every
                problem the validation found).
            TimeoutError: still validating after ``wait_s``.
        """
        path = Path(path)
        with tempfile.TemporaryDirectory(prefix="soac-upload-") as tmp:
            if path.is_dir():
                archive = pack_directory(path, Path(tmp) / f"{path.name}.tar.gz")
            elif is_archive(path):
                archive = path
            else:
                raise ValueError(f"{path}: neither a drive-log folder nor a .tar/.tar.gz/.zip")
            ctype = "application/zip" if archive.name.endswith(".zip") else "application/gzip"
            if archive.name.endswith(".tar"):
                ctype = "application/x-tar"

            def chunks() -> Iterator[bytes]:
                with archive.open("rb") as fh:
                    while block := fh.read(1 << 20):
                        yield block

            resp = self.http.post(
                "/v1/drive-logs",
                content=chunks(),
                headers={"Content-Type": ctype, "Content-Length": str(archive.stat().st_size)},
            )
        log = self._json(resp)
        return log if wait_s is None else self.wait_validated(log["id"], wait_s, poll_s)

    def drive_log(self, log_id: str) -> dict[str, Any]:
        return self._json(self.http.get(f"/v1/drive-logs/{log_id}"))

    def wait_validated(
        self, log_id: str, timeout_s: float = 3600.0, poll_s: float = 0.5
    ) -> dict[str, Any]:
        """The log once the service has validated it: ``ready``, else :class:`ServiceError`
        (422) listing why it is ``invalid``."""
        deadline = time.monotonic() + timeout_s
        while True:
            log = self.drive_log(log_id)
            if log["state"] == "ready":
                return log
            if log["state"] == "invalid":
                raise ServiceError(
                    422,
                    {"detail": f"drive log {log_id} is invalid", "problems": log["problems"]},
                )
            if time.monotonic() > deadline:
                raise TimeoutError(f"drive log {log_id} still validating after {timeout_s:.0f} s")
            time.sleep(poll_s)

    # -- jobs ----------------------------------------------------------------------------
    def submit(
        self,
        drive_log_id: str,
        *,
        method: str = "soac",
        preset: str = "cpu",
        config: dict[str, Any] | None = None,
        priors: dict[str, Any] | None = None,
        callback_url: str | None = None,
        idempotency_key: str | None = None,
    ) -> dict[str, Any]:
        body: dict[str, Any] = {"drive_log_id": drive_log_id, "method": method, "preset": preset}
        if config:
            body["config"] = config
        if priors:
            body["priors"] = priors
        if callback_url:
            body["callback_url"] = callback_url
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        return self._json(self.http.post("/v1/jobs", json=body, headers=headers))

    def job(self, job_id: str) -> dict[str, Any]:
        return self._json(self.http.get(f"/v1/jobs/{job_id}"))

    def cancel(self, job_id: str) -> dict[str, Any]:
        return self._json(self.http.post(f"/v1/jobs/{job_id}:cancel"))

    def delete_job(self, job_id: str) -> None:
        """Delete an ended job and its files (:class:`ServiceError` 409 while it runs)."""
        resp = self.http.delete(f"/v1/jobs/{job_id}")
        if resp.status_code != 204:
            self._json(resp)

    def accept(self, job_id: str, override: str | None = None) -> dict[str, Any]:
        """Make the job's result its vehicle's current calibration. An ``unreliable`` result
        is refused (:class:`ServiceError` 409) unless ``override`` says why it is accepted
        anyway; the vehicle's history keeps the reason."""
        body = {"override": override} if override is not None else None
        return self._json(self.http.post(f"/v1/jobs/{job_id}:accept", json=body))

    def events(self, job_id: str) -> Iterator[tuple[str, dict[str, Any]]]:
        """``(event, data)`` from the job's server-sent events until it ends."""
        with self.http.stream("GET", f"/v1/jobs/{job_id}/events") as resp:
            if resp.status_code >= 400:
                resp.read()
                self._json(resp)
            event, data = "message", []
            for line in resp.iter_lines():
                if not line:
                    if data:
                        yield event, json.loads("\n".join(data))
                    event, data = "message", []
                elif line.startswith("event:"):
                    event = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].strip())

    def wait(
        self,
        job_id: str,
        *,
        progress: bool = False,
        on_event: Callable[[str, dict[str, Any]], None] | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Block until the job ends; follows the event stream, falling back to polling."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        bar = _Bar(job_id) if progress else None
        try:
            try:
                for event, data in self.events(job_id):
                    if bar is not None:
                        bar.update(event, data)
                    if on_event is not None:
                        on_event(event, data)
                    if event == "state" and data.get("state") in TERMINAL:
                        break
                    if deadline is not None and time.monotonic() > deadline:
                        raise TimeoutError(f"job {job_id} still running after {timeout_s} s")
            except httpx.HTTPError:
                pass  # the stream broke: poll instead
            while True:
                try:
                    job = self.job(job_id)
                except httpx.TransportError:
                    # The API is restarting or briefly unreachable: nothing is lost on the
                    # server side, so keep asking until the deadline.
                    if deadline is not None and time.monotonic() > deadline:
                        raise
                    time.sleep(1.0)
                    continue
                if job["state"] in TERMINAL:
                    return job
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"job {job_id} still {job['state']} after {timeout_s} s")
                time.sleep(1.0)
        finally:
            if bar is not None:
                bar.close()

    def result(self, job_id: str) -> dict[str, Any]:
        return self._json(self.http.get(f"/v1/jobs/{job_id}/result"))

    def download_previews(self, job_id: str, folder: str | Path) -> list[Path]:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        listing = self._json(self.http.get(f"/v1/jobs/{job_id}/previews"))
        out = []
        for item in listing["previews"]:
            resp = self.http.get(item["url"])
            if resp.status_code >= 400:
                self._json(resp)
            path = folder / f"preview_{item['sensor']}.png"
            path.write_bytes(resp.content)
            out.append(path)
        return out

    def vehicle_calibrations(self, vehicle_id: str) -> dict[str, Any]:
        return self._json(self.http.get(f"/v1/vehicles/{vehicle_id}/calibrations"))


class _Bar:
    """A rich progress bar fed by the job's events."""

    def __init__(self, job_id: str) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.percentage:>5.1f}%"),
            TextColumn("{task.fields[info]}"),
            TimeRemainingColumn(),
        )
        self.task = self.progress.add_task(job_id, total=1.0, info="queued")
        self.progress.start()

    def update(self, event: str, data: dict[str, Any]) -> None:
        if event == "progress":
            losses = " ".join(f"{k} {v:.4f}" for k, v in list(data.get("losses", {}).items())[:3])
            info = f"{data.get('phase')} epoch {data.get('epoch')}/{data.get('epochs')} {losses}"
            self.progress.update(self.task, completed=data.get("fraction", 0.0), info=info)
        elif event == "state":
            done = data.get("state") == "succeeded"
            self.progress.update(
                self.task, info=data.get("state", ""), completed=1.0 if done else None
            )

    def close(self) -> None:
        self.progress.stop()
