"""The reconciler against RQ's own bookkeeping in a real Redis, with no workers running: work
that RQ holds in a state no live worker will ever finish is put back on the queue."""

from __future__ import annotations

import time

from rq import Queue

from worker.reaper import requeue_lost
from worker.spec import JobSpec

SPEC = JobSpec(scene="office:1", frames=(0, 3), width=64, height=64, window=32, chunk=4)


def _backdate(state, job_id: str, seconds: float) -> None:
    for task_id, task in state.tasks(job_id).items():
        if task.get("state") == "queued":
            state.r.hset(state.task_key(job_id, task_id), "queued_at", time.time() - seconds)


def test_a_task_dequeued_by_a_worker_that_died_before_starting_it_is_requeued(harness):
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    queue_name = state.job(job_id)["queue"]
    queue = Queue(queue_name, connection=farm.rq)
    # What a worker does first: RQ moves the job to its intermediate list (still QUEUED); the
    # worker is killed before it marks the job started or claims the task.
    job, _ = Queue.dequeue_any([queue], None, connection=farm.rq)
    task_id = job.args[1]
    assert state.task(job_id, task_id)["state"] == "queued"
    waiting = set(queue.get_job_ids())
    _backdate(state, job_id, 60)

    assert requeue_lost(farm, job_id) == 1  # that one task; those still on the queue stay
    fresh = state.task(job_id, task_id)["token"]
    assert fresh != job.id and state.task(job_id, task_id)["state"] == "queued"
    assert queue.get_job_ids()[0] == fresh or fresh in queue.get_job_ids()
    assert waiting <= set(queue.get_job_ids())
    assert farm.rq.lpos(queue.intermediate_queue_key, job.id) is None
    # A second pass finds nothing more to do.
    _backdate(state, job_id, 60)
    assert requeue_lost(farm, job_id) == 0


def test_retry_takes_the_rq_retries_a_failed_job_left_scheduled(harness):
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    tasks = sorted(t for t in state.tasks(job_id) if t.startswith("r"))
    failed, scheduled = tasks[0], tasks[1]
    old = state.task(job_id, scheduled)["token"]
    assert state.claim(job_id, failed, state.task(job_id, failed)["token"], "w-a") == "ok"
    # The job fails on one task while another waits for an RQ retry under its old token.
    assert state.record_failure(job_id, failed, state.task(job_id, failed)["token"], "w-a",
                                "ValueError: broken", permanent=True, max_attempts=3) == "failed"
    assert state.job_state(job_id) == "failed" and state.task(job_id, scheduled)["state"] == "queued"

    assert farm.retry_failed(job_id) >= 2
    assert state.job_state(job_id) == "running"
    for tid in (failed, scheduled):
        task = state.task(job_id, tid)
        assert task["state"] == "queued" and task["token"] not in ("", old)
    assert state.claim(job_id, scheduled, old, "w-b") == "stale"  # the late RQ retry
    assert farm.retry_failed(job_id) == 0  # not failed any more


def test_a_job_being_submitted_is_never_rebuilt_by_a_reconciler(harness):
    """A reconciler that runs while a job is being submitted (its manifest written, its Redis
    state not yet) must leave it alone: rebuilding it would replace its tasks' tokens and queue
    them with the reconciler's own settings."""
    from worker.reaper import reconcile

    farm = harness.farm()
    state = farm.state
    seen = []
    create_job = state.create_job

    def create_job_after_a_reconcile(*args, **kwargs):
        seen.append(reconcile(farm))  # what a worker's maintenance could do at this moment
        return create_job(*args, **kwargs)

    state.create_job = create_job_after_a_reconcile
    job_id = farm.submit(SPEC)
    state.create_job = create_job
    assert seen == [{"rebuilt": 0, "requeued": 0}]
    tasks = state.tasks(job_id)
    assert tasks and all(t["state"] == "queued" for t in tasks.values() if t.get("kind") == "render")
    assert reconcile(farm)["rebuilt"] == 0


def test_windows_redis_forgot_are_noted_again_and_counted(harness):
    """Windows in storage whose notes Redis lost (its last second, in a crash) were noted again
    for their frames but not counted: a job that then finished showed 95 % in the job list (its
    windows-stored counter, found by the reliability helper)."""
    import numpy as np

    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    plan = state.plan(job_id)
    key = plan.windows[0].key
    farm.store(job_id).write_part(0, key, {"z": np.zeros((2, 2), np.float32)}, {"worker": "lost"})
    assert int(state.job(job_id)["windows_stored"]) == 0
    requeue_lost(farm, job_id)
    assert key in state.frames_stored(job_id, 0)
    assert int(state.job(job_id)["windows_stored"]) == 1
    requeue_lost(farm, job_id)  # noted once, counted once
    assert int(state.job(job_id)["windows_stored"]) == 1
