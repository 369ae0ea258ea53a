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


# A work horse's peak memory past what it inherits. Windows: README's "Sizing workers"
# (bench/worker_memory.py: 150 bytes a pixel plus 25 a sample for the z-buffers, measured with
# 64- and 256-pixel windows; a 2048^2 hzb window at 64 samples took 1.4 KB a pixel by
# `/usr/bin/time -v`, under the model's 1.75); tiling keeps one coverage bit a sample, not a depth.
# Frame assembly: 140 bytes a pixel (office:1 frames of 2048^2 and 4096^2, one window each: the
# frame's arrays, the window parts, the EXR and PNG buffers). A job the model says cannot fit is
# refused at submit rather than failed by the memory limit after its windows rendered.
BYTES_PER_PIXEL_WINDOW = 150
BYTES_PER_SAMPLE_ZBUFFER = 25
BYTES_PER_PIXEL_TILING_SAMPLES = 10
BYTES_PER_PIXEL_ASSEMBLY = 140
BASE_BYTES = 4 * 2**20  # a task's scratch whatever its size (64-pixel windows: 3 MiB)


def window_bytes(algorithm: str, samples: int, pixels: int) -> int:
    """A work horse's memory to render a window of `pixels` (apron included)."""
    extra = BYTES_PER_PIXEL_TILING_SAMPLES if algorithm == "tiling" else BYTES_PER_SAMPLE_ZBUFFER * samples
    return BASE_BYTES + pixels * (BYTES_PER_PIXEL_WINDOW + extra)


def assembly_bytes(pixels: int) -> int:
    """A work horse's memory to assemble a frame of `pixels`."""
    return BASE_BYTES + pixels * BYTES_PER_PIXEL_ASSEMBLY


class DoesNotFit(ValueError):
    """A job too big for a work horse's memory; `field`: the job spec's field to change."""

    def __init__(self, message: str, field: str):
        super().__init__(message)
        self.field = field


def _check_memory(spec: JobSpec, size: int, memory_bytes: int | None) -> None:
    """Refuse (DoesNotFit) a job whose frames or windows cannot fit a work horse's `memory_bytes`."""
    if memory_bytes is None:
        return
    limit = f"a work horse's memory limit of {memory_bytes / 2**20:,.0f} MiB (HIVIZ_TASK_MEMORY_MB)"
    assembly = assembly_bytes(spec.width * spec.height)
    if assembly > memory_bytes:
        raise DoesNotFit(f"a {spec.width} x {spec.height} frame needs about "
                         f"{assembly / 2**20:,.0f} MiB to assemble, over {limit}: render fewer pixels",
                         "width")
    need = window_bytes(spec.algorithm, spec.samples,
                        window_pixels(spec.width, spec.height, size, spec.apron))
    if need > memory_bytes:
        raise DoesNotFit(f"a {size}-pixel window of {spec.algorithm} at {spec.samples} samples "
                         f"needs about {need / 2**20:,.0f} MiB, over {limit}: use smaller windows "
                         "(or window auto)", "window")


def window_pixels(width: int, height: int, size: int, apron: int) -> int:
    """Pixels of the largest window of `size` in a frame, its apron included."""
    return (min(size, width) + 2 * apron) * (min(size, height) + 2 * apron)


def _max_window_pixels(spec: JobSpec, memory_bytes: int | None) -> int | None:
    """The most pixels (apron included) a window of `spec` may have in `memory_bytes`."""
    if memory_bytes is None:
        return None
    per = window_bytes(spec.algorithm, spec.samples, 1) - BASE_BYTES
    return max(1, (memory_bytes - BASE_BYTES) // per)


def auto_window_size(width: int, height: int, chunks: int, workers: int,
                     max_pixels: int | None = None, apron: int = 0) -> int:
    """The largest window that still gives every worker several tasks (at least 32), and fits
    in `max_pixels` (apron included) when given.

    Bigger windows amortize per-window work best (seed Figure 10). Sizes are the longer side cut
    into k near-equal parts (rounded up to 16 pixels), so edge windows are not slivers.
    """
    wanted = TASKS_PER_WORKER * max(1, workers)
    longest = max(width, height)
    for k in range(1, longest // MIN_WINDOW + 2):
        size = max(MIN_WINDOW, -(-math.ceil(longest / k) // 16) * 16)
        if size > MIN_WINDOW and max_pixels is not None and window_pixels(width, height, size, apron) > max_pixels:
            continue
        windows = math.ceil(width / size) * math.ceil(height / size)
        if windows * chunks >= wanted or size == MIN_WINDOW:
            return size
    return MIN_WINDOW


def window_size(spec: JobSpec, chunks: int, workers: int, memory_bytes: int | None = None) -> int:
    """The job's window side: its own, or auto for `chunks` frame chunks on `workers`. With
    `memory_bytes` (a work horse's limit) auto windows fit it, and a job whose frames or windows
    cannot fit is refused (DoesNotFit, a ValueError)."""
    size = spec.window if isinstance(spec.window, int) else auto_window_size(
        spec.width, spec.height, chunks, workers, _max_window_pixels(spec, memory_bytes), spec.apron)
    _check_memory(spec, size, memory_bytes)
    return size


def plan_job(spec: JobSpec, workers: int = 1, memory_bytes: int | None = None) -> Plan:
    """The job's windows and tasks (window_size says what `memory_bytes` does)."""
    frames = spec.frame_list()
    chunks = frame_chunks(frames, spec.chunk)
    size = window_size(spec, len(chunks), workers, memory_bytes)
    windows = window_grid(spec.width, spec.height, size)
    tasks = tuple(
        TaskPlan(f"r{w.index:04d}-{c:04d}", w.index, chunk)
        for c, chunk in enumerate(chunks) for w in windows)
    return Plan(spec.width, spec.height, spec.apron, size, windows, tuple(frames), tasks)
