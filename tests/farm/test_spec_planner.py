"""Job specs are refused before anything is queued; the planner tiles frames exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from worker.planner import (
    DoesNotFit,
    assembly_bytes,
    auto_window_size,
    frame_chunks,
    plan_job,
    window_bytes,
    window_grid,
    window_pixels,
)
from worker.spec import JobSpec

ORBIT = {"version": 1, "fps": 24, "frames": [0, 11],
         "keys": [{"time": 0.0, "position": [0, 1, 5], "look_at": [0, 0, 0]},
                  {"time": 1.0, "position": [5, 1, 0], "look_at": [0, 0, 0]}]}


def errors_of(**fields) -> str:
    with pytest.raises(ValidationError) as info:
        JobSpec(**{"scene": "office:1", "frames": (0, 3), **fields})
    return str(info.value)


def test_invalid_specs_are_refused_with_reasons():
    assert "32x32" in errors_of(window=16) and "Figure 10" in errors_of(window=16)
    assert "reversed" in errors_of(frames=(5, 2))
    assert "greater than or equal to 1" in errors_of(width=0)
    assert "algorithm" in errors_of(algorithm="raytrace")
    assert "samples" in errors_of(samples=3)
    assert "priority" in errors_of(priority="urgent")
    assert "camera" in errors_of(camera={"version": 1, "keys": []})


def test_a_scene_cameras_frames_are_taken_from_the_scene():
    # No camera: the scene's first; its frames come from the scene (DESIGN.md), filled in by
    # whoever holds the scene (the API), and are asked for until then.
    spec = JobSpec(scene="office:1")
    with pytest.raises(ValueError, match="with_scene_frames"):
        spec.frame_range()
    cameras = {"walkthrough": {"frames": [0, 47]}, "corridor": {"frames": [0, 0]}}
    assert spec.with_scene_frames(cameras).frame_range() == (0, 47)
    named = JobSpec(scene="office:1", camera={"version": 1, "scene_camera": "corridor"})
    assert named.with_scene_frames(cameras).frame_range() == (0, 0)
    assert named.with_scene_frames(cameras).camera == named.camera
    with pytest.raises(ValueError, match="has no animation"):
        named.with_scene_frames({"corridor": {"frames": None}})
    given = JobSpec(scene="office:1", frames=(3, 4))
    assert given.with_scene_frames(cameras) is given


def test_frames_come_from_the_camera_path_when_not_given():
    spec = JobSpec(scene="office:1", camera=ORBIT)
    assert spec.frame_list() == list(range(12))
    assert JobSpec.model_validate(spec.to_json()) == spec  # JSON-safe round trip


def test_grid_has_partial_edge_windows_and_tiles_the_frame():
    windows = window_grid(100, 70, 32)
    assert [(w.w, w.h) for w in windows[:4]] == [(32, 32), (32, 32), (32, 32), (4, 32)]
    assert windows[-1].h == 6
    cover = np.zeros((70, 100), dtype=int)
    for w in windows:
        cover[w.y:w.y + w.h, w.x:w.x + w.w] += 1
    assert (cover == 1).all()


def test_apron_grows_render_rect_inside_the_frame():
    windows = window_grid(64, 64, 32)
    assert windows[0].render_rect(64, 64, 1) == (0, 0, 33, 33)
    assert windows[3].render_rect(64, 64, 1) == (31, 31, 33, 33)
    spec = JobSpec(scene="office:1", frames=(0, 0), algorithm="tiling", samples=64, filter="cosine-hump",
                   width=64, height=64, window=32)
    assert plan_job(spec).apron == 1


def test_the_cosine_hump_filter_is_refused_where_it_filters_nothing():
    """hzb at 4 samples with the cosine hump was accepted, recorded as filtered, and rendered every
    window with an apron for nothing (found by the docs helper)."""
    for algorithm, samples in (("hzb", 4), ("zbuffer", 64), ("tiling", 1)):
        with pytest.raises(ValueError, match="tiling's at 64 samples"):
            JobSpec(scene="office:1", frames=(0, 0), algorithm=algorithm, samples=samples, filter="cosine")
    # A job the farm stored before the rule still loads, or an upgrade would fail it in every worker.
    stored = {"scene": "office:1", "frames": [0, 0], "algorithm": "hzb", "samples": 4, "filter": "cosine-hump"}
    assert JobSpec.load(stored).filter == "cosine-hump"
    assert JobSpec.load(json.dumps(stored)).samples == 4


def test_auto_window_keeps_every_worker_busy_and_never_goes_under_32():
    assert auto_window_size(512, 512, chunks=8, workers=2) == 512  # 8 chunks already give 8 tasks
    assert auto_window_size(512, 512, chunks=6, workers=2) == 256
    assert auto_window_size(512, 512, chunks=1, workers=2) == 176  # 3x3 windows: 176, 176, 160
    assert auto_window_size(512, 512, chunks=1, workers=8) == 96  # 6x6 windows
    assert auto_window_size(64, 64, chunks=1, workers=100) == 32
    plan = plan_job(JobSpec(scene="office:1", frames=(0, 47), chunk=8), workers=2)
    assert len(plan.tasks) >= 8 and min(w.w for w in plan.windows) >= 32


def test_tasks_cover_every_window_of_every_frame_once():
    plan = plan_job(JobSpec(scene="office:1", frames=(3, 12), width=96, height=64, window=32, chunk=4))
    assert frame_chunks(list(range(3, 13)), 4) == [(3, 4, 5, 6), (7, 8, 9, 10), (11, 12)]
    pairs = [(t.window, f) for t in plan.tasks for f in t.frames]
    assert sorted(pairs) == sorted((w.index, f) for w in plan.windows for f in range(3, 13))
    assert len({t.id for t in plan.tasks}) == len(plan.tasks)




def test_a_plan_keeps_its_windows_and_frames_within_a_work_horses_memory():
    """Without a limit (a local render) any size plans; with one, auto windows shrink until the
    largest (apron included) fits, and a frame or window that cannot fit is refused."""
    limit = 1024 * 2**20
    spec = JobSpec(scene="office:1", frames=(0, 47), width=2048, height=2048, algorithm="hzb", samples=64)
    assert plan_job(spec, workers=1).window_size == 2048  # 6 chunks x 1 window: enough tasks
    fitted = plan_job(spec, workers=1, memory_bytes=limit)
    pixels = window_pixels(2048, 2048, fitted.window_size, spec.apron)
    assert window_bytes("hzb", 64, pixels) <= limit < window_bytes("hzb", 64, 4 * pixels)
    with pytest.raises(DoesNotFit) as info:
        plan_job(spec.model_copy(update={"window": 2048}), memory_bytes=limit)
    assert info.value.field == "window"
    huge = JobSpec(scene="office:1", frames=(0, 0), width=8192, height=8192, window=256)
    assert assembly_bytes(8192 * 8192) > limit
    with pytest.raises(DoesNotFit) as info:
        plan_job(huge, memory_bytes=limit)
    assert info.value.field == "width" and "to assemble" in str(info.value)
