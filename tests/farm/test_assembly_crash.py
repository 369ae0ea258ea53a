"""A work horse that dies at any step of a frame's assembly or of the job's finish still leaves
a job the farm finishes.

The SIGKILL tests (test_farm_reliability.py) kill a real worker wherever its horse happens to
be, so they reach each step only by chance: once in a while (a CI run here) the kill fell
between an assembly's task being marked done and its frame being noted assembled, and the job
waited for that frame for ever. Here the farm's own functions run in this process against a
real Redis and real storage, and the horse "dies" right after a chosen step: a BaseException
that nothing in the task code catches, as nothing runs after a SIGKILL. The worker it ran on
has no heartbeat, so the reaper and the reconciler must bring the job to the end.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from rq import Queue

from tests.farm.helpers import assert_same_frames, reference
from worker import tasks
from worker.dispatch import ALL_QUEUES
from worker.reaper import reap, reconcile, requeue_lost
from worker.settings import get_settings
from worker.spec import JobSpec
from worker.state import FarmState
from worker.storage import JobStore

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
