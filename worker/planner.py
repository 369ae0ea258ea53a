"""Cutting a job into work: a grid of windows per frame and chunks of consecutive frames.

A task is one window over one chunk, so temporal coherence (the previous frame's visible set) is
carried from frame to frame inside the task. Windows are never under 32x32 except that the last
column and row may be partial; filtered modes render an apron around each window and keep only
its interior, so stitched frames equal whole-frame renders.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from worker.spec import MIN_WINDOW, JobSpec

TASKS_PER_WORKER = 4


@dataclass(frozen=True)
class Window:
    index: int
    x: int
    y: int
    w: int
    h: int

    @property
    def key(self) -> str:
        return f"w{self.index:04d}"

    def render_rect(self, width: int, height: int, apron: int) -> tuple[int, int, int, int]:
        """The rectangle to render: the window grown by `apron`, clipped to the frame."""
        x0, y0 = max(0, self.x - apron), max(0, self.y - apron)
        x1, y1 = min(width, self.x + self.w + apron), min(height, self.y + self.h + apron)
        return (x0, y0, x1 - x0, y1 - y0)


@dataclass(frozen=True)
class TaskPlan:
    id: str
    window: int
    frames: tuple[int, ...]


@dataclass(frozen=True)
class Plan:
    width: int
    height: int
    apron: int
    window_size: int
    windows: tuple[Window, ...]
    frames: tuple[int, ...]
    tasks: tuple[TaskPlan, ...]

    def to_json(self) -> dict:
        return {
            "width": self.width, "height": self.height, "apron": self.apron,
            "window_size": self.window_size,
            "windows": [asdict(w) for w in self.windows],
            "frames": list(self.frames),
            "tasks": [{"id": t.id, "window": t.window, "frames": list(t.frames)} for t in self.tasks],
        }

    @staticmethod
    def from_json(data: dict) -> Plan:
        return Plan(
            width=data["width"], height=data["height"], apron=data["apron"],
            window_size=data["window_size"],
            windows=tuple(Window(**w) for w in data["windows"]),
            frames=tuple(data["frames"]),
            tasks=tuple(TaskPlan(t["id"], t["window"], tuple(t["frames"])) for t in data["tasks"]),
        )

    def task(self, task_id: str) -> TaskPlan:
        for t in self.tasks:
            if t.id == task_id:
                return t
        raise KeyError(task_id)


def window_grid(width: int, height: int, size: int) -> tuple[Window, ...]:
    """Row-major grid of `size` windows; the last column and row are partial when needed."""
    from renderer.render import window_grid as rects

    if size < MIN_WINDOW:
        raise ValueError(f"window size {size} is under {MIN_WINDOW}")
    return tuple(Window(i, *rect) for i, rect in enumerate(rects(width, height, size)))


def frame_chunks(frames: list[int], chunk: int) -> list[tuple[int, ...]]:
    return [tuple(frames[i:i + chunk]) for i in range(0, len(frames), chunk)]


def auto_window_size(width: int, height: int, chunks: int, workers: int) -> int:
    """The largest window that still gives every worker several tasks (at least 32).

    Bigger windows amortize per-window work best (seed Figure 10). Sizes are the longer side cut
    into k near-equal parts (rounded up to 16 pixels), so edge windows are not slivers.
    """
    wanted = TASKS_PER_WORKER * max(1, workers)
    longest = max(width, height)
    for k in range(1, longest // MIN_WINDOW + 2):
        size = max(MIN_WINDOW, -(-math.ceil(longest / k) // 16) * 16)
        windows = math.ceil(width / size) * math.ceil(height / size)
        if windows * chunks >= wanted or size == MIN_WINDOW:
            return size
    return MIN_WINDOW


def plan_job(spec: JobSpec, workers: int = 1) -> Plan:
    frames = spec.frame_list()
    chunks = frame_chunks(frames, spec.chunk)
    size = spec.window if isinstance(spec.window, int) else auto_window_size(
        spec.width, spec.height, len(chunks), workers)
    windows = window_grid(spec.width, spec.height, size)
    tasks = tuple(
        TaskPlan(f"r{w.index:04d}-{c:04d}", w.index, chunk)
        for c, chunk in enumerate(chunks) for w in windows)
    return Plan(spec.width, spec.height, spec.apron, size, windows, tuple(frames), tasks)
