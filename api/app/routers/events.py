"""`GET /v1/jobs/{id}/events`: the job's event stream as server-sent events, in order.

Events are the farm's own (worker.state `job:<id>:events`): `window` (a window of a frame is
stored: frame, window, worker, ms), `frame` (a frame is assembled), `task` (a task failed or was
retried) and `job` (state changes). Each SSE id is the Redis stream id, so a client that
reconnects with `Last-Event-ID` continues where it was; a new one gets the job's history first.
The stream ends after the job's terminal state, or when the token that opened it is revoked.
"""

from __future__ import annotations

import json
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import AfterValidator
from starlette.concurrency import run_in_threadpool

from api.app.auth import still_allowed
from api.app.deps import CtxDep, TenantDep
from api.app.errors import TooManyStreams
from api.app.jobs import owned_job
from api.app.schemas import Problem
from worker.state import TERMINAL, FarmState

router = APIRouter(prefix="/v1/jobs/{job_id}", tags=["events"])
STREAM_ID = r"^[0-9]{1,20}-[0-9]{1,20}$"
REVOCATION_CHECK_S = 3.0


def _redis_stream_id(value: str | None) -> str | None:
    """Both halves of a Redis stream id are 64-bit: past that XREAD fails inside the stream."""
    if value is not None and any(int(part) >= 2**64 for part in value.split("-")):
        raise ValueError("event ids are two numbers below 2^64 (as the stream gave them)")
    return value


StreamId = Annotated[str | None, AfterValidator(_redis_stream_id)]


async def _owned(job_id: str, ctx: CtxDep, tenant: TenantDep) -> dict[str, Any]:
    return await run_in_threadpool(owned_job, ctx, tenant, job_id)


async def _stream_slot(ctx: CtxDep, tenant: TenantDep) -> AsyncIterator[None]:
    """A place among this process's open streams, held while the stream runs (FastAPI runs a
    yield dependency's exit after the response's last byte)."""
    s = ctx.settings
    mine, total = ctx.open_streams.get(tenant, 0), sum(ctx.open_streams.values())
    for count, limit, whose in ((mine, s.max_streams_per_tenant, f" of tenant {tenant!r}"),
                                (total, s.max_streams, "")):
        if count >= limit:
            raise TooManyStreams(f"{count} event streams{whose} are open here; the limit is {limit}: "
                                 "close a page following a job, or poll the job instead",
                                 headers={"Retry-After": "5"})
    ctx.open_streams[tenant] = mine + 1
    try:
        yield
    finally:
        left = ctx.open_streams.get(tenant, 1) - 1
        if left > 0:
            ctx.open_streams[tenant] = left
        else:
            ctx.open_streams.pop(tenant, None)


@router.get("/events", response_class=EventSourceResponse,
            responses={404: {"model": Problem}, 429: {"model": Problem}},
            summary="Live events of a job (server-sent events)")
async def job_events(
    job_id: str, request: Request, ctx: CtxDep, job: Annotated[dict, Depends(_owned)],
    _slot: Annotated[None, Depends(_stream_slot)],
    last_event_id: Annotated[StreamId, Header(pattern=STREAM_ID)] = None,
    after: Annotated[StreamId, Query(
        pattern=STREAM_ID, description="start after this event id (as Last-Event-ID does)")] = None,
) -> AsyncIterator[ServerSentEvent]:
    cursor = last_event_id or after or "0-0"
    key = f"{FarmState.job_key(job_id)}:events"
    ended = job["state"] in TERMINAL
    checked = time.monotonic()
    while True:
        # The token is asked again every few seconds, busy or idle: a revoked one ends the stream.
        if time.monotonic() - checked > REVOCATION_CHECK_S:
            if not await still_allowed(request, ctx):
                return
            checked = time.monotonic()
        got = await ctx.aio_streams.xread({key: cursor}, count=500, block=ctx.settings.sse_poll_ms)
        entries = [e for _stream, es in got or [] for e in es]
        for eid, fields in entries:
            cursor = eid
            data = json.loads(fields.get("data") or "{}")
            yield ServerSentEvent(id=eid, event=fields.get("type", "message"), data=data)
            if fields.get("type") == "job" and data.get("state") in TERMINAL:
                ended = True
        if entries:
            continue
        state = await ctx.aio_streams.hget(FarmState.job_key(job_id), "state")
        if state is None or (ended and state in TERMINAL):
            return
