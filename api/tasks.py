"""RQ tasks of the API, run by the farm's workers: `ingest_scene`, enqueued by dotted name.

Ingest parses the untrusted bundle in renderer.ingest's sandbox, builds the octrees once and
publishes the scene pack under the farm's storage; the outcome (summary, or the refusal's code
and message) goes to the blob's record, which the API reads. Keyword arguments only: the farm
worker reads the first positional arguments of its tasks as (job, task, token).
"""

from __future__ import annotations

import json
import logging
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


def ingest_scene(*, sha: str, suffix: str, storage_url: str, storage_options: dict | None = None,
                 timeout: float = 900.0) -> str:
    from renderer.ingest import ingest_bundle
    from renderer.ingest.errors import IngestError
    from worker.storage import Storage

    records = _records()
    storage = Storage(storage_url, storage_options)
    # A private folder: a single-file bundle's references resolve inside its own folder only,
    # so it must not sit beside other people's uploads.
    with tempfile.TemporaryDirectory(prefix="hiviz-ingest-") as tmp:
        bundle = Path(tmp) / f"bundle{suffix}"
        pack = Path(tmp) / "scene.hvpack"
        try:
            storage.get_file(f"uploads/{sha}{suffix}", bundle)
            summary = ingest_bundle(bundle, pack, time_seconds=timeout)
            summary.pop("pack", None)
            storage.put_file(pack, f"scenes/{sha}.hvpack")
            storage.write_json(f"scenes/{sha}.json", summary)
        except IngestError as exc:
            log.info("ingest of %s refused: %s", sha[:12], exc.message)
            records.set_blob(sha, state="failed", code=exc.code, reason=exc.message)
            return f"failed: {exc.code}"
        except Exception as exc:  # a bug or a storage failure: the scene says so, no retry
            log.exception("ingest of %s failed", sha[:12])
            records.set_blob(sha, state="failed", code="ingest_failed",
                             reason=f"{type(exc).__name__}: {exc}")
            return "failed"
    records.set_blob(sha, state="ready", code="", reason="", summary=json.dumps(summary))
    return "ready"
