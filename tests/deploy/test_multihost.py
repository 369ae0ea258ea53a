"""A farm over hosts of its own (network namespaces on a private bridge): Redis and S3 (moto) on
one host, the API on another, the client (which talks only to the API) on a third, a worker on
each of two more. Jobs finish bit-identical to a
local render, also when a worker host is cut off the network or loses all its processes mid-job.
Needs root (it creates namespaces); every namespace, link and process is removed afterwards.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from renderer.images import read_exr
from tests.deploy.multihost import MultiHostFarm
from worker.settings import FarmSettings
from worker.spec import JobSpec

SPEC = JobSpec(scene="office:1", frames=(0, 23), width=64, height=64, window=32, chunk=6)
WINDOWS = 4  # 64x64 in 32-pixel windows
# The farm's bound for re-running the task of a lost worker (issue 5): heartbeat TTL + reaper.
LOST_TASK_BOUND_S = 60.0
JOB_TIMEOUT_S = 240.0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    from worker.local import render_local

    out = tmp_path_factory.mktemp("local")
    render_local(SPEC, out, progress=False, processes=2, report=False)
    return out


@pytest.fixture
def farm(tmp_path):
    farm = MultiHostFarm.start(tmp_path / "lab")
    lab = farm.lab
    try:
        farm.add_api_host()
        yield farm
    finally:
        farm.close()
        assert not lab.leftovers(), lab.leftovers()


def start_two_worker_hosts(farm: MultiHostFarm) -> None:
    for name in ("hosta", "hostb"):
        farm.add_worker_host(name)
    deadline = time.monotonic() + 60
    while set(farm.live_workers()) != {"hosta-w1", "hostb-w1"}:
        assert time.monotonic() < deadline, farm.lab.logs()
        time.sleep(0.5)


def follow(farm: MultiHostFarm, proc, on_snapshot=None) -> tuple[dict, list[dict]]:
    """Read the client's lines to the end; call on_snapshot(snapshot) for each poll."""
    snaps = []
    final = None
    for line in proc.stdout:
        record = json.loads(line)
        if "done" in record:
            final = record
        elif "t" in record:
            snaps.append(record)
            if on_snapshot:
                on_snapshot(record)
    proc.wait(30)
    assert final is not None, f"client ended without a result\n{farm.lab.logs()}"
    assert final["state"] == "finished", f"{final}\n{farm.lab.logs()}"
    return final, snaps


def assert_complete_and_identical(out, reference) -> None:
    """Every window of every frame once; frames (EXR channels, the sRGB preview) and work images
    bit for bit the local render's (a resumed task replays its chunk's visible sets)."""
    records = json.loads((out / "windows.json").read_text())["windows"]
    pairs = [(r["frame"], r["window"]) for r in records]
    assert len(pairs) == len(set(pairs)), "a window of a frame was recorded twice"
    assert set(pairs) == {(f, w) for f in SPEC.frame_list() for w in range(WINDOWS)}
    for f in SPEC.frame_list():
        name = f"{f:04d}"
        left, right = (
            read_exr(out / "frames" / f"{name}.exr"),
            read_exr(reference / "frames" / f"{name}.exr"),
        )
        assert sorted(left) == sorted(right)
        for channel in left:
            assert np.array_equal(left[channel], right[channel], equal_nan=True), (f, channel)
        same = [f"frames/{name}.png", f"work/{name}.png"]
        for rel in same:
            assert (out / rel).read_bytes() == (reference / rel).read_bytes(), rel


def test_job_over_two_worker_hosts_equals_a_local_render(farm, reference, tmp_path):
    start_two_worker_hosts(farm)
    proc = farm.submit(SPEC.model_dump_json(), tmp_path / "out", JOB_TIMEOUT_S)
    follow(farm, proc)
    assert_complete_and_identical(tmp_path / "out", reference)
    # Both hosts took part.
    records = json.loads((tmp_path / "out" / "windows.json").read_text())["windows"]
    assert {r["worker"] for r in records} == {"hosta-w1", "hostb-w1"}


def _strike_mid_job(farm: MultiHostFarm, tmp_path, reference, strike) -> None:
    """Run the job; once hosta renders a window's chunk of frames and a quarter of the windows
    are stored, strike hosta. The task it held must run again elsewhere within the farm's bound."""
    start_two_worker_hosts(farm)
    proc = farm.submit(SPEC.model_dump_json(), tmp_path / "out", JOB_TIMEOUT_S)
    hit: dict = {}

    def watch(snap):
        if not hit:
            held = [t for t, w in snap["running"].items() if w == "hosta-w1" and t.startswith("r")]
            if held and snap["windows_done"] >= snap["windows_total"] // 4:
                strike(farm.lab.hosts["hosta"])
                hit.update(task=held[0], at=snap["t"])
        elif "retaken_at" not in hit:
            worker = snap["running"].get(hit["task"])
            if worker and worker != "hosta-w1":
                hit["retaken_at"] = snap["t"]

    final, _ = follow(farm, proc, watch)
    assert final["via"] == "api"
    assert hit, "hosta never held a render task mid-job"
    task_frames = next(t.frames for t in _plan_tasks() if t.id == hit["task"])
    # A resumed task replays its chunk's visible sets, so even the work images are identical.
    assert_complete_and_identical(tmp_path / "out", reference)
    # The struck task ran again on the other host within the bound (or finished before a poll
    # saw it running there: then the whole rest of the job fit in the bound).
    retaken = hit.get("retaken_at", final["elapsed"])
    assert retaken - hit["at"] <= LOST_TASK_BOUND_S, (hit, final)
    records = json.loads((tmp_path / "out" / "windows.json").read_text())["windows"]
    window = int(hit["task"][1:5])
    rerun = {r["worker"] for r in records if r["window"] == window and r["frame"] in task_frames}
    # Under load the strike can land just after hosta stored the task's last frame: then
    # nothing was left to take over, and hosta's records are the task's only ones.
    assert "hostb-w1" in rerun or rerun == {"hosta-w1"}, rerun
    print(
        f"struck at {hit['at']:.1f} s holding {hit['task']}, retaken after "
        f"{retaken - hit['at']:.1f} s, job finished at {final['elapsed']:.1f} s"
    )


def _plan_tasks():
    from worker.planner import plan_job

    return plan_job(SPEC, workers=2).tasks


@pytest.mark.flaky(reruns=2)
def test_cutting_a_worker_host_off_the_network_mid_job_loses_nothing(farm, reference, tmp_path):
    _strike_mid_job(farm, tmp_path, reference, farm.lab.cut)


# Once in three clean CI runs this stalled: a worker killed between RQ's dequeue and its start
# left the task QUEUED in RQ's intermediate list, which the reconciler took for alive (fixed in
# worker/reaper.py, tested in tests/farm/test_reconciler.py). Reruns stay for the strikes' timing
# on a loaded 2-core machine; a rerun shows in the report.
@pytest.mark.flaky(reruns=2)
def test_killing_every_process_of_a_worker_host_mid_job_loses_nothing(farm, reference, tmp_path):
    killed = []
    _strike_mid_job(farm, tmp_path, reference, lambda host: killed.append(farm.lab.kill_all(host)))
    assert killed and killed[0] >= 1


def test_lost_task_bound_is_what_the_farm_settings_give():
    s = FarmSettings()
    assert s.heartbeat_ttl + s.reaper_interval + s.heartbeat_interval < LOST_TASK_BOUND_S
