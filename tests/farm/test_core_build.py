"""A job's windows come from one build of the compiled core: builds differ in their last bits
(tiling at 64 samples does), and a frame stitched from two builds would show it. The first
render task pins the job to its worker's build; a worker of another build hands the job's
render tasks to a live worker of the pinned build, and with none alive the job fails saying so.
"""

from __future__ import annotations

from tests.farm.helpers import wait_job
from worker.spec import JobSpec

SMALL = JobSpec(scene="office:1", frames=(0, 1), width=64, height=64, window=32, chunk=2)
OTHER_BUILD = "0123456789abcdef"


def test_a_job_is_pinned_to_the_core_build_of_its_workers(harness):
    from renderer.render import core_build

    harness.start_worker()
    harness.wait_workers_alive()
    farm = harness.farm()
    job_id = farm.submit(SMALL)
    assert wait_job(farm.state, job_id, 120, harness) == "finished"
    assert farm.state.job(job_id)["core"] == core_build()
    beats = farm.state.live_workers()
    assert {info["core"] for info in beats.values()} == {core_build()}


def test_a_job_of_a_build_no_live_worker_runs_fails_saying_so(harness):
    farm = harness.farm()
    job_id = farm.submit(SMALL)
    farm.state.pin_core(job_id, OTHER_BUILD)  # its first windows came from another build
    harness.start_worker()
    assert wait_job(farm.state, job_id, 120, harness) == "failed"
    reason = farm.state.job(job_id).get("reason", "")
    assert f"core build {OTHER_BUILD}" in reason and "resubmit" in reason, reason


def test_a_worker_of_another_build_leaves_the_render_tasks_to_one_of_the_pinned_build(harness):
    from worker.tasks import _core_mismatch

    farm = harness.farm()
    job_id = farm.submit(SMALL)
    farm.state.pin_core(job_id, OTHER_BUILD)
    assert "no live worker runs" in _core_mismatch(farm, job_id, "r0000-0000", "me")
    farm.state.heartbeat("old-build", {"core": OTHER_BUILD}, ttl=30)
    assert _core_mismatch(farm, job_id, "r0000-0000", "me") == "another worker has it"
    assert _core_mismatch(farm, job_id, "a000000", "me") == ""  # assembly renders nothing
    farm.cancel(job_id)
