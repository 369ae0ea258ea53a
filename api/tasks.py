"""RQ tasks of the API, run by the farm's workers: `ingest_scene`, enqueued by dotted name.

Ingest parses the untrusted bundle in renderer.ingest's sandbox, builds the octrees once and
publishes the scene pack under the farm's storage; the outcome (summary, or the refusal's code
and message) goes to the blob's record, which the API reads. Keyword arguments only: the farm
worker reads the first positional arguments of its tasks as (job, task, token).
"""

from __future__ import annotations

import json
import logging
import os
import re
import tempfile
from pathlib import Path

import redis
from rq import get_current_job

log = logging.getLogger("hiviz.ingest")


def _records():
    from api.app.records import Records

    job = get_current_job()
    if job is None:  # called directly (tests, a shell): the configured farm
        from api.app.settings import ApiSettings

        return Records(redis.Redis.from_url(ApiSettings().redis, decode_responses=True))
    pool = job.connection.connection_pool
    kwargs = {**pool.connection_kwargs, "decode_responses": True}
    return Records(redis.Redis(connection_pool=redis.ConnectionPool(
        connection_class=pool.connection_class, **kwargs)))


def bundle_name(filename: str | None, suffix: str) -> str:
    """The local name of an uploaded bundle: the client's file name made safe (a zip's root file
    may be chosen by it, and messages name it), with the suffix the upload was stored under."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", Path(filename or "").name)
    stem = stem[:len(stem) - len(suffix)] if suffix and stem.lower().endswith(suffix) else Path(stem).stem
    stem = stem.strip(".")[:100]
    return f"{stem or 'bundle'}{suffix}"


def _without_workdir(text: str, workdir: str) -> str:
    """A refusal's message with the server's private folder taken out of its paths (warnings
    are cleaned by the parser, renderer.ingest.loaders)."""
    for prefix in {os.path.realpath(workdir), workdir}:
        text = text.replace(prefix + "/bundle/", "").replace(prefix + "/", "")
    return text


def ingest_scene(*, sha: str, suffix: str, storage_url: str, storage_options: dict | None = None,
                 timeout: float = 900.0, filename: str | None = None) -> str:
    from renderer.ingest import ingest_bundle
    from renderer.ingest.errors import IngestError
    from worker.storage import Storage

    records = _records()
    job = get_current_job()
    rq_id = job.id if job is not None else None
    # The worker's own options (credentials are not sent through Redis); an ingest queued by an
    # API from before that change may still carry them.
    if storage_options is None:
        from worker.settings import get_settings

        storage_options = get_settings().storage_options
    storage = Storage(storage_url, storage_options)
    # A private folder: a single-file bundle's references resolve inside its own folder only,
    # so it must not sit beside other people's uploads.
    with tempfile.TemporaryDirectory(prefix="hiviz-ingest-") as tmp:
        bundle = Path(tmp) / bundle_name(filename, suffix)
        pack = Path(tmp) / "scene.hvpack"
        try:
            storage.get_file(f"uploads/{sha}{suffix}", bundle)
            summary = ingest_bundle(bundle, pack, time_seconds=timeout)
            summary.pop("pack", None)
            storage.put_file(pack, f"scenes/{sha}.hvpack")
            storage.write_json(f"scenes/{sha}.json", summary)
        except IngestError as exc:
            log.info("ingest of %s refused: %s", sha[:12], exc.message)
            records.finish_ingest(sha, rq_id, state="failed", code=exc.code,
                                  reason=_without_workdir(exc.message, tmp))
            return f"failed: {exc.code}"
        except Exception as exc:  # a bug or a storage failure: the scene says so, no retry
            log.exception("ingest of %s failed", sha[:12])
            records.finish_ingest(sha, rq_id, state="failed", code="ingest_failed",
                                  reason=_without_workdir(f"{type(exc).__name__}: {exc}", tmp))
            return "failed"
    if not records.finish_ingest(sha, rq_id, state="ready", code="", reason="", summary=json.dumps(summary)):
        # The scene was deleted while this ran (or a later upload's ingest took over). What this
        # run published stays: it is the same content a later ingest of these bytes publishes,
        # and deleting it here could race with that ingest (a ready record without its pack).
        return "dropped"
    return "ready"
