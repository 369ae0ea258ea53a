"""Keeping the farm honest: heartbeats, the reaper and the reconciler.

RQ notices a dead worker's job only at its maintenance, about every 10 minutes, and has had bugs
marking finished jobs abandoned. So every worker runs a thread (in its main process, not the work
horse) that:
- refreshes the worker's heartbeat key every `heartbeat_interval` (it expires after
  `heartbeat_ttl`);
- as the *reaper* (one worker at a time, under a Redis lock): puts back on the queue every
  running task whose worker's heartbeat is gone, under a fresh token: a SIGKILLed worker's task
  runs again within heartbeat_ttl + reaper_interval (16 s by default, the bound is 60 s);
- moves due retries (RQ's backoff) from the scheduled registries to their queues;
- as the *reconciler*: re-creates jobs that Redis lost from their manifests in storage (plan,
  parts, timing files), and re-enqueues tasks the farm state says are queued but RQ no longer has.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time

import redis
from rq import Queue
from rq.exceptions import NoSuchJobError
from rq.job import Job, JobStatus
from rq.scheduler import RQScheduler

from worker.dispatch import ALL_QUEUES, Farm
from worker.planner import Plan
from worker.spec import JobSpec
from worker.state import TERMINAL, new_token
from worker.storage import JobStore, Storage

log = logging.getLogger("hiviz.reaper")

# A task queued this recently may simply not have reached RQ yet; leave it alone.
QUEUED_GRACE_S = 10.0
LIVE_RQ_STATES = {JobStatus.QUEUED, JobStatus.STARTED, JobStatus.SCHEDULED, JobStatus.DEFERRED}


def reap(farm: Farm) -> int:
    """Re-enqueue running tasks whose worker is gone. Returns how many."""
    state = farm.state
    live = state.live_workers()
    ttl = farm.settings.heartbeat_ttl
    count = 0
    for job_id in state.active_jobs():
        for task_id in state.running(job_id):
            task = state.task(job_id, task_id)
            if task.get("state") != "running":
                state.r.srem(state._k(job_id, "running"), task_id)
                continue
            owner = task.get("worker", "")
            if owner not in live:
                why = f"worker {owner} lost (no heartbeat for {ttl:g} s)"
            elif _still_running(live[owner], job_id, task_id, task, ttl):
                continue
            else:  # alive, but its horse died without a word (Redis was away, say)
                why = f"worker {owner} no longer runs it"
            fresh = new_token(job_id, task_id)
            outcome = state.record_failure(
                job_id, task_id, task["token"], owner, why,
                max_attempts=farm.settings.max_attempts, lost=True, requeue_token=fresh)
            if outcome == "requeued":
                farm.push(job_id, task_id, fresh, at_front=True)
                count += 1
                log.warning("reaped %s/%s: %s", job_id, task_id, why)
    return count


def _still_running(beat: dict, job_id: str, task_id: str, task: dict, ttl: float) -> bool:
    """Does the worker's heartbeat say it runs this task? A claim just made may not show yet.

    The heartbeat names the RQ job the worker's horse runs. A task of the same job the worker
    claimed since that horse started (a frame's inline assembly, tasks._assemble_here) runs in
    that horse: it is alive as long as the heartbeat names the job. One claimed before (by an
    earlier horse that died) is not.
    """
    started = float(task.get("started_at") or 0)
    same_horse = beat.get("task") == task_id or started >= float(beat.get("since") or "inf")
    if beat.get("job") == job_id and same_horse:
        return True
    return time.time() - started < ttl


def move_due_retries(farm: Farm, scheduler: RQScheduler) -> None:
    scheduler.acquire_locks()
    if scheduler.acquired_locks:
        try:
            scheduler.enqueue_scheduled_jobs()
        finally:
            scheduler.release_locks()


def reconcile(farm: Farm) -> dict[str, int]:
    """Bring Redis in line with storage and RQ. Returns counts of what was fixed."""
    fixed = {"rebuilt": 0, "requeued": 0}
    root = Storage(farm.settings.storage_url, farm.settings.storage_options)
    for job_id in root.listdir("active"):
        if job_id.startswith("."):
            continue
        known = farm.state.job_state(job_id)  # None: Redis lost the job
        if known in TERMINAL:  # whoever ended it died (or the reaper failed it) before saying so
            farm._write_state(job_id, known)
            farm.mark_inactive(job_id)
        if known is not None:
            continue
        if rebuild_job(farm, job_id):
            fixed["rebuilt"] += 1
    for job_id in farm.state.active_jobs():
        fixed["requeued"] += requeue_lost(farm, job_id)
    return fixed


def rebuild_job(farm: Farm, job_id: str) -> bool:
    """Re-create a job's farm state from its manifest and results in storage."""
    store = JobStore.for_job(farm.settings.storage_url, job_id, farm.settings.storage_options)
    try:
        manifest = store.storage.read_json("job.json")
        plan = Plan.from_json(store.storage.read_json("plan.json"))
    except FileNotFoundError:
        return False
    if manifest.get("state") in TERMINAL:
        farm.mark_inactive(job_id)
        return False
    spec = JobSpec.load(manifest["spec"])
    all_keys = {w.key for w in plan.windows}
    assembled = {f for f in plan.frames if store.frame_assembled(f)}
    stored = {f: (all_keys if f in assembled else store.parts_done(f)) for f in plan.frames}
    done = [t.id for t in plan.tasks
            if all(plan.windows[t.window].key in stored[f] for f in t.frames)]
    farm.state.create_job(job_id, spec.to_json(), plan, farm.settings.storage_url,
                          manifest.get("queue", "hiviz-normal"), manifest.get("tenant", ""),
                          tasks_done=done, frames_stored=stored, frames_assembled=assembled,
                          state="running")
    farm.state.r.hset(farm.state.job_key(job_id), "created_at", manifest.get("created_at", time.time()))
    n = farm.enqueue_pending(job_id)
    log.warning("rebuilt job %s from storage: %d frames assembled, %d tasks re-enqueued",
                job_id, len(assembled), n)
    return True


def requeue_lost(farm: Farm, job_id: str) -> int:
    """Tasks the farm thinks are queued but RQ lost or gave up on; due work never enqueued."""
    state = farm.state
    if state.job_state(job_id) not in ("queued", "running"):
        return 0
    _sync_stored_windows(farm, job_id)
    farm.promote_ready(job_id)  # a frame whose last window's note was lost mid-way
    tasks = state.tasks(job_id)
    live = set(state.live_workers())
    count = 0
    now = time.time()
    for task_id, task in tasks.items():
        st = task.get("state")
        if st == "pending":
            count += bool(farm.enqueue(job_id, task_id))
            continue
        if st == "waiting":
            continue
        if st != "queued" or now - float(task.get("queued_at") or 0) < QUEUED_GRACE_S:
            continue
        token = task.get("token", "")
        alive, failure = _rq_job_alive(farm, token, live)
        if alive:
            continue
        fresh = new_token(job_id, task_id)
        if failure:
            # RQ ran it and gave up before our task code could record why (it failed inside
            # rq itself): count it, so the farm's bound on attempts applies.
            outcome = state.record_failure(job_id, task_id, token, "rq", failure, lost=False,
                                           max_attempts=farm.settings.max_attempts,
                                           requeue_token=fresh)
            if outcome == "failed":
                farm._write_state(job_id, "failed")
                farm.mark_inactive(job_id)
            if outcome != "requeued":
                continue
        elif not state.release(job_id, task_id, token, "queued", new_token=fresh):
            continue
        farm.push(job_id, task_id, fresh)
        count += 1
        log.warning("re-enqueued %s/%s: RQ lost or failed job %s", job_id, task_id, token)
    return count


def _sync_stored_windows(farm: Farm, job_id: str) -> None:
    """Windows in storage that Redis forgot (the last second before a restart, with AOF
    everysec): note them again, so their frames can be assembled."""
    state = farm.state
    plan = state.plan(job_id)
    store = farm.store(job_id, (state.job(job_id) or {}).get("storage_url"))
    assembled = state.assembled(job_id)
    for f in plan.frames:
        if f in assembled:
            continue
        noted = state.frames_stored(job_id, f)
        if len(noted) == len(plan.windows):
            continue
        missing = store.parts_done(f) - noted
        if missing:
            state.note_windows(job_id, f, missing)  # and counted, for the job list's progress


def _rq_job_alive(farm: Farm, token: str, live_workers: set[str]) -> tuple[bool, str]:
    """Whether RQ still has the job on its way; if it failed, why (else "")."""
    if not token:
        return False, ""
    try:
        job = Job.fetch(token, connection=farm.rq)
    except NoSuchJobError:
        return False, ""
    status = job.get_status(refresh=False)
    if status == JobStatus.FAILED:
        result = job.latest_result()
        text = (result.exc_string or "").strip().splitlines() if result else []
        return False, text[-1] if text else "failed in rq"
    if status not in LIVE_RQ_STATES:
        return False, ""
    if status == JobStatus.QUEUED and not _waiting_in_queue(farm, job):
        return False, ""  # a worker moved it off the queue and died before starting it
    if status == JobStatus.STARTED and job.worker_name and job.worker_name not in live_workers:
        return False, ""  # its worker died between dequeue and claim
    return True, ""


def _waiting_in_queue(farm: Farm, job: Job) -> bool:
    """Is a QUEUED job really on its queue? RQ's dequeue moves the id to an intermediate list
    and marks it started a moment later; a worker killed in between leaves it there, still
    QUEUED, until RQ's own maintenance (about every 10 minutes). Such a job is lost (as is one
    that Redis dropped from the list); a copy caught in that moment by a live worker only finds
    its token stale once the task is re-enqueued."""
    queue = Queue(job.origin, connection=farm.rq)
    if farm.rq.lpos(queue.key, job.id) is not None:
        return True
    farm.rq.lrem(queue.intermediate_queue_key, 0, job.id)
    return False


class Maintenance(threading.Thread):
    """The heartbeat / reaper / reconciler thread of one worker process."""

    def __init__(self, worker_name: str, redis_url: str, current_task=lambda: None,
                 queues: list[str] | None = None):
        super().__init__(name="hiviz-maintenance", daemon=True)
        self.worker_name = worker_name
        # Own connections: nothing this thread holds is touched by a forked work horse.
        self.farm = Farm(redis_url)
        self.current_task = current_task
        self.stopping = threading.Event()
        self.scheduler = RQScheduler([Queue(q, connection=self.farm.rq) for q in ALL_QUEUES],
                                     connection=self.farm.rq, logging_level="WARNING")
        from renderer.render import core_build

        # task_memory_mb: submitters size jobs by the workers' own limit (Farm.task_memory_bytes).
        # queues: a task is left to another worker only if that one serves the task's queue.
        self.info = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time(),
                     "core": core_build(), "task_memory_mb": self.farm.settings.task_memory_mb,
                     "queues": list(queues or ALL_QUEUES)}

    def beat(self) -> None:
        current = self.current_task() or {}
        self.farm.state.heartbeat(self.worker_name, {**self.info, **current},
                                  self.farm.settings.heartbeat_ttl)

    def run(self) -> None:
        s = self.farm.settings
        next_reap = next_reconcile = 0.0
        while not self.stopping.is_set():
            try:
                self.beat()
                now = time.monotonic()
                if now >= next_reap:
                    next_reap = now + s.reaper_interval
                    if self.farm.state.try_lock("reaper", self.worker_name, s.reaper_interval * 0.9):
                        reap(self.farm)
                    move_due_retries(self.farm, self.scheduler)
                if now >= next_reconcile:
                    next_reconcile = now + s.reconcile_interval
                    if self.farm.state.try_lock("reconciler", self.worker_name, s.reconcile_interval * 0.9):
                        try:
                            reconcile(self.farm)
                        except Exception:
                            # Another worker's turn next, not this one's again: a pass that
                            # fails here (its storage, say) must not hold the farm's reconciler.
                            self.farm.state.release_lock("reconciler")
                            raise
            except redis.exceptions.ConnectionError as exc:
                log.warning("maintenance: Redis unreachable (%s); retrying", exc)
            except Exception:
                log.exception("maintenance pass failed")
            self.stopping.wait(s.heartbeat_interval)

    def stop(self) -> None:
        self.stopping.set()
        self.join(timeout=5)
        try:
            self.farm.state.worker_gone(self.worker_name)
        except redis.exceptions.RedisError:
            pass
