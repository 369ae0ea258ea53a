"""Putting work on the farm: submit a job, enqueue its tasks on RQ, and control it.

The API and `hiviz render --farm` call these; workers call `enqueue` for follow-up tasks (frame
assembly, the finish task) and the reaper and reconciler to put lost work back. The RQ payload is
`worker.tasks.run_task(job_id, task_id, token)`, by dotted name: ids only, JSON-safe.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Iterable

import redis
from rq import Queue, Retry
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job

from worker.planner import Plan, plan_job
from worker.settings import FarmSettings, get_settings
from worker.spec import JobSpec
from worker.state import FINISH_TASK, FarmState, assemble_task_id, new_token
from worker.storage import JobStore

QUEUES = {"high": "hiviz-high", "normal": "hiviz-normal", "low": "hiviz-low"}
ALL_QUEUES = [QUEUES["high"], QUEUES["normal"], QUEUES["low"]]
TASK_FUNC = "worker.tasks.run_task"
STORAGE_KEY = "hiviz:config:storage_url"


class Farm:
    """A handle on one farm: its Redis (RQ queues and farm state) and its storage."""

    def __init__(self, redis_url: str | None = None, settings: FarmSettings | None = None):
        self.settings = settings or get_settings()
        url = redis_url or self.settings.redis_url
        if not url:
            raise ValueError("no farm configured: set HIVIZ_REDIS_URL or pass --farm redis://HOST:PORT")
        self.redis_url = url
        self.rq = redis.Redis.from_url(url)
        self.state = FarmState(self.rq)
        # Clients and workers must agree on storage: unless told otherwise, use the farm's.
        if "HIVIZ_STORAGE_URL" not in os.environ:
            registered = self.rq.get(STORAGE_KEY)
            if registered:
                self.settings = self.settings.model_copy(update={"storage_url": registered.decode()})

    def register_storage(self, overwrite: bool = False) -> None:
        """Tell clients of this farm where its storage is (`hiviz up`, explicitly set workers)."""
        self.rq.set(STORAGE_KEY, self.settings.storage_url, nx=not overwrite)

    def store(self, job_id: str, storage_url: str | None = None) -> JobStore:
        return JobStore.for_job(storage_url or self.settings.storage_url, job_id,
                                self.settings.storage_options)

    def queue(self, name: str) -> Queue:
        return Queue(name, connection=self.rq)

    def task_memory_bytes(self, live: dict[str, dict]) -> int:
        """A work horse's memory limit: the smallest of the `live` workers' own (their
        heartbeats say it), else this process's setting (no worker is up yet)."""
        limits = [int(w["task_memory_mb"]) for w in live.values() if w.get("task_memory_mb")]
        return (min(limits) if limits else self.settings.task_memory_mb) * 2**20

    def planned_workers(self, live: dict[str, dict]) -> int:
        """How many workers a job's `auto` windows are cut for: the `live` ones, or the
        autoscaler's ceiling (HIVIZ_PLAN_WORKERS) when that is more."""
        return max(1, len(live), self.settings.plan_workers)

    # -- submit ----------------------------------------------------------------------------
    def submit(self, spec: JobSpec, *, job_id: str | None = None, tenant: str = "",
               workers: int | None = None) -> str:
        """Plan the job, write its manifest to storage, record it, and queue its render tasks."""
        job_id = job_id or uuid.uuid4().hex
        live = self.state.live_workers()
        if workers is None:
            workers = self.planned_workers(live)
        plan = plan_job(spec, workers=workers, memory_bytes=self.task_memory_bytes(live))
        store = self.store(job_id)
        queue = QUEUES[spec.priority]
        # The manifest first: if Redis loses the job, the reconciler rebuilds it from here.
        store.storage.write_json("plan.json", plan.to_json())
        store.storage.write_json("job.json", {"id": job_id, "spec": spec.to_json(), "state": "queued",
                                              "tenant": tenant, "created_at": time.time(),
                                              "queue": queue})
        self.state.create_job(job_id, spec.to_json(), plan, self.settings.storage_url, queue, tenant)
        # Marked active only once Redis has it: a reconciler that finds an active job Redis does
        # not know rebuilds it, and between these two steps that would be this very job (a CI
        # run saw the rebuild replace the tokens and queue the tasks with another timeout).
        self.mark_active(job_id)
        self.enqueue_many(job_id, [t.id for t in plan.tasks])
        return job_id

    def mark_active(self, job_id: str) -> None:
        from worker.storage import Storage

        Storage(self.settings.storage_url, self.settings.storage_options).write_bytes(
            f"active/{job_id}", job_id.encode())

    def mark_inactive(self, job_id: str) -> None:
        from worker.storage import Storage

        Storage(self.settings.storage_url, self.settings.storage_options).delete(f"active/{job_id}")

    # -- enqueue ---------------------------------------------------------------------------
    def enqueue(self, job_id: str, task_id: str, expect: Iterable[str] = ("pending",),
                at_front: bool = False) -> str | None:
        """Give the task a fresh token and put it on its job's queue; None if its state says no."""
        token = new_token(job_id, task_id)
        if not self.state.mark_queued(job_id, task_id, token, expect):
            return None
        self.push(job_id, task_id, token, at_front=at_front)
        return token

    def push(self, job_id: str, task_id: str, token: str, *, at_front: bool = False) -> None:
        queue_name = self.state.r.hget(self.state.job_key(job_id), "queue") or QUEUES["normal"]
        s = self.settings
        retries = max(0, s.max_attempts - 1)
        self.queue(queue_name).enqueue(
            TASK_FUNC, job_id, task_id, token, job_id=token,
            retry=Retry(max=retries, interval=s.retry_backoff) if retries else None,
            job_timeout=s.task_timeout, result_ttl=600, failure_ttl=24 * 3600,
            description=f"hiviz {job_id} {task_id}", at_front=at_front)

    def enqueue_many(self, job_id: str, task_ids: Iterable[str]) -> int:
        return sum(1 for tid in task_ids if self.enqueue(job_id, tid))

    # -- control ---------------------------------------------------------------------------
    def cancel(self, job_id: str) -> bool:
        """Outstanding tasks become no-ops (and leave the queues); running ones stop at their
        next frame. The rendered windows of frames not yet stitched are deleted: a cancelled job
        never runs again. (Frames already written stay, to download.)"""
        if not self.state.set_job_state(job_id, "cancelled", reason="cancelled by user"):
            return False
        self._drop_queued(job_id)
        self._write_state(job_id, "cancelled")
        self.mark_inactive(job_id)
        self.drop_parts(job_id)
        return True

    def job_failed(self, job_id: str) -> None:
        """A task failed for good: job.json says so and the job leaves the active set. It writes
        the farm's state, so a task failing under a job already cancelled (its parts deleted
        under an assembly) leaves the job cancelled, in job.json too."""
        self._write_state(job_id, self.state.job_state(job_id) or "failed")
        self.mark_inactive(job_id)

    def drop_parts(self, job_id: str) -> None:
        """Delete the job's unstitched windows (`parts/`). A task still rendering when its job
        was cancelled calls this again after its last window is stored."""
        self.job_store(job_id).storage.delete("parts")

    def job_store(self, job_id: str) -> JobStore:
        """The job's results store, at the storage its submitter gave it."""
        return self.store(job_id, self.state.r.hget(self.state.job_key(job_id), "storage_url"))

    def pause(self, job_id: str) -> bool:
        return self.state.set_job_state(job_id, "paused", expect=("queued", "running"))

    def resume(self, job_id: str) -> int:
        if not self.state.set_job_state(job_id, "running", expect=("paused",)):
            return 0
        return self.enqueue_pending(job_id)

    def retry_failed(self, job_id: str) -> int:
        """Run again what a failed job left undone (failed tasks, those it cancelled, and RQ
        retries still scheduled when it failed); windows already stored are kept, so a render
        task resumes at its first missing frame.

        Each task is reset (compare-and-set, dropping its token) while the job is still failed,
        so a claim racing with the retry either finds the job failed first (and the reset then
        takes the task it cancelled) or finds its token stale; only then does the job run again.
        """
        state = self.state
        lock = f"retry:{job_id}"
        if state.job_state(job_id) != "failed" or not state.try_lock(lock, "retry", 30):
            return 0
        try:
            reset = 0
            for tid, t in state.tasks(job_id).items():
                # Assemblies wait for their frame again; promote_ready moves complete ones on.
                again = "pending" if t.get("kind") == "render" else "waiting"
                reset += state.reset_for_retry(job_id, tid, again)
            if not reset or not state.set_job_state(job_id, "running", expect=("failed",), reason=""):
                return 0
            state.r.delete(state._k(job_id, "worker-fails"))
            self.mark_active(job_id)
            self._write_state(job_id, "running")
            self.promote_ready(job_id)
            return self.enqueue_pending(job_id)
        finally:
            state.release_lock(lock)

    def promote_ready(self, job_id: str) -> None:
        """Waiting assemblies whose frame is complete (and the finish task, when all frames are
        assembled) become pending."""
        state = self.state
        plan = state.plan(job_id)
        assembled = state.assembled(job_id)
        for f in plan.frames:
            if f not in assembled and len(state.frames_stored(job_id, f)) == len(plan.windows):
                state._assembly_ready(job_id, assemble_task_id(f))
        if len(assembled) == len(plan.frames):
            state._assembly_ready(job_id, FINISH_TASK)

    def enqueue_pending(self, job_id: str) -> int:
        tasks = self.state.tasks(job_id)
        ready = [tid for tid, t in tasks.items() if t.get("state") == "pending"]
        # Assemblies first: they free storage and show results sooner. Render tasks then in the
        # plan's order, chunk by chunk, so frames complete one chunk after another (sorted by
        # id, window by window, no frame completed until the last window's turn).
        ready.sort(key=lambda tid: tid.startswith("r"))  # stable: the plan's order stays
        return self.enqueue_many(job_id, ready)

    def delete(self, job_id: str) -> None:
        self.cancel(job_id)
        self.state.delete_job(job_id)
        self.store(job_id).storage.delete("")
        self.mark_inactive(job_id)

    def _drop_queued(self, job_id: str) -> None:
        tokens = [t.get("token") for t in self.state.tasks(job_id).values()
                  if t.get("state") == "queued" and t.get("token")]
        for token in tokens:
            try:
                Job.fetch(token, connection=self.rq).cancel()
            except (NoSuchJobError, InvalidJobOperation):
                continue  # already gone or running: the token fence makes it a no-op

    def _write_state(self, job_id: str, state: str) -> None:
        store = self.job_store(job_id)
        try:
            data = store.storage.read_json("job.json")
        except FileNotFoundError:
            return
        data["state"] = state
        data["reason"] = (self.state.job(job_id) or {}).get("reason", "")
        store.storage.write_json("job.json", data)

    # -- follow-ups ------------------------------------------------------------------------
    def finish_due(self, job_id: str) -> None:
        self.enqueue(job_id, FINISH_TASK, at_front=True)

    def plan(self, job_id: str) -> Plan:
        return self.state.plan(job_id)
