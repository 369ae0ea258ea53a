"""A work horse that dies between two steps the farm state must take together still leaves a
job that ends as it should: at any step of a frame's assembly or of the job's finish (the job
finishes), right after a task failed for good (the job fails), or right after filing a failure
for a retry (the attempt is counted once).

The SIGKILL tests (test_farm_reliability.py) kill a real worker wherever its horse happens to
be, so they reach each step only by chance: once in a while (a CI run here) the kill fell
between an assembly's task being marked done and its frame being noted assembled, and the job
waited for that frame for ever. Here the farm's own functions run in this process against a
real Redis and real storage, and the horse "dies" right after a chosen step: a BaseException
that nothing in the task code catches, as nothing runs after a SIGKILL. The worker it ran on
has no heartbeat, so the reaper and the reconciler must bring the job to the end. The last test
is the other side: a horse that is alive and busy is not taken for dead.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from rq import Queue

from tests.farm.helpers import assert_same_frames, reference
from worker import tasks
from worker.dispatch import ALL_QUEUES
from worker.reaper import reap, reconcile, requeue_lost
from worker.settings import get_settings
from worker.spec import JobSpec
from worker.state import FarmState, assemble_task_id
from worker.storage import JobStore
from worker.workerproc import record_horse_death

SPEC = JobSpec(scene="office:1", frames=(0, 3), width=64, height=64, window=32, chunk=4)


class HorseDied(BaseException):
    """What a SIGKILL does to the work horse: nothing after this point runs."""


def drain(farm) -> None:
    """Run the queued RQ jobs one by one, as a worker would, until the queues are empty."""
    queues = [Queue(q, connection=farm.rq) for q in ALL_QUEUES]
    while (found := Queue.dequeue_any(queues, None, connection=farm.rq)) is not None:
        job, _ = found
        tasks.run_task(*job.args)


# Each step of _assemble and _finish, and how to die right after it: (object, attribute, applies
# to the call with these arguments).
STEPS = {
    "frame stitched": (tasks, "write_frame", None),
    "frame noted assembled": (FarmState, "frame_assembled", None),
    "assembly task marked done": (FarmState, "complete", lambda args: args[2].startswith("a")),
    "parts dropped": (JobStore, "drop_parts", None),
    "job results written": (tasks, "finish_job", None),
    "job marked finished": (FarmState, "set_job_state", lambda args: args[2] == "finished"),
    "finish task marked done": (FarmState, "complete", lambda args: args[2] == "finish"),
}


@pytest.mark.parametrize("step", list(STEPS))
def test_a_horse_dying_after_any_step_of_assembly_or_finish_leaves_a_job_that_finishes(
        harness, monkeypatch, tmp_path, step):
    for key, value in harness.env.items():
        monkeypatch.setenv(key, value)
    get_settings.cache_clear()
    monkeypatch.setattr(tasks, "limit_memory", lambda cap_mb: None)  # a horse's cap, not pytest's
    owner, name, applies = STEPS[step]
    original = getattr(owner, name)
    died = []

    def then_die(*args, **kwargs):
        result = original(*args, **kwargs)
        if not died and (applies is None or applies(args)):
            died.append(step)
            raise HorseDied(step)
        return result

    monkeypatch.setattr(owner, name, then_die)
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    root = Path(harness.storage_url[len("file://"):])
    assert (root / "active" / job_id).exists()

    monkeypatch.setenv("RQ_WORKER_ID", "w-dead")
    with pytest.raises(HorseDied):
        drain(farm)
    assert died == [step]

    # Another worker takes over; "w-dead" never beats again. What the maintenance thread does
    # (reaper, reconciler), then the queue, until the job ends.
    monkeypatch.setenv("RQ_WORKER_ID", "w-live")
    for _ in range(5):
        if state.job_state(job_id) != "running":
            break
        reap(farm)
        requeue_lost(farm, job_id)
        drain(farm)
    assert state.job_state(job_id) == "finished", state.tasks(job_id)
    if step.startswith(("frame", "assembly", "parts")):  # the dead horse's tasks ran again
        lost = [f for t in state.tasks(job_id) for f in state.failures(job_id, t) if f["lost"]]
        assert lost and all(f["worker"] == "w-dead" for f in lost)
    assert_same_frames(root / "jobs" / job_id, reference(SPEC, tmp_path), SPEC.frame_list())
    reconcile(farm)  # and nothing is left marked active in storage
    assert not (root / "active" / job_id).exists()


def test_a_task_failed_for_good_fails_its_job_even_if_its_horse_dies_at_once(harness, monkeypatch):
    """The task's failure and its job's are one transaction: a horse killed right after the
    first used to leave the job running with a failed task, and nothing ever ended it."""
    for key, value in harness.env.items():
        monkeypatch.setenv(key, value)
    get_settings.cache_clear()
    monkeypatch.setattr(tasks, "limit_memory", lambda cap_mb: None)
    real_render = tasks._render

    def render_or_exceed(farm, context, job_id, task_id, token, worker):
        if task_id == "r0001-0000":
            raise tasks.ResourceLimitExceeded("memory limit of 1 MiB exceeded")
        return real_render(farm, context, job_id, task_id, token, worker)

    monkeypatch.setattr(tasks, "_render", render_or_exceed)
    original = FarmState._task_cas

    def cas_then_die(self, *args):
        result = original(self, *args)
        if result == "failed":  # the task filed as failed for good
            raise HorseDied("after the task's failure")
        return result

    monkeypatch.setattr(FarmState, "_task_cas", cas_then_die)
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    monkeypatch.setenv("RQ_WORKER_ID", "w-dead")
    with pytest.raises(HorseDied):
        drain(farm)
    state = farm.state
    assert state.job_state(job_id) == "failed"
    assert "r0001-0000 failed: memory limit of 1 MiB exceeded" in state.job(job_id)["reason"]
    assert job_id not in state.active_jobs()
    # The storage record too, once the reconciler has been by.
    root = Path(harness.storage_url[len("file://"):])
    reconcile(farm)
    assert (root / "jobs" / job_id / "job.json").read_text().count('"failed"') >= 1
    assert not (root / "active" / job_id).exists()


def test_an_attempt_the_horse_filed_before_it_was_killed_counts_once(harness):
    """The task code files a transient failure for a retry; the horse is killed before it
    exits, and the worker then notices the death of the same attempt."""
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    task_id = "r0000-0000"

    def attempt(worker: str) -> str:
        token = state.task(job_id, task_id)["token"]
        assert state.claim(job_id, task_id, token, worker) == "ok"
        return token

    token = attempt("w1")
    assert state.record_failure(job_id, task_id, token, "w1", "OSError: blip", max_attempts=3) == "retry"
    died = "work horse died (signal SIGKILL; out of memory?)"
    assert record_horse_death(state, job_id, task_id, token, "w1", died, permanent=False,
                              max_attempts=3) == "recorded"
    assert len(state.failures(job_id, task_id)) == 1 and state.worker_failures(job_id) == {"w1": 1}
    # RQ's retry hits one more transient error: the third attempt is still allowed.
    token = attempt("w2")
    # (Another reason: the same one on two workers would fail the task as broken.)
    assert state.record_failure(job_id, task_id, token, "w2", "OSError: timed out",
                                max_attempts=3) == "retry"
    assert state.job_state(job_id) != "failed"
    # A horse that dies mid-attempt, with nothing filed, is counted.
    token = attempt("w3")
    assert record_horse_death(state, job_id, task_id, token, "w3", died, permanent=False,
                              max_attempts=3) == "failed"
    assert state.job_state(job_id) == "failed"


def test_an_inline_assembly_outlasting_the_heartbeat_ttl_is_left_to_its_horse(harness):
    """A frame's assembly runs in the horse of the render task that completed the frame, while
    the worker's heartbeat names that render task. An assembly longer than heartbeat_ttl (a big
    frame) was reaped while healthy: a second copy ran elsewhere and the attempt counted as lost.
    Once the worker has moved on to another task, an assembly left running is reaped."""
    farm = harness.farm()
    job_id = farm.submit(SPEC)
    state = farm.state
    ttl = farm.settings.heartbeat_ttl
    render, assembly = "r0000-0000", assemble_task_id(0)
    assert state.claim(job_id, render, state.task(job_id, render)["token"], "w1") == "ok"
    token = "assembly-token"
    # (As if the frame's last window had been stored: the assembly is due.)
    assert state.mark_queued(job_id, assembly, token, expect=("waiting",))
    assert state.claim(job_id, assembly, token, "w1") == "ok"
    now = time.time()
    # The horse started 3 ttl ago and claimed the assembly 2 ttl ago; it is still at it.
    state.r.hset(state.task_key(job_id, assembly), "started_at", now - 2 * ttl)
    state.heartbeat("w1", {"job": job_id, "task": render, "since": now - 3 * ttl}, ttl)
    assert reap(farm) == 0
    assert state.task(job_id, assembly)["token"] == token and state.task(job_id, assembly)["state"] == "running"
    # The horse died; the worker now runs another task of the job: the assembly is lost.
    state.heartbeat("w1", {"job": job_id, "task": "r0001-0000", "since": now}, ttl)
    assert reap(farm) == 1
    assert state.task(job_id, assembly)["state"] == "queued" and state.task(job_id, assembly)["token"] != token
