"""Shared steps of the farm tests: reference renders, comparing frames, watching jobs."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import redis

from renderer.images import read_exr
from worker.spec import JobSpec
from worker.state import FarmState

_REFERENCES: dict[str, Path] = {}


def reference(spec: JobSpec, tmp_root: Path) -> Path:
    """A local `render_local` of the spec (cached for the session, keyed by the spec)."""
    from worker.local import render_local

    key = spec.model_dump_json()
    if key not in _REFERENCES:
        out = tmp_root / f"reference-{len(_REFERENCES)}"
        render_local(spec, out, progress=False, processes=2, report=False)
        _REFERENCES[key] = out
    return _REFERENCES[key]


def assert_same_frames(a: Path, b: Path, frames) -> None:
    for f in frames:
        left, right = read_exr(a / "frames" / f"{f:04d}.exr"), read_exr(b / "frames" / f"{f:04d}.exr")
        assert sorted(left) == sorted(right)
        for channel in left:
            assert np.array_equal(left[channel], right[channel], equal_nan=True), (f, channel)


def state_of(redis_url: str) -> FarmState:
    return FarmState(redis.Redis.from_url(redis_url))


def wait_job(state: FarmState, job_id: str, timeout: float, harness=None,
             states=("finished", "failed", "cancelled")) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        current = state.job_state(job_id)
        if current in states:
            return current
        time.sleep(0.1)
    logs = harness.logs() if harness else ""
    raise AssertionError(f"job {job_id} still {state.job_state(job_id)} after {timeout} s\n{logs}")


def windows_done(state: FarmState, job_id: str) -> int:
    return state.progress(job_id)["windows_done"]


def job_json(storage_root: Path, job_id: str) -> dict:
    return json.loads((storage_root / "jobs" / job_id / "job.json").read_text())
