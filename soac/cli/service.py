"""``soac serve``, ``soac worker``, ``soac keys`` and ``soac submit``: the service's commands.

The service packages are imported inside the commands, so the library's commands do not
need fastapi or rq to start.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from rich.table import Table

from soac.cli.common import CommandError, console, err_console, print_verdicts


def _settings(args: argparse.Namespace) -> Any:
    from pydantic import ValidationError

    from service.settings import ServiceSettings

    flags = {
        "host": getattr(args, "host", None),
        "port": getattr(args, "port", None),
        "data_dir": getattr(args, "data_dir", None),
        "workers": getattr(args, "workers", None),
        "redis_url": getattr(args, "redis_url", None),
        "max_upload_bytes": getattr(args, "max_upload_bytes", None),
        "job_timeout_s": getattr(args, "job_timeout", None),
        "worker_threads": getattr(args, "threads", None),
    }
    try:
        return ServiceSettings(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as exc:
        raise CommandError(
            "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        ) from exc


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the API and its workers (and Redis if none is set)")
    p.add_argument("--host", help="listen address (SOAC_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="listen port (SOAC_PORT, default 8000)")
    p.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    p.add_argument("--workers", type=int, help="workers to start (SOAC_WORKERS, default 1)")
    p.add_argument("--redis-url", help="Redis to use (SOAC_REDIS_URL); unset: a private one")
    p.add_argument("--max-upload-bytes", type=int, help="upload cap (SOAC_MAX_UPLOAD_BYTES)")
    p.add_argument("--job-timeout", type=int, help="seconds per attempt (SOAC_JOB_TIMEOUT_S)")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("worker", help="run one calibration (or validation) worker")
    p.add_argument("--gpu", type=int, help="GPU index (sets CUDA_VISIBLE_DEVICES); omit: CPU")
    p.add_argument("--data-dir", type=Path, help="storage root shared with the API")
    p.add_argument("--redis-url", help="Redis of the queue (SOAC_REDIS_URL)")
    p.add_argument("--name", help="worker name (default: host, device and pid)")
    p.add_argument("--burst", action="store_true", help="quit once the queue is empty")
    p.add_argument(
        "--validation",
        action="store_true",
        help="work the validation queue (uploads unpacked and validated, on the CPU) instead",
    )
    p.add_argument(
        "--die-with-parent",
        action="store_true",
        help="exit when the process that started this one dies (soac serve asks it)",
    )
    p.add_argument(
        "--threads",
        type=int,
        help="CPU threads of each job (SOAC_WORKER_THREADS; default: every core)",
    )
    p.set_defaults(func=cmd_worker)

    p = sub.add_parser("keys", help="manage API keys")
    ksub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    k = ksub.add_parser("create", help="print a new API key for TENANT (stored hashed)")
    k.add_argument("tenant")
    k.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    k.set_defaults(func=cmd_keys_create)
    k = ksub.add_parser("list", help="list the API keys: id, tenant, created (no secrets)")
    k.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    k.set_defaults(func=cmd_keys_list)
    k = ksub.add_parser("revoke", help="revoke the API key KEY_ID (refused from then on)")
    k.add_argument("key_id", help="the id after soac_ in the key, as `soac keys list` shows")
    k.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    k.set_defaults(func=cmd_keys_revoke)
    k = ksub.add_parser(
        "rotate-webhook-secret",
        help="give TENANT a new webhook signing secret (the old one signs beside it for a day)",
    )
    k.add_argument("tenant")
    k.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    k.set_defaults(func=cmd_rotate_webhook_secret)
    k = ksub.add_parser("webhook-secret", help="print TENANT's webhook signing secret")
    k.add_argument("tenant")
    k.add_argument("--data-dir", type=Path, help="storage root (SOAC_DATA_DIR)")
    k.set_defaults(func=cmd_webhook_secret)

    p = sub.add_parser("submit", help="upload a drive log to the service and start a job")
    p.add_argument("log", type=Path, help="drive-log folder or archive")
    p.add_argument("--url", help="service address (SOAC_URL, default http://127.0.0.1:8000)")
    p.add_argument("--api-key", help="API key (SOAC_API_KEY)")
    p.add_argument("--method", choices=("soac", "moisst"), default="soac")
    p.add_argument("--preset", choices=("paper", "cpu", "gpu"), default="cpu")
    p.add_argument("--config", type=Path, help="JSON file of config overrides")
    p.add_argument("--callback-url", help="webhook address for success and failure")
    p.add_argument("--wait", action="store_true", help="follow the job with a progress bar")
    p.add_argument("--out", type=Path, help="with --wait: folder for result.json and previews")
    p.set_defaults(func=cmd_submit)


def cmd_serve(args: argparse.Namespace) -> int:
    from service.serve import serve

    try:
        return serve(_settings(args), say=lambda m: console.print(m, markup=False))
    except RuntimeError as exc:
        raise CommandError(str(exc)) from exc


def _expected_parent() -> int | None:
    """The pid of the ``soac serve`` that started this worker (``SOAC_SERVE_PID``)."""
    raw = os.environ.get("SOAC_SERVE_PID", "")
    return int(raw) if raw.isdigit() else None


def cmd_worker(args: argparse.Namespace) -> int:
    from worker.main import run_validation_worker, run_worker

    settings = _settings(args)
    if not settings.redis_url:
        raise CommandError("no Redis: pass --redis-url or set SOAC_REDIS_URL")
    if args.die_with_parent:
        from worker.lifeline import die_with_parent

        die_with_parent(_expected_parent())
    if args.validation:
        if args.gpu is not None:
            raise CommandError("--validation runs on the CPU: leave out --gpu")
        run_validation_worker(settings, name=args.name, burst=args.burst)
        return 0
    run_worker(settings, args.gpu, name=args.name, burst=args.burst)
    return 0


def _storage(args: argparse.Namespace) -> Any:
    from service.storage import Storage

    return Storage(_settings(args).data_dir)


def cmd_keys_create(args: argparse.Namespace) -> int:
    from service.auth import create_key

    try:
        key = create_key(_storage(args), args.tenant)
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    err_console.print(f"API key for tenant {args.tenant} (shown once; only its hash is kept):")
    print(key)
    return 0


def cmd_keys_list(args: argparse.Namespace) -> int:
    from rich.table import Table

    from service.auth import read_keys

    table = Table("key id", "tenant", "created")
    for k in read_keys(_storage(args).keys_file):
        table.add_row(k.key_id, k.tenant, k.created_at.isoformat(timespec="seconds"))
    console.print(table)
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    from service.auth import revoke_key

    try:
        gone = revoke_key(_storage(args), args.key_id)
    except KeyError as exc:
        raise CommandError(str(exc.args[0])) from exc
    err_console.print(f"revoked key {gone.key_id} of tenant {gone.tenant}")
    return 0


def cmd_rotate_webhook_secret(args: argparse.Namespace) -> int:
    from service.auth import rotate_webhook_secret
    from service.storage import NotFound

    try:
        rec = rotate_webhook_secret(_storage(args), args.tenant)
    except NotFound as exc:
        raise CommandError(f"{exc}: create a key for it first") from exc
    hours = _settings(args).webhook_rotation_overlap_s / 3600
    err_console.print(
        f"new webhook secret of {args.tenant}; the old one also signs for {hours:g} h more:"
    )
    print(rec.webhook_secret)
    return 0


def cmd_webhook_secret(args: argparse.Namespace) -> int:
    from service.storage import NotFound

    try:
        print(_storage(args).tenant(args.tenant).webhook_secret)
    except NotFound as exc:
        raise CommandError(f"{exc}: create a key for it first") from exc
    return 0


def cmd_submit(args: argparse.Namespace) -> int:
    import httpx

    from soac.client import ServiceError, SoacClient

    config: dict[str, Any] = {}
    if args.config is not None:
        try:
            config = json.loads(args.config.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CommandError(f"--config {args.config}: {exc}") from exc
    try:
        client = SoacClient(args.url, args.api_key or os.environ.get("SOAC_API_KEY"))
    except ValueError as exc:
        raise CommandError(str(exc)) from exc
    try:
        with client:
            log = client.upload(args.log)
            console.print(f"drive log {log['id']} ({log['name']}, {log['size_bytes']} bytes)")
            job = client.submit(
                log["id"],
                method=args.method,
                preset=args.preset,
                config=config,
                callback_url=args.callback_url,
            )
            console.print(f"job {job['id']} {job['state']}")
            if not args.wait:
                return 0
            job = client.wait(job["id"], progress=True)
            console.print(
                f"job {job['id']} {job['state']}"
                + (f": {job['error']}" if job.get("error") else "")
            )
            if job["state"] != "succeeded":
                return 1
            result = client.result(job["id"])
            print_result(result)
            if args.out is not None:
                args.out.mkdir(parents=True, exist_ok=True)
                (args.out / "result.json").write_text(json.dumps(result, indent=2))
                for path in client.download_previews(job["id"], args.out):
                    console.print(f"preview {path}")
            return 0
    except ServiceError as exc:
        raise CommandError(str(exc)) from exc
    except httpx.HTTPError as exc:
        raise CommandError(f"cannot reach the service: {exc}") from exc


def print_result(result: dict[str, Any], errors: dict[str, Any] | None = None) -> None:
    """Per sensor: time offset δ, change Δ from the prior and, with ground truth, the error."""
    table = Table(title=f"{result['method']} result for {result['drive_log']}")
    table.add_column("sensor", no_wrap=True)
    table.add_column("δ ms", justify="right")
    for col in ("Δ°", "Δcm", "Δms"):
        table.add_column(col, justify="right")
    if errors:
        for col in ("err°", "err cm", "err ms"):
            table.add_column(col, justify="right")
    for sid, s in result["sensors"].items():
        ch = s["change_from_prior"]
        row = [
            sid,
            f"{s['time_offset_s'] * 1e3:+.1f}",
            f"{ch['rotation_deg']:.2f}",
            f"{ch['translation_m'] * 100:.1f}",
            f"{ch['time_offset_ms']:.1f}",
        ]
        if errors:
            e = errors.get(sid)
            row += (
                ["ref", "", ""]
                if e is None
                else [f"{e.rotation_deg:.3f}", f"{e.translation_cm:.2f}", f"{e.time_ms:.2f}"]
            )
        table.add_row(*row)
    console.print(table)
    print_verdicts(result)
