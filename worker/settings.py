"""Farm configuration from the environment (prefix HIVIZ_). Defaults run on one machine as is."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def _default_storage() -> str:
    return (Path.cwd() / "hiviz-data").as_uri()


def _default_cache() -> str:
    return str(Path.home() / ".cache" / "hiviz")


class FarmSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HIVIZ_", extra="ignore")

    redis_url: str | None = Field(
        default=None, description="redis://HOST:PORT/DB of the farm; unset renders locally")
    storage_url: str = Field(
        default_factory=_default_storage,
        description="fsspec URL under which jobs/<id>/ and scenes/ live (file:// or s3://)")
    storage_options: dict = Field(
        default_factory=dict, description="fsspec options as JSON, e.g. {\"endpoint_url\": ...}")
    cache_dir: str = Field(
        default_factory=_default_cache, description="per-host cache of scene packs")
    cache_max_bytes: int = Field(
        default=20 << 30, ge=0, description="size the host's pack cache is kept under, by deleting "
        "the packs used least recently (none used in the last 10 minutes); 0: no limit")
    # Reliability timings. A dead worker's lease runs out after heartbeat_ttl; the reaper, run by
    # every live worker every reaper_interval, re-enqueues its task: worst case ttl + interval.
    heartbeat_interval: float = 2.0
    heartbeat_ttl: float = 12.0
    reaper_interval: float = 4.0
    reconcile_interval: float = 15.0
    # Rendering yields the CPU to what shares the host with it (the API, Redis, the worker's own
    # heartbeat thread): work horses run at this niceness. Alone on a host they still get it all.
    horse_nice: int = Field(default=10, ge=0, le=19, description="niceness of work horses (0-19)")
    # Per-task caps enforced by the worker on its work horse.
    task_timeout: int = Field(default=1800, description="wall-clock seconds per task")
    task_memory_mb: int = Field(default=4096, description="private memory per work horse, MiB")
    plan_workers: int = Field(
        default=0, ge=0, description="workers a submit cuts `auto` windows for, at least (the live "
        "ones if more): under an autoscaler its ceiling, or a job sent to an idle farm is cut "
        "for the one worker that is up and cannot use the ones that scale in")
    redis_start_wait: float = Field(
        default=60.0, ge=0, description="seconds a starting worker waits for an unreachable Redis "
        "(a farm's pods start in any order) before it gives up")
    # Bounded retries: attempts per task; RQ retries exceptions with these backoff delays.
    max_attempts: int = 3
    retry_backoff: list[int] = Field(default_factory=lambda: [1, 4])
    # A worker with this many failures on one job is kept off that job.
    worker_failure_limit: int = 2


def without_password(url: str) -> str:
    """`url` with its password (a Redis URL's, for logs) replaced by ***."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.hostname or ""
    netloc = f"{user}:***@{host}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


@lru_cache(maxsize=1)
def get_settings() -> FarmSettings:
    return FarmSettings()
