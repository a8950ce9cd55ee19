"""Webhooks on a job's ending (success, failure, cancel), signed per the Standard Webhooks scheme.

Each delivery carries ``webhook-id`` (the same on every retry), ``webhook-timestamp`` (unix
seconds of the attempt) and ``webhook-signature: v1,<base64 HMAC-SHA256>`` over
``"{id}.{timestamp}.{body}"`` with the tenant's ``whsec_`` secret. The worker schedules a
delivery in Redis; the API's delivery loop sends due ones and reschedules failures with a
doubling back-off, several at once with a bound per receiver. A delivery is leased while in
flight, so one whose sender died comes due again instead of being lost.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import hmac
import json
import logging
import time
from typing import Any
from urllib.parse import urlsplit

import httpx
from redis import Redis

from service.records import JobRecord, TenantRecord, WebhookStatus, utcnow
from service.settings import ServiceSettings
from service.storage import NotFound, Storage
from service.webhook_targets import TargetRefused, check_target

log = logging.getLogger("soac.webhooks")

DUE_KEY = "soac:webhooks:due"
LEASE_S = 120.0
MAX_IN_FLIGHT = 32
"""Deliveries one API process sends at once."""
PER_RECEIVER = 4
"""Deliveries sent at once to one receiver (scheme, host and port)."""
BUSY_DEFER_S = 1.0
"""How long a due delivery to a busy receiver steps aside for others' webhooks."""
# Claim a due delivery by pushing its due time past the lease, atomically across API replicas.
_CLAIM = """
local score = redis.call('ZSCORE', KEYS[1], ARGV[1])
if score and tonumber(score) <= tonumber(ARGV[2]) then
  redis.call('ZADD', KEYS[1], ARGV[3], ARGV[1])
  return 1
end
return 0
"""


def _receiver(url: str) -> str:
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"


def delivery_key(delivery_id: str) -> str:
    return f"soac:webhook:{delivery_id}"


def sign(secret: str, msg_id: str, timestamp: int, body: bytes) -> str:
    """The ``webhook-signature`` header value for one delivery."""
    key = base64.b64decode(secret.removeprefix("whsec_"))
    content = f"{msg_id}.{timestamp}.".encode() + body
    digest = hmac.new(key, content, hashlib.sha256).digest()
    return "v1," + base64.b64encode(digest).decode()


def verify(secret: str, headers: dict[str, str], body: bytes, tolerance_s: float = 300.0) -> bool:
    """Check a delivery as a receiver would (used by ``soac.client`` users and the tests)."""
    lower = {k.lower(): v for k, v in headers.items()}
    try:
        msg_id = lower["webhook-id"]
        ts = int(lower["webhook-timestamp"])
        given = lower["webhook-signature"].split()
    except (KeyError, ValueError):
        return False
    if abs(time.time() - ts) > tolerance_s:
        return False
    expected = sign(secret, msg_id, ts, body)
    return any(hmac.compare_digest(expected, g) for g in given)


def signing_secrets(tenant: TenantRecord, overlap_s: float) -> list[str]:
    """The secrets a delivery is signed with now: the tenant's, and for ``overlap_s`` after
    a rotation the one before it too."""
    out = [tenant.webhook_secret]
    rotated = tenant.rotated_at
    recent = rotated is not None and (utcnow() - rotated).total_seconds() < overlap_s
    if tenant.previous_webhook_secret and recent:
        out.append(tenant.previous_webhook_secret)
    return out


def host_allowed(url: str, allowed: list[str]) -> bool:
    """Whether ``url``'s host is on the allow-list (``*.d`` allows the subdomains of ``d``)."""
    host = (urlsplit(url).hostname or "").lower().rstrip(".")
    for entry in allowed:
        entry = entry.lower().rstrip(".")
        if entry.startswith("*."):
            if host.endswith(entry[1:]):
                return True
        elif host == entry:
            return True
    return False


def event_body(record: JobRecord, event: str, base_url: str = "") -> bytes:
    data: dict[str, Any] = {
        "job_id": record.id,
        "state": record.state.value,
        "drive_log_id": record.drive_log_id,
        "vehicle_id": record.vehicle_id,
        "error": record.error,
        "result_url": f"{base_url}/v1/jobs/{record.id}/result",
        "verdict": record.verdict,
        "sensor_verdicts": record.sensor_verdicts,
    }
    payload = {"type": event, "timestamp": utcnow().isoformat(), "data": data}
    return json.dumps(payload, separators=(",", ":")).encode()


def delivery_id_of(record: JobRecord, event: str) -> str:
    """One id per job and event: a second ``schedule`` of the same ending is a no-op, so
    every path that may see an ending (worker, reaper, a reader) can announce it safely."""
    digest = hashlib.sha256(f"{record.tenant}:{record.id}:{event}".encode()).hexdigest()
    return "msg_" + digest[:24]


def schedule(conn: Redis, storage: Storage, record: JobRecord, event: str) -> str | None:
    """Queue the webhook of ``event`` (``job.succeeded``, ``job.failed`` or
    ``job.cancelled``) for ``record``, once; its delivery id, ``None`` without a URL."""
    url = record.request.callback_url
    if not url:
        return None
    delivery_id = delivery_id_of(record, event)
    pending = True

    def add(rec: JobRecord) -> None:
        nonlocal pending
        known = next((w for w in rec.webhooks if w.delivery_id == delivery_id), None)
        if known is None:
            rec.webhooks.append(WebhookStatus(delivery_id=delivery_id, event=event, url=url))
        else:
            pending = not (known.delivered or known.gave_up)

    # The record lists the delivery first, as the outbox: a delivery listed as pending that
    # Redis does not hold (a crash in between) is pushed again by the next schedule. A
    # receiver sees the same webhook-id either way, which Standard Webhooks deduplicates on.
    storage.update_job(record.id, add)
    if not pending or conn.exists(delivery_key(delivery_id)):
        return delivery_id
    conn.hset(
        delivery_key(delivery_id),
        mapping={
            "job_id": record.id,
            "tenant": record.tenant,
            "url": url,
            "event": event,
            "body": event_body(record, event),
            "attempts": 0,
        },
    )
    conn.zadd(DUE_KEY, {delivery_id: time.time()})
    return delivery_id


async def _refusal(url: str, settings: ServiceSettings) -> tuple[str, bool] | None:
    """Why ``url`` may not be sent to now, and whether that is final; ``None`` if it may."""
    try:
        await check_target(url, settings)
    except TargetRefused as exc:
        return str(exc), True
    except OSError as exc:
        return f"cannot resolve the host ({exc})", False
    return None


def backoff_s(settings: ServiceSettings, attempts: int) -> float:
    return min(settings.webhook_backoff_max_s, settings.webhook_backoff_s * 2 ** (attempts - 1))


class Deliverer:
    """Sends due webhooks; one runs inside every API process."""

    def __init__(self, settings: ServiceSettings, conn: Redis, storage: Storage) -> None:
        self.settings = settings
        self.conn = conn
        self.storage = storage
        self._claim = conn.register_script(_CLAIM)

    def _due(self, now: float) -> list[str]:
        ids = self.conn.zrangebyscore(DUE_KEY, "-inf", now, start=0, num=2 * MAX_IN_FLIGHT)
        return [i.decode() if isinstance(i, bytes) else i for i in ids]

    def _record(self, job_id: str, delivery_id: str, **changes: Any) -> None:
        def change(rec: JobRecord) -> None:
            for w in rec.webhooks:
                if w.delivery_id == delivery_id:
                    for k, v in changes.items():
                        setattr(w, k, v)
                    w.updated_at = utcnow()

        with contextlib.suppress(NotFound):
            self.storage.update_job(job_id, change)

    async def send_one(self, client: httpx.AsyncClient, delivery_id: str) -> None:
        raw = await asyncio.to_thread(self.conn.hgetall, delivery_key(delivery_id))
        if not raw:
            await asyncio.to_thread(self.conn.zrem, DUE_KEY, delivery_id)
            return
        d = {k.decode(): v for k, v in raw.items()}
        job_id, tenant, url = d["job_id"].decode(), d["tenant"].decode(), d["url"].decode()
        body: bytes = d["body"]
        attempts = int(d["attempts"]) + 1
        try:
            record = await asyncio.to_thread(self.storage.tenant, tenant)
            keys = signing_secrets(record, self.settings.webhook_rotation_overlap_s)
        except NotFound:
            keys = []
        secret = keys[0] if keys else None
        status: int | None = None
        error: str | None = None
        if secret is None:
            error = f"tenant {tenant!r} has no webhook secret"
        elif not host_allowed(url, self.settings.webhook_allowed_hosts):
            # The list may have shrunk since the job was accepted.
            error = "host no longer on the webhook allow-list"
            attempts = self.settings.webhook_max_attempts
        elif (refused := await _refusal(url, self.settings)) is not None:
            error, final = refused
            if final:
                attempts = self.settings.webhook_max_attempts
        else:
            ts = int(time.time())
            headers = {
                "content-type": "application/json",
                "webhook-id": delivery_id,
                "webhook-timestamp": str(ts),
                "webhook-signature": " ".join(sign(k, delivery_id, ts, body) for k in keys),
                "user-agent": "soac-webhooks/1",
            }
            try:
                resp = await client.post(url, content=body, headers=headers)
                status = resp.status_code
                if not 200 <= status < 300:
                    error = f"HTTP {status}"
            except httpx.HTTPError as exc:
                error = f"{type(exc).__name__}: {exc}"
        delivered = error is None
        gave_up = not delivered and attempts >= self.settings.webhook_max_attempts
        if delivered or gave_up:
            await asyncio.to_thread(self._finish, delivery_id)
        else:
            due = time.time() + backoff_s(self.settings, attempts)
            await asyncio.to_thread(self._retry_later, delivery_id, attempts, due)
        await asyncio.to_thread(
            self._record,
            job_id,
            delivery_id,
            attempts=attempts,
            delivered=delivered,
            gave_up=gave_up,
            last_status=status,
            last_error=error,
        )
        if not delivered:
            log.warning("webhook %s to %s: %s (attempt %d)", delivery_id, url, error, attempts)

    def _finish(self, delivery_id: str) -> None:
        with self.conn.pipeline() as pipe:
            pipe.zrem(DUE_KEY, delivery_id)
            pipe.delete(delivery_key(delivery_id))
            pipe.execute()

    def _retry_later(self, delivery_id: str, attempts: int, due: float) -> None:
        with self.conn.pipeline() as pipe:
            pipe.hset(delivery_key(delivery_id), "attempts", attempts)
            pipe.zadd(DUE_KEY, {delivery_id: due})
            pipe.execute()

    async def run(self, stop: asyncio.Event, poll_s: float = 0.25) -> None:
        """Send due deliveries concurrently: at most ``MAX_IN_FLIGHT`` at once and
        ``PER_RECEIVER`` to one receiver (scheme, host and port), so a slow receiver holds
        back only its own webhooks. A delivery is claimed only when it can start at once,
        so none waits out its lease unsent."""
        timeout = httpx.Timeout(self.settings.webhook_timeout_s)
        busy: dict[str, int] = {}
        tasks: dict[str, asyncio.Task[None]] = {}

        def done(delivery_id: str, receiver: str) -> None:
            tasks.pop(delivery_id, None)
            busy[receiver] -= 1
            if not busy[receiver]:
                del busy[receiver]

        async with httpx.AsyncClient(timeout=timeout, follow_redirects=False) as client:
            while not stop.is_set():
                try:
                    now = time.time()
                    for delivery_id in await asyncio.to_thread(self._due, now):
                        if len(tasks) >= MAX_IN_FLIGHT:
                            break
                        if delivery_id in tasks:
                            continue
                        url = await asyncio.to_thread(
                            self.conn.hget, delivery_key(delivery_id), "url"
                        )
                        receiver = _receiver(url.decode() if url else "")
                        if busy.get(receiver, 0) >= PER_RECEIVER:
                            # Out of the way of other receivers' webhooks for a moment.
                            await asyncio.to_thread(self._defer, delivery_id, now + BUSY_DEFER_S)
                            continue
                        claimed = await asyncio.to_thread(
                            self._claim, keys=[DUE_KEY], args=[delivery_id, now, now + LEASE_S]
                        )
                        if not claimed:
                            continue
                        busy[receiver] = busy.get(receiver, 0) + 1
                        task = asyncio.create_task(self._send_logged(client, delivery_id))
                        task.add_done_callback(lambda _t, d=delivery_id, r=receiver: done(d, r))
                        tasks[delivery_id] = task
                except Exception:  # a Redis hiccup must not end the loop
                    log.exception("webhook delivery loop")
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=poll_s)
            # What is in flight finishes (each within the webhook timeout); nothing new starts.
            if tasks:
                await asyncio.gather(*tasks.values(), return_exceptions=True)

    def _defer(self, delivery_id: str, due: float) -> None:
        self.conn.zadd(DUE_KEY, {delivery_id: due}, xx=True, gt=True)

    async def _send_logged(self, client: httpx.AsyncClient, delivery_id: str) -> None:
        try:
            await self.send_one(client, delivery_id)
        except Exception:  # one delivery's failure must not pass silently or end others
            log.exception("webhook %s", delivery_id)
