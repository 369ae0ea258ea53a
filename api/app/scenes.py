"""Scenes: uploaded bundles, kept by their tenant and SHA-256, ingested once by an RQ task.

Storage layout (beside the farm's jobs/): `uploads/<sha>.<ext>` (the bundle as received),
`scenes/<sha>.hvpack` (the scene pack a job renders) and `scenes/<sha>.json` (its summary). A
tenant's scene is a record naming a blob. A blob is the tenant's own (`tenant_blob`): a tenant
uploading the same bytes again gets its scene back, stored and ingested once; another tenant
uploading them gets a blob, an ingest and a pack of its own, so that no answer (a scene ready at
once, a quick reply) tells it what another tenant sent. (The key of a zip whose name picks one of
its several scene files is of its content and that name, uploads.precheck: the same bytes under
two names are two blobs.)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import secrets

from rq import Queue, Retry
from rq.exceptions import NoSuchJobError
from rq.job import Job, JobStatus

from api.app.context import Context
from api.app.errors import Conflict, NotFound
from api.app.schemas import SceneOut, SceneSummary
from api.app.uploads import Upload
from worker.dispatch import QUEUES

INGEST_TASK = "api.tasks.ingest_scene"
INGEST_QUEUE = QUEUES["high"]


def pack_ref(sha: str) -> str:
    """A job spec's `scene` for an uploaded scene: relative to the farm's storage."""
    return f"scenes/{sha}.hvpack"


def tenant_blob(tenant: str, key: str) -> str:
    """The blob a tenant's upload of `key` (its content's SHA-256, uploads.precheck) is kept as."""
    return hashlib.sha256(f"{tenant}\n{key}".encode()).hexdigest()


def upload_ref(sha: str, suffix: str) -> str:
    return f"uploads/{sha}{suffix}"


def scene_out(ctx: Context, scene: dict[str, str]) -> SceneOut:
    blob = ctx.records.blob(scene["sha"])
    state = blob.get("state", "failed")
    if state == "ingesting":
        state = _notice_lost_ingest(ctx, scene["sha"], blob)
        blob = ctx.records.blob(scene["sha"])
    summary = json.loads(blob["summary"]) if blob.get("summary") else None
    return SceneOut(
        id=scene["id"], filename=scene["filename"], state=state,
        code=blob.get("code") or None, reason=blob.get("reason") or None,
        sha256=blob.get("content_sha") or scene["sha"],  # (blobs before tenant_blob: the content's)
        bytes=int(blob.get("bytes") or 0), created_at=float(scene["created_at"]),
        summary=SceneSummary.model_validate(summary) if summary else None)


def _notice_lost_ingest(ctx: Context, sha: str, blob: dict[str, str]) -> str:
    """An ingest task whose worker died is queued again, twice at most; the third loss, or RQ
    giving up on it, fails the scene with why."""
    rq_id = blob.get("rq_id")
    if not rq_id:
        return "ingesting"
    try:
        job = Job.fetch(rq_id, connection=ctx.rq)
        status = job.get_status(refresh=False)
    except NoSuchJobError:
        status, job = None, None
    if status == JobStatus.STARTED and job.worker_name and job.worker_name not in ctx.state.live_workers():
        # Its worker died mid-ingest (no heartbeat for heartbeat_ttl): RQ would notice in its
        # own maintenance, minutes later. The ingest is idempotent: queue it again, at most
        # twice, by whichever request sees it first.
        attempts = int(blob.get("attempts") or 1)
        if ctx.rq.set(f"hiviz:ingest-requeued:{rq_id}", 1, nx=True, ex=3600):
            job.delete()
            if attempts >= MAX_INGEST_ATTEMPTS:
                ctx.records.set_blob(sha, state="failed", code="ingest_failed",
                                     reason=f"the ingest's worker was lost {attempts} times (no heartbeat)")
                return "failed"
            ctx.records.set_blob(sha, attempts=attempts + 1)
            enqueue_ingest(ctx, sha, blob.get("ext", ""), blob.get("filename") or None)
        return "ingesting"
    if status in (JobStatus.FAILED, JobStatus.STOPPED, JobStatus.CANCELED) or status is None:
        # The task marks the blob itself when it runs to the end; re-read to avoid a race.
        if ctx.records.blob(sha).get("state") != "ingesting":
            return ctx.records.blob(sha)["state"]
        last = ""
        if job is not None and job.latest_result() is not None:
            last = (job.latest_result().exc_string or "").strip().splitlines()[-1:] or [""]
            last = last[0]
        ctx.records.set_blob(sha, state="failed", code="ingest_failed",
                             reason=f"the ingest task was lost ({status or 'gone'}) {last}".strip())
        return "failed"
    return "ingesting"


def add_upload(ctx: Context, tenant: str, upload: Upload) -> tuple[dict[str, str], bool]:
    """Store the bundle once for the tenant and queue its ingest; returns the tenant's scene and
    whether it is new to the tenant."""
    content = upload.sha256
    # The tenant's scene of these bytes from before blobs were per tenant keeps its blob (the
    # tenant's own record: it says nothing of other tenants).
    if not ctx.records.scene_for_sha(tenant, content):
        upload = dataclasses.replace(upload, sha256=tenant_blob(tenant, content))
    existing = ctx.records.scene_for_sha(tenant, upload.sha256)
    scene = ctx.records.scene(tenant, existing) if existing else None
    if ctx.records.claim_blob(upload.sha256, upload.suffix, upload.size, content_sha=content):
        try:
            ctx.storage().put_file(upload.path, upload_ref(upload.sha256, upload.suffix), once=True)
            enqueue_ingest(ctx, upload.sha256, upload.suffix, upload.filename)
        except Exception:
            ctx.records.drop_blob(upload.sha256)  # let the next upload try again
            raise
    elif ctx.records.retry_failed_blob(upload.sha256, RETRIED_ON_UPLOAD, upload.filename or ""):
        # The same bytes again after an ingest that failed for a reason not theirs (a crash, a
        # storage error), or under another name (the one a refusal told the user to give: an
        # archive's name picks its scene file): ingest them again rather than answer the old
        # failure forever. The bytes are stored again if they are gone (the scene was deleted
        # while its ingest waited, and that ingest failed without them).
        try:
            ctx.storage().put_file(upload.path, upload_ref(upload.sha256, upload.suffix), once=True)
            enqueue_ingest(ctx, upload.sha256, upload.suffix, upload.filename)
        except Exception as exc:  # failed again, not left "ingesting" for an ingest never queued
            ctx.records.set_blob(upload.sha256, state="failed", code="ingest_failed",
                                 reason=f"storing the upload failed: {type(exc).__name__}")
            raise
        if scene and upload.filename and scene.get("filename") != upload.filename:
            ctx.records.rename_scene(scene["id"], upload.filename)
            scene = {**scene, "filename": upload.filename}
    if scene:
        return scene, False
    scene_id, created = ctx.records.add_scene(tenant, upload.sha256, upload.filename)
    return ctx.records.scene(tenant, scene_id), created


# Ingest failures that say nothing of the bytes: the parser process crashed (it re-executes the
# installed entry point, which an upgrade can briefly remove), or an error of ours or of the
# storage. Refusals of the bytes themselves (malformed, unsafe, over a limit) stand.
RETRIED_ON_UPLOAD = ("ingest_failed", "parser_crashed")
MAX_INGEST_ATTEMPTS = 3  # an ingest whose worker dies is queued again, up to this many runs


def enqueue_ingest(ctx: Context, sha: str, suffix: str, filename: str | None = None) -> None:
    rq_id = f"hiviz_ingest_{sha[:32]}_{secrets.token_hex(4)}"
    ctx.records.set_blob(sha, rq_id=rq_id, filename=filename or "")
    Queue(INGEST_QUEUE, connection=ctx.rq).enqueue(
        INGEST_TASK, job_id=rq_id, job_timeout=ctx.settings.ingest_timeout + 60,
        retry=Retry(max=1), result_ttl=3600, failure_ttl=24 * 3600,
        description=f"hiviz ingest {sha[:12]}",
        # No storage options: they hold the store's credentials, and a job's arguments are kept
        # in Redis and its AOF. The worker has its own (HIVIZ_STORAGE_OPTIONS), as for renders.
        kwargs={"sha": sha, "suffix": suffix, "storage_url": ctx.storage_url,
                "timeout": ctx.settings.ingest_timeout, "filename": filename})


def get_scene(ctx: Context, tenant: str, scene_id: str) -> dict[str, str]:
    scene = ctx.records.scene(tenant, scene_id)
    if scene is None:
        raise NotFound(f"no scene {scene_id}")
    return scene


def delete_scene(ctx: Context, tenant: str, scene_id: str) -> None:
    scene = get_scene(ctx, tenant, scene_id)
    ref = pack_ref(scene["sha"])
    for job_id, _since in ctx.records.inflight(tenant):
        job = ctx.state.job(job_id)
        if job and job.get("state") not in ("finished", "failed", "cancelled") \
                and json.loads(job.get("spec", "{}")).get("scene") == ref:
            raise Conflict(f"job {job_id} still renders this scene; cancel it first")
    left = ctx.records.remove_scene(tenant, scene)
    if left == 0:
        blob = ctx.records.blob(scene["sha"])
        storage = ctx.storage()
        storage.delete(upload_ref(scene["sha"], blob.get("ext", "")))
        storage.delete(ref)
        storage.delete(f"scenes/{scene['sha']}.json")
        ctx.records.drop_blob(scene["sha"])
