"""Service configuration: ``SOAC_``-prefixed environment variables, mirrored by ``soac serve``."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class ServiceSettings(BaseSettings):
    """Everything the API, the workers and ``soac serve`` read from the environment.

    Every field is the environment variable ``SOAC_<FIELD>`` (``SOAC_DATA_DIR``,
    ``SOAC_REDIS_URL``...). API and workers must agree on ``data_dir`` (shared storage)
    and ``redis_url``.
    """

    model_config = SettingsConfigDict(env_prefix="SOAC_", extra="ignore")

    data_dir: Path = Path("soac-data")
    """Storage root: drive logs, job records, results, previews, checkpoints, keys."""
    redis_url: str | None = None
    """Redis of the job queue; ``soac serve`` starts a private ``redis-server`` when unset."""
    host: str = "127.0.0.1"
    """Address the API listens on."""
    port: int = Field(8000, ge=0, le=65535)
    """Port the API listens on (0: any free port)."""
    workers: int = Field(1, ge=0)
    """Workers ``soac serve`` starts next to the API (one per GPU where there are GPUs)."""
    validation_workers: int = Field(1, ge=0)
    """Validation workers ``soac serve`` starts next to the API (uploads are validated by
    them; 0 where they run elsewhere, as in the compose file)."""
    worker_threads: int | None = Field(None, ge=1)
    """CPU threads of torch in each job's work horse (its ``OMP_NUM_THREADS``). Unset, a
    lone worker's horse takes every core, and ``soac serve`` gives each of several CPU
    workers its share: two horses each on every core wait on each other's threads."""
    max_upload_bytes: int = Field(8 << 30, gt=0)
    """Largest drive-log archive accepted; a bigger upload is refused with 413."""
    max_unpacked_bytes: int = Field(32 << 30, gt=0)
    """Bytes an archive may unpack to (zip and tar bombs are refused)."""
    max_archive_members: int = Field(500_000, gt=0)
    """Files and folders an archive may hold."""
    job_timeout_s: int = Field(6 * 3600, gt=0)
    """Wall-clock limit of one calibration attempt; the worker kills it past this."""
    job_retries: int = Field(2, ge=0)
    """Further attempts after a worker died or a job failed; each resumes from its checkpoint."""
    job_retry_delays_s: list[int] = Field(default_factory=lambda: [5, 30, 120])
    """Wait before each retry (the last one repeats when there are more retries)."""
    queue_name: str = "soac-calibration"
    """RQ queue the API enqueues to and the workers listen on."""
    validation_queue_name: str = "soac-validation"
    """The CPU queue on which uploads are unpacked and validated (``soac worker
    --validation``; ``soac serve`` starts one such worker)."""
    webhook_max_attempts: int = Field(8, ge=1)
    """Deliveries of one webhook before it is given up."""
    webhook_backoff_s: float = Field(2.0, gt=0)
    """First retry delay of a webhook; each later one doubles, up to ``webhook_backoff_max_s``."""
    webhook_backoff_max_s: float = Field(600.0, gt=0)
    """Longest delay between two deliveries of one webhook."""
    webhook_allowed_hosts: list[str] = Field(default_factory=list)
    """Hosts a job's ``callback_url`` may name: exact names, or ``*.example.com`` for a
    domain's subdomains. Empty: no webhooks. An allow-list, because the API would otherwise
    send requests wherever a caller asks (internal addresses included)."""
    webhook_rotation_overlap_s: int = Field(24 * 3600, ge=0)
    """How long after a rotation deliveries carry the old secret's signature beside the new."""
    webhook_allow_http: bool = False
    """Let webhooks go over plain http (a test rig, a receiver on a trusted network)."""
    webhook_allow_private_addresses: bool = False
    """Let webhooks reach loopback, private, link-local and other non-public addresses,
    which are refused after resolving the host otherwise (metadata services, the API's own
    machine)."""
    max_json_bytes: int = Field(1 << 20, gt=0)
    """Largest request body of every route but the drive-log upload (413 beyond)."""
    webhook_timeout_s: float = Field(10.0, gt=0)
    """Time one webhook delivery may take."""
    idempotency_ttl_s: int = Field(24 * 3600, gt=0)
    """How long an ``Idempotency-Key`` is remembered."""
    sse_heartbeat_s: float = Field(15.0, gt=0)
    """Interval of keep-alive comments on the server-sent event stream."""
    worker_heartbeat_s: int = Field(10, gt=0)
    """How often a worker proves it is alive; ``/readyz`` counts live workers, and a
    running job whose worker missed two beats is treated as abandoned."""
    max_active_jobs_per_tenant: int = Field(20, ge=1)
    """Jobs one tenant may have queued or running at once (429 beyond, with Retry-After)."""
    max_concurrent_uploads_per_tenant: int = Field(4, ge=1)
    """Uploads one tenant may have in flight at once (429 beyond, with Retry-After)."""
    checkpoint_retention_s: float | None = Field(86400.0, gt=0)
    """An ended job's checkpoints are deleted this long after it ended (they serve only its
    retries); unset keeps them."""
    job_retention_s: float | None = Field(None, gt=0)
    """Ended jobs, with their results, previews and losses, are deleted this long after they
    ended, except those a vehicle accepted and those still delivering a webhook; unset
    (the default) keeps them."""
    housekeeping_interval_s: float = Field(600.0, gt=0)
    """How often each API process sweeps staging folders and applies the retention."""
    max_stored_bytes_per_tenant: int = Field(1 << 40, gt=0)
    """Bytes of unpacked drive logs one tenant may keep (429 beyond); deleting logs frees
    room. Uploads in flight together may each pass the check, so a tenant can exceed it by
    at most its concurrent uploads."""
    max_job_steps: int = Field(24_000, gt=0)
    """Most optimizer steps (``epochs`` x ``steps_per_epoch``) a job may ask for; four times
    the largest preset's. Every other sizing field is bounded by ``service.config_bounds``."""
    preview_frames: int = Field(3, ge=1, le=20)
    """Frames per camera rendered as previews (spread over the log), prior and result each."""
    reaper_interval_s: float = Field(3.0, gt=0)
    """How often the API looks for jobs abandoned by dead workers."""

    def redis_url_or_fail(self) -> str:
        if not self.redis_url:
            raise RuntimeError("SOAC_REDIS_URL is not set (soac serve sets it for its children)")
        return self.redis_url
