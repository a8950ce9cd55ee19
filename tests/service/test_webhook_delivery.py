"""The delivery loop's edge paths, against a real Redis, real storage and a real receiver:
giving up after the last attempt, refusing a host at delivery time, and sending again a
delivery whose sender died holding its lease."""

from __future__ import annotations

import asyncio
import logging
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest
from redis import Redis
from standardwebhooks.webhooks import Webhook, WebhookVerificationError

from service import webhooks
from service.auth import create_key, rotate_webhook_secret
from service.records import JobRecord, JobRequestRecord, JobState
from service.redis_server import RedisServer, free_port
from service.settings import ServiceSettings
from service.storage import Storage
from tests.service.test_webhooks import Receiver


@pytest.fixture(scope="module")
def own_redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A Redis of these tests' own: the session's is shared with a running service, whose
    delivery loop would send these deliveries too."""
    server = RedisServer(tmp_path_factory.mktemp("webhook-redis")).start()
    yield server.url
    server.stop()


@pytest.fixture
def conn(own_redis: str) -> Iterator[Redis]:
    """A connection to the tests' own Redis, emptied after each test so no delivery or due
    entry of one test is seen by the next."""
    c = Redis.from_url(own_redis)
    yield c
    c.flushdb()
    c.close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail_first=0)
    yield r
    r.close()


def _job(storage: Storage, url: str, job_id: str) -> JobRecord:
    create_key(storage, "acme")
    rec = JobRecord(
        id=job_id,
        tenant="acme",
        drive_log_id="log_0",
        vehicle_id="veh-1",
        request=JobRequestRecord(drive_log_id="log_0", callback_url=url),
        state=JobState.succeeded,
    )
    storage.create_job(rec)
    return rec


def _scheduled(
    conn: Redis, storage: Storage, url: str, job_id: str, event: str
) -> tuple[JobRecord, str]:
    """A job of ``url`` whose ``event`` webhook is scheduled: its record and delivery id."""
    rec = _job(storage, url, job_id)
    delivery = webhooks.schedule(conn, storage, rec, event)
    assert delivery is not None
    return rec, delivery


def _settings(tmp_path: Path, **kw: object) -> ServiceSettings:
    base = {
        "data_dir": tmp_path,
        "webhook_backoff_s": 0.01,
        "webhook_allowed_hosts": ["127.0.0.1"],
        # The receiver is a plain-http server on this machine.
        "webhook_allow_http": True,
        "webhook_allow_private_addresses": True,
    }
    return ServiceSettings(**{**base, **kw})  # type: ignore[arg-type]


def _send(d: webhooks.Deliverer, delivery_id: str) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(timeout=5.0) as client:
            await d.send_one(client, delivery_id)

    asyncio.run(go())


def test_a_delivery_gives_up_after_its_last_attempt(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    receiver.fail_first = 10**6  # 503 for ever
    settings = _settings(tmp_path, webhook_max_attempts=3)
    storage = Storage(tmp_path)
    rec = _job(storage, receiver.url, "job_giveup")
    d = webhooks.Deliverer(settings, conn, storage)
    delivery = webhooks.schedule(conn, storage, rec, "job.succeeded")
    assert delivery is not None
    for attempt in (1, 2, 3):
        _send(d, delivery)
        status = storage.job(rec.id).webhooks[0]
        assert status.attempts == attempt and not status.delivered
        assert status.gave_up == (attempt == 3) and status.last_status == 503
    # Nothing is left to send: the delivery is gone from Redis and no longer due.
    assert not conn.exists(webhooks.delivery_key(delivery))
    assert conn.zscore(webhooks.DUE_KEY, delivery) is None
    assert len(receiver.deliveries) == 3


def test_a_host_taken_off_the_allow_list_is_refused_at_delivery(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    rec, delivery = _scheduled(conn, storage, receiver.url, "job_refused", "job.succeeded")
    # The job was accepted under a list that named the host; the list has shrunk since.
    d = webhooks.Deliverer(
        _settings(tmp_path, webhook_allowed_hosts=["hooks.example.com"]), conn, storage
    )
    _send(d, delivery)
    status = storage.job(rec.id).webhooks[0]
    assert status.gave_up and not status.delivered and status.last_status is None
    assert status.last_error == "host no longer on the webhook allow-list"
    assert receiver.deliveries == []
    assert not conn.exists(webhooks.delivery_key(delivery))


def test_a_delivery_whose_sender_died_comes_due_again(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, receiver.url, "job_lease")
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    delivery = webhooks.schedule(conn, storage, rec, "job.succeeded")
    assert delivery is not None
    now = time.time()
    assert delivery in d._due(now)
    # A sender claims it, then dies before sending: the lease holds it back from others ...
    assert d._claim(keys=[webhooks.DUE_KEY], args=[delivery, now, now + webhooks.LEASE_S])
    assert delivery not in d._due(now + 1)
    assert not d._claim(
        keys=[webhooks.DUE_KEY], args=[delivery, now + 1, now + 1 + webhooks.LEASE_S]
    )
    # ... until it runs out; then the next sender claims it and it arrives, signed.
    later = now + webhooks.LEASE_S + 1
    assert delivery in d._due(later)
    assert d._claim(keys=[webhooks.DUE_KEY], args=[delivery, later, later + webhooks.LEASE_S])
    _send(d, delivery)
    assert storage.job(rec.id).webhooks[0].delivered
    ((headers, body, _),) = receiver.deliveries
    secret = storage.tenant("acme").webhook_secret
    payload = Webhook(secret).verify(body, headers)
    assert payload["data"]["job_id"] == rec.id and headers["webhook-id"] == delivery


def test_a_receiver_on_a_private_address_is_refused_at_delivery(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    """The job was accepted; the name resolves to this machine when the delivery is sent."""
    storage = Storage(tmp_path)
    rec, delivery = _scheduled(conn, storage, receiver.url, "job_private", "job.succeeded")
    strict = _settings(tmp_path, webhook_allow_private_addresses=False)
    d = webhooks.Deliverer(strict, conn, storage)
    _send(d, delivery)
    status = storage.job(rec.id).webhooks[0]
    assert status.gave_up and not status.delivered and status.last_status is None
    assert "not a public address" in (status.last_error or "")
    assert receiver.deliveries == []


def test_an_ending_scheduled_twice_is_delivered_once(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, receiver.url, "job_twice")
    first = webhooks.schedule(conn, storage, rec, "job.succeeded")
    again = webhooks.schedule(conn, storage, rec, "job.succeeded")
    assert first == again
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    assert first is not None
    _send(d, first)
    # After delivery a third notice of the same ending sends nothing either.
    assert webhooks.schedule(conn, storage, rec, "job.succeeded") == first
    assert not conn.exists(webhooks.delivery_key(first))
    assert len(receiver.deliveries) == 1
    assert [w.event for w in storage.job(rec.id).webhooks] == ["job.succeeded"]


def test_a_listed_delivery_that_redis_lost_is_pushed_again(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    """A crash between the record's update and Redis's: the next notice sends it."""
    storage = Storage(tmp_path)
    rec, delivery = _scheduled(conn, storage, receiver.url, "job_lost", "job.failed")
    conn.delete(webhooks.delivery_key(delivery))
    conn.zrem(webhooks.DUE_KEY, delivery)
    assert webhooks.schedule(conn, storage, rec, "job.failed") == delivery
    _send(webhooks.Deliverer(_settings(tmp_path), conn, storage), delivery)
    assert len(receiver.deliveries) == 1
    assert receiver.deliveries[0][0]["webhook-id"] == delivery


def test_a_slow_receiver_holds_back_only_its_own_webhooks(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    slow = Receiver(fail_first=0, delay_s=1.0)
    storage = Storage(tmp_path)
    try:
        for i in range(8):
            webhooks.schedule(conn, storage, _job(storage, slow.url, f"job_slow{i}"), "job.failed")
        webhooks.schedule(conn, storage, _job(storage, receiver.url, "job_fast"), "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
        fast_at: list[float] = []

        async def go() -> float:
            stop = asyncio.Event()
            loop = asyncio.create_task(d.run(stop, poll_s=0.05))
            t0 = time.monotonic()
            while len(slow.deliveries) < 8 and time.monotonic() - t0 < 20:
                if receiver.deliveries and not fast_at:
                    fast_at.append(time.monotonic() - t0)
                await asyncio.sleep(0.02)
            stop.set()
            await loop
            return time.monotonic() - t0

        took = asyncio.run(go())
    finally:
        slow.close()
    assert len(slow.deliveries) == 8
    # The other receiver's webhook went at once, not after eight slow ones (8 s serially).
    assert fast_at and fast_at[0] < 1.0, fast_at
    # The slow receiver got several at once, never more than its bound.
    assert 2 <= slow.most <= webhooks.PER_RECEIVER
    assert took < 8 * slow.delay_s / 2


def test_after_a_rotation_both_secrets_verify_until_the_overlap_ends(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, receiver.url, "job_rotated")
    old = storage.tenant("acme").webhook_secret
    new = rotate_webhook_secret(storage, "acme").webhook_secret
    assert new != old and storage.tenant("acme").previous_webhook_secret == old

    first = webhooks.schedule(conn, storage, rec, "job.succeeded")
    assert first is not None
    _send(webhooks.Deliverer(_settings(tmp_path), conn, storage), first)
    headers, body, _ = receiver.deliveries[-1]
    assert len(headers["webhook-signature"].split()) == 2
    for secret in (old, new):  # a receiver on either secret accepts it
        Webhook(secret).verify(body, headers)

    # Past the overlap only the new secret signs.
    later = webhooks.schedule(conn, storage, rec, "job.failed")
    assert later is not None
    ended = _settings(tmp_path, webhook_rotation_overlap_s=0)
    _send(webhooks.Deliverer(ended, conn, storage), later)
    headers, body, _ = receiver.deliveries[-1]
    Webhook(new).verify(body, headers)
    with pytest.raises(WebhookVerificationError):
        Webhook(old).verify(body, headers)


def test_schedule_without_a_callback_url_queues_nothing(tmp_path: Path, conn: Redis) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, "", "job_nourl")
    before = conn.zcard(webhooks.DUE_KEY)
    assert webhooks.schedule(conn, storage, rec, "job.succeeded") is None
    assert conn.zcard(webhooks.DUE_KEY) == before
    assert storage.job(rec.id).webhooks == []


def test_schedule_stores_the_delivery_and_makes_it_due_now(tmp_path: Path, conn: Redis) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, "https://hooks.example.com/x", "job_stored")
    t0 = time.time()
    delivery = webhooks.schedule(conn, storage, rec, "job.cancelled")
    assert delivery == webhooks.delivery_id_of(rec, "job.cancelled")
    stored = conn.hgetall(webhooks.delivery_key(delivery))
    assert stored == {
        b"job_id": b"job_stored",
        b"tenant": b"acme",
        b"url": b"https://hooks.example.com/x",
        b"event": b"job.cancelled",
        b"body": stored[b"body"],
        b"attempts": b"0",
    }
    assert b'"type":"job.cancelled"' in stored[b"body"]
    due = conn.zscore(webhooks.DUE_KEY, delivery)
    assert due is not None and t0 <= due <= time.time()
    (status,) = storage.job(rec.id).webhooks
    assert (status.delivery_id, status.event, status.url) == (
        delivery,
        "job.cancelled",
        "https://hooks.example.com/x",
    )
    assert status.attempts == 0 and not status.delivered and not status.gave_up


def _status(storage: Storage, job_id: str) -> webhooks.WebhookStatus:
    (status,) = storage.job(job_id).webhooks
    return status


def test_a_failed_attempt_is_retried_after_its_backoff(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    receiver.fail_first = 1
    settings = _settings(tmp_path, webhook_backoff_s=30.0, webhook_max_attempts=5)
    storage = Storage(tmp_path)
    rec = _job(storage, receiver.url, "job_backoff")
    d = webhooks.Deliverer(settings, conn, storage)
    delivery = webhooks.schedule(conn, storage, rec, "job.succeeded")
    assert delivery is not None
    t0 = time.time()
    _send(d, delivery)
    status = _status(storage, rec.id)
    assert (status.attempts, status.last_status, status.last_error) == (1, 503, "HTTP 503")
    assert not status.delivered and not status.gave_up
    assert conn.hget(webhooks.delivery_key(delivery), "attempts") == b"1"
    due = conn.zscore(webhooks.DUE_KEY, delivery)
    assert due is not None and t0 + 30 <= due <= time.time() + 30
    assert delivery not in d._due(time.time())
    _send(d, delivery)  # the second attempt succeeds
    status = _status(storage, rec.id)
    assert status.delivered and status.attempts == 2 and status.last_status == 204
    assert status.last_error is None and not status.gave_up
    assert status.updated_at >= rec.created_at
    headers, body, _ = receiver.deliveries[-1]
    assert headers["content-type"] == "application/json"
    assert headers["user-agent"] == "soac-webhooks/1"
    assert headers["webhook-id"] == delivery
    assert abs(int(headers["webhook-timestamp"]) - time.time()) < 5
    assert webhooks.verify(storage.tenant("acme").webhook_secret, headers, body)
    assert conn.zscore(webhooks.DUE_KEY, delivery) is None


def test_a_receiver_that_cannot_be_reached_is_retried(tmp_path: Path, conn: Redis) -> None:
    url = f"http://127.0.0.1:{free_port()}/hooks"  # nothing listens there
    storage = Storage(tmp_path)
    rec = _job(storage, url, "job_unreachable")
    d = webhooks.Deliverer(_settings(tmp_path, webhook_max_attempts=2), conn, storage)
    delivery = webhooks.schedule(conn, storage, rec, "job.failed")
    assert delivery is not None
    _send(d, delivery)
    status = _status(storage, rec.id)
    assert (status.last_error or "").startswith("ConnectError: ")
    assert status.last_status is None and status.attempts == 1 and not status.gave_up
    assert conn.exists(webhooks.delivery_key(delivery))
    _send(d, delivery)
    assert _status(storage, rec.id).gave_up
    assert not conn.exists(webhooks.delivery_key(delivery))


def test_a_name_that_does_not_resolve_is_retried_not_given_up(tmp_path: Path, conn: Redis) -> None:
    url = "https://hooks.nonexistent.invalid/x"
    storage = Storage(tmp_path)
    rec = _job(storage, url, "job_dns")
    settings = _settings(
        tmp_path, webhook_allowed_hosts=["*.nonexistent.invalid"],
        webhook_allow_private_addresses=False, webhook_max_attempts=3,
    )  # fmt: skip
    d = webhooks.Deliverer(settings, conn, storage)
    delivery = webhooks.schedule(conn, storage, rec, "job.failed")
    assert delivery is not None
    _send(d, delivery)
    status = _status(storage, rec.id)
    assert (status.last_error or "").startswith("cannot resolve the host (")
    assert status.attempts == 1 and not status.gave_up and not status.delivered
    assert conn.zscore(webhooks.DUE_KEY, delivery) is not None


def test_a_tenant_without_a_secret_is_not_sent_to(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    rec, delivery = _scheduled(conn, storage, receiver.url, "job_nosecret", "job.failed")
    (tmp_path / "tenants" / "acme.json").unlink()
    d = webhooks.Deliverer(_settings(tmp_path, webhook_max_attempts=4), conn, storage)
    _send(d, delivery)
    status = _status(storage, rec.id)
    assert status.last_error == "tenant 'acme' has no webhook secret"
    assert status.attempts == 1 and not status.gave_up
    assert receiver.deliveries == []


def test_a_delivery_gone_from_redis_is_dropped_from_the_due_list(
    tmp_path: Path, conn: Redis
) -> None:
    d = webhooks.Deliverer(_settings(tmp_path), conn, Storage(tmp_path))
    conn.zadd(webhooks.DUE_KEY, {"msg_orphan": time.time()})
    _send(d, "msg_orphan")
    assert conn.zscore(webhooks.DUE_KEY, "msg_orphan") is None


def test_a_deleted_job_does_not_stop_its_delivery(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    _, delivery = _scheduled(conn, storage, receiver.url, "job_deleted", "job.succeeded")
    shutil.rmtree(tmp_path / "jobs" / "job_deleted")
    _send(webhooks.Deliverer(_settings(tmp_path), conn, storage), delivery)
    assert len(receiver.deliveries) == 1
    assert not conn.exists(webhooks.delivery_key(delivery))


def test_only_the_named_delivery_of_a_job_is_updated(tmp_path: Path, conn: Redis) -> None:
    storage = Storage(tmp_path)
    rec = _job(storage, "https://hooks.example.com/x", "job_two")
    first = webhooks.schedule(conn, storage, rec, "job.succeeded")
    second = webhooks.schedule(conn, storage, rec, "job.failed")
    assert first is not None and second is not None
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    before = storage.job(rec.id).webhooks
    d._record(rec.id, second, attempts=7, last_error="x")
    a, b = storage.job(rec.id).webhooks
    assert (a.delivery_id, a.attempts, a.last_error) == (first, 0, None)
    assert a.updated_at == before[0].updated_at
    assert (b.delivery_id, b.attempts, b.last_error) == (second, 7, "x")
    assert b.updated_at > before[1].updated_at


def test_deferring_moves_only_a_listed_delivery_and_only_later(tmp_path: Path, conn: Redis) -> None:
    d = webhooks.Deliverer(_settings(tmp_path), conn, Storage(tmp_path))
    conn.zadd(webhooks.DUE_KEY, {"msg_defer": 100.0})
    d._defer("msg_defer", 50.0)
    assert conn.zscore(webhooks.DUE_KEY, "msg_defer") == 100.0
    d._defer("msg_defer", 200.0)
    assert conn.zscore(webhooks.DUE_KEY, "msg_defer") == 200.0
    d._defer("msg_absent", 300.0)  # a delivery finished meanwhile is not brought back
    assert conn.zscore(webhooks.DUE_KEY, "msg_absent") is None


def test_the_due_list_is_bounded_and_in_due_order(tmp_path: Path, conn: Redis) -> None:
    d = webhooks.Deliverer(_settings(tmp_path), conn, Storage(tmp_path))
    many = {f"msg_b{i:03d}": float(i) for i in range(3 * webhooks.MAX_IN_FLIGHT)}
    conn.zadd(webhooks.DUE_KEY, many)
    due = d._due(1e6)
    assert due == sorted(many)[: 2 * webhooks.MAX_IN_FLIGHT]
    assert d._due(4.5) == ["msg_b000", "msg_b001", "msg_b002", "msg_b003", "msg_b004"]


def _run_until(d: webhooks.Deliverer, done: Callable[[], bool], limit_s: float = 15.0) -> float:
    """Run the delivery loop as the API does until ``done()``; the seconds it took."""

    async def go() -> float:
        stop = asyncio.Event()
        loop = asyncio.create_task(d.run(stop, poll_s=0.05))
        t0 = time.monotonic()
        while not done() and time.monotonic() - t0 < limit_s:
            await asyncio.sleep(0.02)
        took = time.monotonic() - t0
        stop.set()
        await asyncio.wait_for(loop, 10)
        return took

    return asyncio.run(go())


def test_the_loop_sends_what_is_due_and_stops(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    storage = Storage(tmp_path)
    ids = [
        webhooks.schedule(conn, storage, _job(storage, receiver.url, f"job_loop{i}"), "job.failed")
        for i in range(3)
    ]
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    _run_until(d, lambda: len(receiver.deliveries) >= 3, limit_s=10)
    assert sorted(h["webhook-id"] for h, _, _ in receiver.deliveries) == sorted(ids)
    assert all(storage.job(f"job_loop{i}").webhooks[0].delivered for i in range(3))


def test_a_receiver_slower_than_the_timeout_is_cut_off(tmp_path: Path, conn: Redis) -> None:
    slow = Receiver(fail_first=0, delay_s=3.0)
    storage = Storage(tmp_path)
    try:
        rec, _ = _scheduled(conn, storage, slow.url, "job_timeout", "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path, webhook_timeout_s=0.3), conn, storage)
        took = _run_until(d, lambda: storage.job(rec.id).webhooks[0].attempts > 0)
    finally:
        slow.close()
    status = storage.job(rec.id).webhooks[0]
    assert (status.last_error or "").startswith("ReadTimeout"), status
    assert not status.delivered and took < 2.5


class _Answering:
    """A receiver on a free port whose every POST is answered by ``answer()`` (run in the
    request's own thread): the status and any headers to send."""

    def __init__(self, answer: Callable[[], tuple[int, dict[str, str]]]) -> None:
        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                self.rfile.read(int(self.headers["Content-Length"]))
                code, headers = answer()
                self.send_response(code)
                for name, value in {**headers, "Content-Length": "0"}.items():
                    self.send_header(name, value)
                self.end_headers()

            def log_message(self, *args: object) -> None:
                pass

        port = free_port()
        self.url = f"http://127.0.0.1:{port}/hooks"
        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def test_a_redirect_is_not_followed(tmp_path: Path, conn: Redis, receiver: Receiver) -> None:
    """A receiver cannot send a signed webhook on to an address the checks never saw."""
    redirect = _Answering(lambda: (307, {"Location": receiver.url}))
    storage = Storage(tmp_path)
    try:
        rec, _ = _scheduled(conn, storage, redirect.url, "job_redirect", "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
        _run_until(d, lambda: storage.job(rec.id).webhooks[0].attempts > 0)
    finally:
        redirect.close()
    status = storage.job(rec.id).webhooks[0]
    assert status.last_status == 307 and status.last_error == "HTTP 307"
    assert receiver.deliveries == []


def test_one_receiver_gets_its_bound_at_once_and_every_webhook(tmp_path: Path, conn: Redis) -> None:
    slow = Receiver(fail_first=0, delay_s=0.4)
    storage = Storage(tmp_path)
    try:
        for i in range(10):
            webhooks.schedule(conn, storage, _job(storage, slow.url, f"job_bound{i}"), "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
        _run_until(d, lambda: len(slow.deliveries) >= 10)
    finally:
        slow.close()
    assert len(slow.deliveries) == 10
    assert slow.most == webhooks.PER_RECEIVER


def test_the_loop_retries_a_failed_attempt(tmp_path: Path, conn: Redis, receiver: Receiver) -> None:
    receiver.fail_first = 1
    storage = Storage(tmp_path)
    rec, _ = _scheduled(conn, storage, receiver.url, "job_loop_retry", "job.failed")
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    _run_until(d, lambda: storage.job(rec.id).webhooks[0].delivered)
    status = storage.job(rec.id).webhooks[0]
    assert status.delivered and status.attempts == 2 and len(receiver.deliveries) == 2


def test_a_due_id_without_a_delivery_holds_nothing_back(
    tmp_path: Path, conn: Redis, receiver: Receiver
) -> None:
    conn.zadd(webhooks.DUE_KEY, {"msg_gone": 1.0})  # due long before the real one
    storage = Storage(tmp_path)
    _scheduled(conn, storage, receiver.url, "job_after_orphan", "job.failed")
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    _run_until(d, lambda: bool(receiver.deliveries))
    assert len(receiver.deliveries) == 1
    assert conn.zscore(webhooks.DUE_KEY, "msg_gone") is None


def test_two_api_processes_send_each_webhook_once(tmp_path: Path, conn: Redis) -> None:
    """Every API replica runs a loop; a claimed delivery is leased to one of them."""
    slow = Receiver(fail_first=0, delay_s=0.5)
    storage = Storage(tmp_path)
    try:
        for i in range(3):
            webhooks.schedule(conn, storage, _job(storage, slow.url, f"job_once{i}"), "job.failed")
        settings = _settings(tmp_path)
        a = webhooks.Deliverer(settings, conn, storage)
        b = webhooks.Deliverer(settings, conn, storage)

        async def go() -> None:
            stop = asyncio.Event()
            loops = [asyncio.create_task(x.run(stop, poll_s=0.05)) for x in (a, b)]
            t0 = time.monotonic()
            while len(slow.deliveries) < 3 and time.monotonic() - t0 < 10:
                await asyncio.sleep(0.02)
            await asyncio.sleep(1.0)  # time for a second sender to send a copy
            stop.set()
            await asyncio.gather(*loops)

        asyncio.run(go())
    finally:
        slow.close()
    ids = [h["webhook-id"] for h, _, _ in slow.deliveries]
    assert len(ids) == 3 and len(set(ids)) == 3, ids


def test_a_stopping_loop_finishes_what_is_in_flight(tmp_path: Path, conn: Redis) -> None:
    slow = Receiver(fail_first=0, delay_s=0.5)
    storage = Storage(tmp_path)
    try:
        rec, _ = _scheduled(conn, storage, slow.url, "job_in_flight", "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
        # Stopped while the receiver still holds the delivery.
        _run_until(d, lambda: slow.open > 0, limit_s=10)
    finally:
        slow.close()
    assert storage.job(rec.id).webhooks[0].delivered
    assert len(slow.deliveries) == 1


def test_a_second_notice_of_a_pending_delivery_leaves_it_as_it_is(
    tmp_path: Path, conn: Redis
) -> None:
    """A notice while an earlier attempt's retry is waiting keeps its count and its time."""
    storage = Storage(tmp_path)
    rec, delivery = _scheduled(
        conn, storage, "https://hooks.example.com/x", "job_pending", "job.failed"
    )
    conn.hset(webhooks.delivery_key(delivery), "attempts", 2)
    conn.zadd(webhooks.DUE_KEY, {delivery: 4_000_000_000.0})
    assert webhooks.schedule(conn, storage, rec, "job.failed") == delivery
    assert conn.hget(webhooks.delivery_key(delivery), "attempts") == b"2"
    assert conn.zscore(webhooks.DUE_KEY, delivery) == 4_000_000_000.0


@pytest.mark.parametrize(("code", "delivered"), [(200, True), (299, True), (300, False)])
def test_only_a_2xx_answer_is_a_delivery(
    tmp_path: Path, conn: Redis, code: int, delivered: bool
) -> None:
    server = _Answering(lambda: (code, {}))
    storage = Storage(tmp_path)
    try:
        rec = _job(storage, server.url, f"job_status{code}")
        delivery = webhooks.schedule(conn, storage, rec, "job.failed")
        assert delivery is not None
        _send(webhooks.Deliverer(_settings(tmp_path), conn, storage), delivery)
    finally:
        server.close()
    status = _status(storage, rec.id)
    assert status.delivered is delivered and status.last_status == code
    assert status.last_error == (None if delivered else f"HTTP {code}")


def test_a_failed_attempt_is_logged_for_the_operator(
    tmp_path: Path, conn: Redis, receiver: Receiver, caplog: pytest.LogCaptureFixture
) -> None:
    receiver.fail_first = 1
    storage = Storage(tmp_path)
    _, delivery = _scheduled(conn, storage, receiver.url, "job_logged", "job.failed")
    d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
    with caplog.at_level(logging.WARNING, logger="soac.webhooks"):
        _send(d, delivery)
        _send(d, delivery)
    warnings = [r.getMessage() for r in caplog.records if r.name == "soac.webhooks"]
    assert warnings == [f"webhook {delivery} to {receiver.url}: HTTP 503 (attempt 1)"]


class _Staggered:
    """Holds its first two deliveries 1.5 s and the others 0.1 s; keeps the most at once."""

    def __init__(self) -> None:
        self.count = self.open = self.most = 0
        self.lock = threading.Lock()

    def answer(self) -> tuple[int, dict[str, str]]:
        with self.lock:
            self.count += 1
            slow = self.count <= 2
            self.open += 1
            self.most = max(self.most, self.open)
        time.sleep(1.5 if slow else 0.1)
        with self.lock:
            self.open -= 1
        return 204, {}


def test_a_receivers_bound_counts_what_is_still_in_flight(tmp_path: Path, conn: Redis) -> None:
    """Two slow deliveries stay open while quick ones end: the freed places are refilled,
    never more than the bound."""
    stagger = _Staggered()
    server = _Answering(stagger.answer)
    storage = Storage(tmp_path)
    try:
        ids = [f"job_stagger{i}" for i in range(8)]
        for job_id in ids:
            webhooks.schedule(conn, storage, _job(storage, server.url, job_id), "job.failed")
        d = webhooks.Deliverer(_settings(tmp_path), conn, storage)
        _run_until(d, lambda: all(storage.job(j).webhooks[0].delivered for j in ids))
    finally:
        server.close()
    assert stagger.count == 8
    assert stagger.most == webhooks.PER_RECEIVER
