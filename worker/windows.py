"""Rendering one window over consecutive frames: the body of a render task, local or on the farm.

The previous frame's visible set is carried from frame to frame (temporal coherence, seed 2.3),
so a task's frames are rendered in order. The window is rendered with the job's apron and cropped
to its interior, so the stitched frame equals a whole-frame render.
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from worker.planner import Plan, Window
from worker.scenes import LoadedScene
from worker.spec import JobSpec

ARRAY_NAMES = ("rgba", "z", "prim_id", "instance_id")


@dataclass
class WindowPart:
    """One window of one frame, cropped to the window: what a task stores and assembly pastes."""

    frame: int
    window: int
    rect: tuple[int, int, int, int]
    rgba: np.ndarray
    z: np.ndarray
    prim_id: np.ndarray
    instance_id: np.ndarray
    work: dict[str, np.ndarray]
    stats: dict[str, Any]
    start: float  # epoch seconds
    end: float
    render_ms: float
    worker: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {name: getattr(self, name) for name in ARRAY_NAMES}
        out.update({f"work.{name}": values for name, values in self.work.items()})
        return out

    def meta(self) -> dict[str, Any]:
        return {"frame": self.frame, "window": self.window, "rect": list(self.rect),
                "stats": _json_safe(self.stats), "start": self.start, "end": self.end,
                "render_ms": self.render_ms, "worker": self.worker, **self.extra}

    @staticmethod
    def from_stored(arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> WindowPart:
        work = {k[len("work."):]: v for k, v in arrays.items() if k.startswith("work.")}
        return WindowPart(meta["frame"], meta["window"], tuple(meta["rect"]),
                          *(arrays[name] for name in ARRAY_NAMES), work=work,
                          stats=meta["stats"], start=meta["start"], end=meta["end"],
                          render_ms=meta["render_ms"], worker=meta.get("worker", ""))


def camera_path_of(spec: JobSpec, scene) -> Any:
    """The job's camera path, chosen as `hiviz render` chooses it (renderer.camera_path)."""
    from renderer.camera_path import choose_camera, parse_camera_path

    return choose_camera(None if spec.camera is None else parse_camera_path(spec.camera), scene)[0]


class JobCameras:
    """A job's camera path and its frames' cameras, each worked out once per process: every
    window of a frame looks through the same camera (0.5 ms of numpy per camera; it was paid
    per window and frame, and the path parsed again per task)."""

    _cache: ClassVar[OrderedDict[tuple, JobCameras]] = OrderedDict()

    def __init__(self, spec: JobSpec, scene):
        self.path = camera_path_of(spec, scene)
        self.size = (spec.width, spec.height)
        self._frames: dict[int, Any] = {}

    @classmethod
    def of(cls, spec: JobSpec, scene) -> JobCameras:
        """The job's cameras (a few jobs' kept: a worker serves one job after another)."""
        # The scene by its reference, as the scene cache keys it (an upload's is its content).
        key = (spec.scene, json.dumps(spec.camera, sort_keys=True), spec.width, spec.height)
        cams = cls._cache.get(key)
        if cams is None:
            cams = cls._cache[key] = cls(spec, scene)
            while len(cls._cache) > 4:
                cls._cache.popitem(last=False)
        cls._cache.move_to_end(key)
        return cams

    def at(self, frame: int):
        cam = self._frames.get(frame)
        if cam is None:
            from renderer.camera_path import camera_of

            cam = self._frames[frame] = camera_of(self.path, frame, *self.size)
        return cam


def render_options(spec: JobSpec):
    from renderer.render import RenderOptions

    return RenderOptions(algorithm=spec.algorithm, samples=spec.samples, temporal=spec.temporal,
                         filter="cosine" if spec.filter == "cosine-hump" else "box")


def render_window_frames(loaded: LoadedScene, spec: JobSpec, plan: Plan, window: Window,
                         frames: Iterable[int], *, worker: str = "",
                         skip: Callable[[int], bool] = lambda f: False,
                         should_stop: Callable[[int], bool] = lambda f: False) -> Iterator[WindowPart]:
    """Yield the window's part for each frame in order; `skip` frames already stored, stop
    before a frame when `should_stop` says so (cancel, pause, shutdown)."""
    from renderer.render import render_window

    cameras = JobCameras.of(spec, loaded.scene)
    opts = render_options(spec)
    rect = window.render_rect(plan.width, plan.height, plan.apron)
    ox, oy = window.x - rect[0], window.y - rect[1]
    rows, cols = slice(oy, oy + window.h), slice(ox, ox + window.w)
    frames = list(frames)
    previous = None
    broken = False
    for i, frame in enumerate(frames):
        if should_stop(frame):
            return
        if skip(frame):
            broken = True
            continue
        if broken and spec.temporal and i > 0:
            # A resumed task: replay the chain of visible sets from the chunk's first frame
            # (renders discarded), so work images and counters equal an uninterrupted run's.
            # The image itself would be the same without it (seed 2.3 changes no pixel).
            previous = None
            for earlier in frames[:i]:
                warm = render_window(loaded.core, cameras.at(earlier),
                                     rect, opts, previous=previous)
                previous = warm.visible
        broken = False
        camera = cameras.at(frame)
        start = time.time()
        t0 = time.perf_counter()
        res = render_window(loaded.core, camera, rect, opts,
                            previous=previous if spec.temporal else None)
        render_ms = (time.perf_counter() - t0) * 1000.0
        previous = res.visible if spec.temporal else None
        work = {name: np.ascontiguousarray(v[rows, cols]) for name, v in res.work.items()}
        # The window's share of its frame's total depth complexity (the work images' sum), so a
        # window's figure is the frame's, per pixel, whatever the algorithm counts.
        stats = {**res.stats, "work_total": float(sum(v.sum(dtype=np.float64) for v in work.values()))}
        yield WindowPart(
            frame, window.index, (window.x, window.y, window.w, window.h),
            np.ascontiguousarray(res.rgba[rows, cols]), np.ascontiguousarray(res.z[rows, cols]),
            np.ascontiguousarray(res.prim_id[rows, cols]),
            np.ascontiguousarray(res.instance_id[rows, cols]),
            work, stats, start, time.time(), render_ms, worker)


def _json_safe(stats: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for name, value in stats.items():
        if isinstance(value, (bool, np.bool_)):
            out[name] = bool(value)
        elif isinstance(value, (int, np.integer)):
            out[name] = int(value)
        elif isinstance(value, (float, np.floating)):
            out[name] = float(value)
        elif isinstance(value, (str, list, dict)) or value is None:
            out[name] = value
    return out
