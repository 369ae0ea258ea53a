"""Jobs through the API: validating and submitting a spec for a tenant, reading a job's
progress and ETA, and the control verbs. The farm (worker.dispatch, worker.state) does the work;
this adds scenes by id, tenants, idempotency and the in-flight limit.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from typing import Any

from pydantic import Field, ValidationError, field_validator

from api.app.context import Context
from api.app.errors import (
    Conflict,
    IdempotencyKeyReused,
    InvalidRequest,
    NotFound,
    SceneNotReady,
    TooManyJobs,
)
from api.app.errors import validation_errors as _errors
from api.app.records import new_id
from api.app.scenes import pack_ref, scene_out
from api.app.schemas import ControlOut, JobList, JobOut, JobSummary, Progress
from worker.planner import DoesNotFit, window_size
from worker.spec import JobSpec
from worker.state import TERMINAL, FarmState

SCENE_ID = re.compile(r"^[0-9a-f]{32}$")
SCENE_REF = re.compile(r"^([0-9a-f]{32}|(office|office-flat|tower):[0-9]{1,3})$")
BUILTIN = re.compile(r"^(office|office-flat|tower):(\d{1,3})$")
RESERVATION_GRACE_S = 120.0  # a reservation without a job yet may be a submit under way
IDEMPOTENT_WAIT_S = 10.0


class JobRequest(JobSpec):
    """A job spec as a client sends it: the farm's JobSpec, with `scene` a scene id or a
    built-in scene (never a path: nothing a client sends names a file)."""

    scene: str = Field(
        json_schema_extra={"pattern": SCENE_REF.pattern},
        description="a scene id from `POST /v1/scenes` (state ready), or a built-in scene: "
        "`office:N` (the seed's office block, N^3 modules), `office-flat:N` or `tower:N` (the "
        "lowest N stories of the tiling paper's 408-story tower)",
        examples=["office:1"])

    @field_validator("scene")
    @classmethod
    def _scene_is_id_or_builtin(cls, value: str) -> str:
        if not SCENE_REF.match(value):
            raise ValueError("a scene is a scene id (32 hex digits, from POST /v1/scenes) or "
                             "office:N / office-flat:N / tower:N; paths and URLs are not accepted")
        return value


def resolve_scene(ctx: Context, tenant: str, req: JobRequest) -> tuple[str, dict]:
    """The farm's scene string for the request, and the scene's summary: an uploaded scene's,
    or for a built-in scene its cameras, listed as ingest lists an upload's."""
    builtin = BUILTIN.match(req.scene)
    if builtin:
        from renderer.ingest import camera_summary
        from renderer.scenes import builtin_cameras

        try:
            cameras = builtin_cameras(req.scene)  # (N checked against the scene's bounds)
        except ValueError as exc:
            raise _invalid("scene", str(exc)) from None
        farm_scene, summary = req.scene, {"cameras": camera_summary(cameras)}
    else:
        scene = ctx.records.scene(tenant, req.scene)
        if scene is None:
            raise _invalid("scene", f"no scene {req.scene}")
        out = scene_out(ctx, scene)
        if out.state != "ready":
            why = f": {out.reason}" if out.reason else " (its ingest is still running)"
            raise SceneNotReady(f"scene {req.scene} is {out.state}{why}", scene=req.scene,
                                scene_state=out.state, code=out.code)
        farm_scene, summary = pack_ref(scene["sha"]), (out.summary.model_dump() if out.summary else {})
    name = (req.camera or {}).get("scene_camera")
    if name is not None and name not in summary.get("cameras", {}):
        from renderer.camera_path import no_such_camera

        raise _invalid("camera.scene_camera",
                       no_such_camera(name, summary.get("cameras", {}), summary.get("warnings", [])))
    return farm_scene, summary


def _invalid(field: str, message: str) -> InvalidRequest:
    return InvalidRequest(f"body.{field}: {message}", errors=[
        {"path": f"body.{field}", "loc": ["body", *field.split(".")], "message": message,
         "type": "value_error"}])


def check_size(ctx: Context, spec: JobSpec) -> None:
    first, last = spec.frame_range()
    frames = last - first + 1
    chunks = -(-frames // spec.chunk)  # in integers: no float to overflow
    live = ctx.live_workers()
    try:  # as the farm's plan will (worker/planner.py), without planning a million frames
        size = window_size(spec, chunks, ctx.farm.planned_workers(live), ctx.farm.task_memory_bytes(live))
    except DoesNotFit as exc:
        raise _invalid(exc.field, str(exc)) from None
    # Every task the farm records at submit, in one transaction: a render task per window and
    # frame chunk, an assembly task per frame, and the finish. (Counting render tasks alone let a
    # million-frame job in, whose submit then timed out in Redis: a 500.)
    tasks = math.ceil(spec.width / size) * math.ceil(spec.height / size) * chunks + frames + 1
    limit = ctx.settings.max_tasks_per_job
    if tasks > limit:
        raise _invalid("frames", f"the job would make {tasks:,} tasks (windows x frame chunks, "
                       f"one assembly per frame and the finish); the limit is {limit:,}: use fewer frames, "
                       f"a larger chunk or larger windows")


def submit_spec(ctx: Context, tenant: str, spec: JobSpec, scene_name: str, job_id: str) -> None:
    """Queue `spec` as `tenant`'s job `job_id`, as every submit does (the API's, and `hiviz
    render --farm --tenant`): within the task limit and the tenant's jobs in flight, on the
    farm, and in the API's records under the scene name the submitter gave."""
    check_size(ctx, spec)
    _reserve(ctx, tenant, job_id)
    try:
        # Listed before it is queued, so the farm never runs a job its tenant cannot see (a
        # record whose job never reached the farm is not listed: list_jobs skips it). A job
        # half-queued when Redis failed stays listed: the reconciler finishes queueing it.
        ctx.records.add_job(tenant, job_id, time.time(), scene_name)
        ctx.farm.submit(spec, job_id=job_id, tenant=tenant)
    except Exception as exc:
        ctx.records.release_inflight(tenant, [job_id])
        if isinstance(exc, DoesNotFit):  # a smaller worker joined since check_size: still a 422
            ctx.records.remove_job(tenant, job_id)
            raise _invalid(exc.field, str(exc)) from None
        raise


def submit(ctx: Context, tenant: str, req: JobRequest,
           idempotency_key: str | None) -> tuple[JobOut, bool]:
    """Submit a job; (job, created). With an Idempotency-Key, a repeat returns the first job."""
    body = req.model_dump(mode="json")
    body_hash = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    if idempotency_key is not None:
        prior = _idempotent_prior(ctx, tenant, idempotency_key, body_hash)
        if prior is not None:
            return prior, False
    job_id = new_id()
    if idempotency_key is not None:
        prior_claim = ctx.records.idempotent_claim(tenant, idempotency_key, job_id, body_hash,
                                                   ctx.settings.idempotency_ttl)
        if prior_claim is not None:  # another request with the key won the race
            return _idempotent_result(ctx, tenant, prior_claim, body_hash), False
    try:
        farm_scene, summary = resolve_scene(ctx, tenant, req)
        try:
            spec = JobSpec.model_validate({**body, "scene": farm_scene})
        except ValidationError as exc:
            errors = _errors([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()])
            raise InvalidRequest("; ".join(f"{e['path']}: {e['message']}" for e in errors),
                                 errors=errors) from None
        try:
            spec = spec.with_scene_frames(summary.get("cameras", {}))
        except ValueError as exc:
            raise _invalid("frames", str(exc)) from None
        submit_spec(ctx, tenant, spec, req.scene, job_id)
    except Exception:
        if idempotency_key is not None:
            ctx.records.idempotent_release(tenant, idempotency_key)
        raise
    return job_out(ctx, job_id, ctx.state.job(job_id)), True


def _idempotent_prior(ctx, tenant, key, body_hash) -> JobOut | None:
    raw = ctx.r.get(ctx.records._idem_key(tenant, key))
    if raw is None:
        return None
    return _idempotent_result(ctx, tenant, json.loads(raw), body_hash)


def _idempotent_result(ctx: Context, tenant: str, prior: dict, body_hash: str) -> JobOut:
    if prior.get("body") != body_hash:
        raise IdempotencyKeyReused("this Idempotency-Key was used with a different job spec; "
                                   "use a new key for a new job")
    deadline = time.monotonic() + IDEMPOTENT_WAIT_S
    while True:  # the first request may still be submitting
        job = ctx.state.job(prior["job"])
        if job is not None and ctx.records.job_scene(prior["job"]) is not None:
            return job_out(ctx, prior["job"], job)
        if time.monotonic() > deadline:
            raise Conflict("a request with this Idempotency-Key is still being submitted; "
                           "retry in a moment")
        time.sleep(0.05)


def _reserve(ctx: Context, tenant: str, job_id: str) -> None:
    limit = ctx.settings.tenant_max_inflight
    rank = ctx.records.reserve_inflight(tenant, job_id, limit)
    if rank > 0:
        return
    prune_inflight(ctx, tenant)
    rank = ctx.records.reserve_inflight(tenant, job_id, limit)
    if rank > 0:
        return
    raise TooManyJobs(f"{-rank} jobs of tenant {tenant!r} are in flight; the limit is {limit}. "
                      "Wait for one to end, or cancel one.",
                      headers={"Retry-After": str(retry_after(ctx, tenant))}, limit=limit)


def prune_inflight(ctx: Context, tenant: str) -> None:
    members = ctx.records.inflight(tenant)
    p = ctx.r.pipeline(transaction=False)
    for job_id, _ in members:
        p.hget(FarmState.job_key(job_id), "state")
    states = p.execute()
    now = time.time()
    done = [job_id for (job_id, since), st in zip(members, states)
            if st in TERMINAL or (st is None and now - since > RESERVATION_GRACE_S)]
    ctx.records.release_inflight(tenant, done)


def retry_after(ctx: Context, tenant: str) -> int:
    """Seconds until the soonest job in flight should end, by its ETA (1 to 300)."""
    etas = []
    for job_id, _ in ctx.records.inflight(tenant)[:50]:
        job = ctx.state.job(job_id)
        if job and job.get("state") not in TERMINAL:
            eta = job_out(ctx, job_id, job).eta_seconds
            if eta is not None:
                etas.append(eta)
    return int(min(300, max(1, math.ceil(min(etas)) if etas else 10)))


# -- reading ---------------------------------------------------------------------------------
JOB_FIELDS = ("state", "reason", "tenant", "spec", "created_at", "started_at", "finished_at",
              "storage_url")


def owned_job(ctx: Context, tenant: str, job_id: str) -> dict[str, Any]:
    """The farm's job record (without its plan, which is cached), if the job exists and is the
    tenant's; else 404, the same answer as for an id that never existed."""
    values = ctx.r.hmget(FarmState.job_key(job_id), JOB_FIELDS) if SCENE_ID.match(job_id) else []
    job = dict(zip(JOB_FIELDS, values))
    if not values or job["state"] is None or job["tenant"] != tenant:
        raise NotFound(f"no job {job_id}")
    return job


def _f(value: str | None) -> float | None:
    return float(value) if value not in (None, "") else None


async def owned_job_json(ctx: Context, tenant: str, job_id: str) -> tuple[str, str]:
    """`job_json` for the tenant's job, on the event loop: the job's record and its new events
    in one round trip; a rebuild (after the job changed) runs in a thread."""
    from starlette.concurrency import run_in_threadpool

    if not SCENE_ID.match(job_id):
        raise NotFound(f"no job {job_id}")
    key = FarmState.job_key(job_id)
    wt = ctx.window_times_entry(job_id)
    p = ctx.aio.pipeline(transaction=False)
    p.hmget(key, JOB_FIELDS)
    p.xread({f"{key}:events": wt.cursor}, count=5000)
    values, got = await p.execute()
    job = dict(zip(JOB_FIELDS, values))
    if job["state"] is None or job["tenant"] != tenant:
        raise NotFound(f"no job {job_id}")
    ctx.count_window_events(wt, [e for _stream, es in got or [] for e in es])
    if got:  # a long backlog: read the rest
        wt = await ctx.awindow_times(job_id)
    version = f"{wt.cursor}.{job['state']}"
    cached = ctx.job_json.get(job_id)
    if cached is not None and (cached[0] == version or _fresh_enough(cached, job["state"])):
        return cached[1], cached[0]
    return await run_in_threadpool(job_json, ctx, job_id, job)


# A running job changes with every window stored (dozens a second on a busy farm); rebuilding
# its answer each time cost more CPU than the requests themselves and queued them behind it.
# Progress may be this old; a change of the job's state is always answered at once, and the
# event stream (`/events`) carries every window as it lands.
JOB_JSON_MAX_AGE_S = 0.25


def _fresh_enough(cached: tuple[str, str, float], state: str) -> bool:
    version, _data, built_at = cached
    return version.rpartition(".")[2] == state and time.monotonic() - built_at < JOB_JSON_MAX_AGE_S


def job_json(ctx: Context, job_id: str, job: dict[str, Any]) -> tuple[str, str]:
    """The job's JSON and a version tag for it (an ETag).

    Everything in it changes only with an event of the job's stream (a window stored, a frame
    assembled, a state change), so it is rebuilt only when the stream moved on since the last
    answer; a dashboard or CLI polling a running job mostly costs three Redis reads.
    """
    wt = ctx.window_times(job_id)
    version = f"{wt.cursor}.{job['state']}"
    cached = ctx.job_json.get(job_id)
    if cached is not None and cached[0] == version:
        return cached[1], version
    data = job_out(ctx, job_id, job).model_dump_json()
    ctx.job_json.put(job_id, (version, data, time.monotonic()))
    return data, version


def job_out(ctx: Context, job_id: str, job: dict[str, Any]) -> JobOut:
    plan = ctx.plan(job_id)
    counts, assembled = ctx.frame_counts(job_id, plan.frames)
    per_frame = len(plan.windows)
    # Plain dicts, validated in one pass with the rest (a long shot has many frames).
    frames = [{"frame": f, "windows_done": c, "windows_total": per_frame,
               "assembled": f in assembled} for f, c in zip(plan.frames, counts)]
    done = sum(counts)
    total = per_frame * len(plan.frames)
    state = job["state"]
    wt = ctx.window_times(job_id)
    mean_ms = wt.total_ms / wt.count if wt.count else None
    eta = None
    started = _f(job.get("started_at"))
    if state in ("queued", "running") and mean_ms is not None:
        left = total - done
        # Windows left at the pace measured so far (window times plus the farm's overhead per
        # task); before that is known, at the mean window time on the live workers.
        if started is not None and done > 0 and time.time() > started:
            eta = left * (time.time() - started) / done
        else:
            eta = left * mean_ms / 1000.0 / max(1, min(ctx.live_worker_count(), len(plan.tasks)))
        eta = round(eta, 3)
    spec = json.loads(job["spec"])
    scene = ctx.scene_name(job_id) or spec["scene"]
    spec["scene"] = scene
    base = f"/v1/jobs/{job_id}"
    return JobOut(
        id=job_id, state=state, reason=job.get("reason", ""), scene=scene, spec=spec,
        created_at=float(job["created_at"]), started_at=started,
        finished_at=_f(job.get("finished_at")), window_size=plan.window_size,
        windows_per_frame=per_frame, tasks=len(plan.tasks),
        progress=Progress(windows_done=done, windows_total=total,
                          fraction=done / total if total else 1.0,
                          frames_assembled=len(assembled), frames_total=len(plan.frames),
                          frames=frames),
        window_ms_mean=mean_ms, eta_seconds=eta,
        links={"self": base, "events": f"{base}/events", "windows": f"{base}/windows.json",
               "archive": f"{base}/archive.zip", "frame_png": f"{base}/frames/{{n}}.png",
               "dashboard": f"/jobs/{job_id}"})


def list_jobs(ctx: Context, tenant: str, state: str | None, limit: int, offset: int) -> JobList:
    ids = ctx.records.job_ids(tenant)
    p = ctx.r.pipeline(transaction=False)
    for job_id in ids:
        key = FarmState.job_key(job_id)
        p.hmget(key, "state", "reason", "created_at", "frames", "tenant", "windows_stored",
                "windows_per_frame")
        p.scard(f"{key}:assembled")
        p.hget(f"hiviz:api:job:{job_id}", "scene")
    values = p.execute()
    rows = []
    for i, job_id in enumerate(ids):
        (st, reason, created, frames, owner, stored, per_frame), assembled, scene = values[3 * i:3 * i + 3]
        if st is None or owner != tenant or (state is not None and st != state):
            continue
        n = int(frames or 0)
        total = n * int(per_frame or 0)
        # Windows stored of all windows, as a job's own progress says (jobs older than the
        # counter: frames assembled of all frames).
        fraction = (1.0 if st == "finished"  # whatever a counter lost in a Redis crash
                    else int(stored or 0) / total if total and stored is not None
                    else int(assembled) / n if n else 1.0)
        rows.append(JobSummary(id=job_id, state=st, reason=reason or "", scene=scene or "",
                               created_at=float(created), frames=n, fraction=min(1.0, fraction)))
    page = rows[offset:offset + limit]
    uploaded = [j for j in page if SCENE_ID.match(j.scene)]
    # Their file names, for people (the id stays the scene's name in the API).
    for j, name in zip(uploaded, ctx.records.scene_filenames([j.scene for j in uploaded])):
        j.scene_file = name or ""
    return JobList(jobs=page, total=len(rows))


# -- control ---------------------------------------------------------------------------------
def control(ctx: Context, tenant: str, job_id: str, verb: str) -> ControlOut:
    job = owned_job(ctx, tenant, job_id)
    state = job["state"]
    farm = ctx.farm
    changed, enqueued = False, 0
    if verb == "cancel":
        if state == "cancelled":
            pass
        elif state in TERMINAL:
            raise Conflict(f"job {job_id} is {state}; only unfinished jobs can be cancelled")
        else:
            changed = farm.cancel(job_id)
    elif verb == "pause":
        if state == "paused":
            pass
        elif state not in ("queued", "running"):
            raise Conflict(f"job {job_id} is {state}; only queued or running jobs can be paused")
        else:
            changed = farm.pause(job_id)
    elif verb == "resume":
        if state in ("queued", "running"):
            pass
        elif state != "paused":
            raise Conflict(f"job {job_id} is {state}; only paused jobs can be resumed")
        else:
            enqueued = farm.resume(job_id)
            changed = True
    elif verb == "retry":
        if state != "failed":
            raise Conflict(f"job {job_id} is {state}; only failed jobs can be retried "
                           "(their failed windows run again)")
        _reserve(ctx, tenant, job_id)
        enqueued = farm.retry_failed(job_id)
        changed = ctx.state.job_state(job_id) != "failed"
    new_state = ctx.state.job_state(job_id) or state
    if new_state in TERMINAL:
        ctx.records.release_inflight(tenant, [job_id])
    return ControlOut(id=job_id, state=new_state, changed=bool(changed), tasks_enqueued=enqueued)


def delete_job(ctx: Context, tenant: str, job_id: str) -> None:
    owned_job(ctx, tenant, job_id)
    ctx.farm.delete(job_id)
    ctx.records.remove_job(tenant, job_id)
