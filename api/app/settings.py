"""API configuration: the farm's settings (HIVIZ_ prefix) plus what only the web service needs.

Validated at start-up: `no_auth` (the single-user mode of `hiviz up --no-auth`) is refused unless
the server binds to loopback, so an unauthenticated farm is never reachable from another host.
"""

from __future__ import annotations

import ipaddress

from pydantic import Field, model_validator

from worker.settings import FarmSettings

DEFAULT_REDIS_URL = "redis://127.0.0.1:6379/0"
LOCAL_TENANT = "local"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ApiSettings(FarmSettings):
    host: str = Field(default="127.0.0.1", description="address `hiviz serve` binds to")
    port: int = Field(default=8000, ge=1, le=65535)
    no_auth: bool = Field(
        default=False, description="single-user mode without tokens; loopback only")
    max_upload_bytes: int = Field(default=512 << 20, gt=0, description="largest scene bundle")
    max_json_bytes: int = Field(default=4 << 20, gt=0, description="largest JSON request body")
    tenant_max_inflight: int = Field(
        default=20, ge=1, description="jobs of one tenant queued, running or paused at once")
    cors_origins: list[str] = Field(
        default_factory=list, description="origins allowed by CORS; empty: CORS off")
    max_tasks_per_job: int = Field(
        default=20_000, ge=1, description="tasks of one job: windows x frame chunks, plus one "
        "assembly per frame and the finish")
    ingest_timeout: int = Field(default=900, gt=0, description="seconds per ingest task")
    idempotency_ttl: int = Field(default=24 * 3600, gt=0, description="seconds a key is kept")
    sse_poll_ms: int = Field(default=5000, ge=100, description="longest wait on the event stream")
    max_streams_per_tenant: int = Field(
        default=20, ge=1, description="event streams one tenant holds open per API process (429 past it)")
    max_streams: int = Field(
        default=200, ge=1, description="event streams open per API process, all tenants (429 past it)")
    request_head_timeout: float = Field(
        default=20.0, gt=0, description="seconds a connection may take to send a request's whole head "
        "(request line and headers); slower ones are closed (api/app/http_protocol.py)")

    @model_validator(mode="after")
    def _no_auth_only_on_loopback(self) -> ApiSettings:
        if self.no_auth and not is_loopback(self.host):
            raise ValueError(
                f"no_auth serves every request as one user: it binds to 127.0.0.1 only, not "
                f"{self.host!r} (drop HIVIZ_NO_AUTH or bind to loopback)")
        return self

    @property
    def redis(self) -> str:
        return self.redis_url or DEFAULT_REDIS_URL
