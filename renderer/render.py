"""The Python face of the core: render one window, or a whole frame as a grid of windows.

A window's pixels equal the full frame's there, bit for bit, so a frame can be cut into windows
rendered anywhere (threads here, farm workers elsewhere) and stitched by plain copying.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from renderer.camera import Camera

Algorithm = Literal["zbuffer", "hzb", "tiling"]
NO_HIT = np.uint32(0xFFFFFFFF)
WORK_IMAGES = ("pyramid", "polygon", "cube")
Rect = tuple[int, int, int, int]  # x0, y0, width, height in full-frame pixels (top-left origin)


@dataclass(frozen=True)
class RenderOptions:
    algorithm: Algorithm = "hzb"
    samples: int = 1  # per pixel: 1, 4, 16 or 64 (s x s jittered grid, box filtered)
    filter: Literal["box", "cosine"] = "box"  # tiling with 64 samples: A-buffer box or cosine hump
    exact_masks: bool = True  # tiling: settle samples near edges exactly (False: the paper's tables)
    temporal: bool = True  # hzb: seed 2.3, carry the visible set from frame to frame
    cull_backfaces: bool = True  # never for double-sided materials
    use_pyramid: bool = True  # hzb without the pyramid tiles cube faces (seed Figure 8, middle row)
    ambient: float = 0.2
    background: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass
class WindowResult:
    window: tuple[int, int, int, int]
    rgba: np.ndarray  # (h, w, 4) float32, linear, premultiplied
    z: np.ndarray  # (h, w) float32, +inf where nothing was hit
    prim_id: np.ndarray  # (h, w) uint32
    instance_id: np.ndarray  # (h, w) uint32
    work: dict[str, np.ndarray]  # per-pixel work images (seed 4.3)
    stats: dict[str, float]
    visible: Any = field(default=None, repr=False)  # opaque; pass as `previous` to the next frame


def prepare_process(core_scene, algorithm: Algorithm) -> None:
    """Build now what `algorithm` would build on this process's first frame of `core_scene`, so
    that processes forked afterwards inherit it: for tiling, the scene's octrees of BSP trees
    when its pack did not bring them, and the coverage-mask and filter tables (about 0.2 s,
    which every farm task, a work horse forked per task, otherwise paid on its first frame)."""
    if algorithm == "tiling":
        from renderer import _core

        core_scene.tiling_info  # noqa: B018 (reading it builds them)
        _core.build_tables()


@functools.cache
def core_build() -> str:
    """Which build of the compiled core this process runs: the first 16 hex digits of its
    extension file's SHA-256. Builds differ in their last bits (tiling at 64 samples does), so a
    farm stitches a job's windows from one build only (worker/tasks.py)."""
    import hashlib

    from renderer import _core

    with open(_core.__file__, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


def keep_freed_blocks() -> None:
    """For a process that renders window after window (a work horse, a pool process): keep the
    blocks each window frees for the next one, instead of glibc giving them back to the system
    and the next window faulting fresh pages in (a tenth of a tiling frame). Not for a process
    that lives long and renders little (the worker that forks the horses): it would keep up to
    256 MiB of freed heap."""
    from renderer import _core

    _core.keep_freed_blocks()


def render_window(core_scene, camera: Camera, window: tuple[int, int, int, int], options: RenderOptions,
                  previous=None, into: FrameImages | None = None) -> WindowResult:
    """Render window (x0, y0, w, h) of `camera`'s frame. Releases the GIL while rendering.

    `into`: a frame the core writes the window's images into (they are the result's arrays, views
    of the frame's), instead of arrays of their own that would then be pasted."""
    from renderer import _core

    if not (options.algorithm == "hzb" and options.temporal):
        previous = None
    window = tuple(int(v) for v in window)
    views = into.views(window) if into is not None else None
    raw = _core.render(
        core_scene, camera.to_core(), window, algorithm=options.algorithm,
        samples=int(options.samples), cull_backfaces=options.cull_backfaces,
        use_pyramid=options.use_pyramid, ambient=float(options.ambient),
        background=tuple(float(v) for v in options.background), previous=previous,
        filter=options.filter, exact_masks=options.exact_masks,
        into=None if views is None else (views.rgba, views.z, views.prim_id, views.instance_id,
                                         *(views.work[name] for name in WORK_IMAGES)))
    if views is not None:
        return WindowResult(window, views.rgba, views.z, views.prim_id, views.instance_id, views.work,
                            dict(raw["stats"]), raw["visible"])
    return WindowResult(window, raw["rgba"], raw["z"], raw["prim_id"], raw["instance_id"],
                        dict(raw["work"]), dict(raw["stats"]), raw["visible"])


def window_grid(width: int, height: int, size: int) -> list[tuple[int, int, int, int]]:
    """Windows of `size` pixels covering the frame, row by row; the last row and column may be partial."""
    if size < 1:
        raise ValueError("window size must be at least 1 pixel")
    return [(x, y, min(size, width - x), min(size, height - y))
            for y in range(0, height, size) for x in range(0, width, size)]


@dataclass
class FrameImages:
    """A whole frame's arrays, stitched from window results (or one whole-frame result). Windows
    may be pasted from any thread: they do not overlap, and numpy copies without the GIL, so
    pasting runs beside the other windows' rendering (a 512 x 512 frame of 16 windows: 6 ms)."""

    rgba: np.ndarray  # (h, w, 4) float32, linear premultiplied
    z: np.ndarray  # (h, w) float32, +inf where nothing was hit
    prim_id: np.ndarray  # (h, w) uint32, 0xFFFFFFFF where nothing was hit
    instance_id: np.ndarray
    work: dict[str, np.ndarray]  # (h, w) float32 per-pixel counts

    @classmethod
    def empty(cls, width: int, height: int, work_names: Iterable[str] = WORK_IMAGES,
              covered: bool = False) -> FrameImages:
        """`covered`: the windows pasted will cover the frame, so nothing needs clearing first."""
        def full(shape, value, dtype):
            return np.empty(shape, dtype) if covered else np.full(shape, value, dtype)

        return cls(rgba=full((height, width, 4), 0, np.float32), z=full((height, width), np.inf, np.float32),
                   prim_id=full((height, width), NO_HIT, np.uint32),
                   instance_id=full((height, width), NO_HIT, np.uint32),
                   work={name: full((height, width), 0, np.float32) for name in work_names})

    @classmethod
    def of(cls, result) -> FrameImages:
        """A whole-frame render result (anything with rgba, z, prim_id, instance_id, work)."""
        return cls(result.rgba, result.z, result.prim_id, result.instance_id, dict(result.work))

    @property
    def size(self) -> tuple[int, int]:
        return self.rgba.shape[1], self.rgba.shape[0]

    def views(self, rect: Rect) -> FrameImages:
        """The arrays' parts under `rect` (views: writing them writes the frame). The frame must
        have every work image (`empty`'s default): views are taken from several threads at once,
        so none is added here."""
        x, y, w, h = rect
        rows, cols = slice(y, y + h), slice(x, x + w)
        missing = [name for name in WORK_IMAGES if name not in self.work]
        if missing:
            raise ValueError(f"the frame has no work images {missing} to render into")
        return FrameImages(self.rgba[rows, cols], self.z[rows, cols], self.prim_id[rows, cols],
                           self.instance_id[rows, cols], {k: v[rows, cols] for k, v in self.work.items()})

    def paste(self, rect: Rect, result) -> None:
        """Copy a window's result into its rectangle of the frame."""
        x, y, w, h = rect
        rows, cols = slice(y, y + h), slice(x, x + w)
        if np.shape(result.rgba) != (h, w, 4):
            raise ValueError(f"window {rect} result has shape {np.shape(result.rgba)}")
        self.rgba[rows, cols] = result.rgba
        self.z[rows, cols] = result.z
        self.prim_id[rows, cols] = result.prim_id
        self.instance_id[rows, cols] = result.instance_id
        for name, values in result.work.items():
            if name not in self.work:
                width, height = self.size
                self.work[name] = np.zeros((height, width), dtype=np.float32)
            self.work[name][rows, cols] = values

    def total_work(self) -> np.ndarray:
        width, height = self.size
        total = np.zeros((height, width), dtype=np.float64)
        for values in self.work.values():
            total += values
        return total.astype(np.float32)


def _summed(stats_of: Iterable[dict[str, float]]) -> dict[str, float]:
    stats: dict[str, float] = {}
    for part in stats_of:
        for k, v in part.items():
            stats[k] = stats.get(k, 0) + v
    return stats


def _as_result(frame: FrameImages, stats: dict[str, float]) -> WindowResult:
    width, height = frame.size
    return WindowResult((0, 0, width, height), frame.rgba, frame.z, frame.prim_id, frame.instance_id,
                        frame.work, stats, None)


def stitch(width: int, height: int, parts: list[WindowResult]) -> WindowResult:
    """Copy window results into one frame-sized result; stats are summed."""
    frame = FrameImages.empty(width, height)
    for p in parts:
        frame.paste(p.window, p)
    return _as_result(frame, _summed(p.stats for p in parts))


_POOLS: dict[tuple[int, int], ThreadPoolExecutor] = {}


def _thread_pool(threads: int) -> ThreadPoolExecutor:
    """Render threads kept for the life of the process: the core's per-thread scratch (mailboxes
    sized to the scene) is set up once per thread, not once per frame, which cost a fresh pool
    more than the frame itself on a 5M-triangle mesh. Keyed by pid: threads do not survive a fork."""
    key = (os.getpid(), threads)
    pool = _POOLS.get(key)
    if pool is None:
        pool = _POOLS[key] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="hiviz-render")
    return pool


def render_frame(core_scene, camera: Camera, options: RenderOptions, window: int | None = None,
                 threads: int = 1, previous: dict | None = None) -> WindowResult:
    """Render the whole frame, as one window or as a grid of `window`-pixel windows on threads.

    `previous` maps window rectangles to visible sets of the last frame (temporal coherence);
    the returned result's `visible` is that map for this frame.
    """
    if window is None:
        windows = [(0, 0, camera.width, camera.height)]
    else:
        windows = window_grid(camera.width, camera.height, window)
    previous = previous or {}

    if len(windows) == 1:
        result = render_window(core_scene, camera, windows[0], options, previous.get(windows[0]))
        result.visible = {windows[0]: result.visible}
        return result
    frame = FrameImages.empty(camera.width, camera.height, covered=True)  # the grid covers it

    def one(rect):
        part = render_window(core_scene, camera, rect, options, previous.get(rect), into=frame)
        return part.stats, part.visible

    if threads > 1:
        done = list(_thread_pool(threads).map(one, windows))
    else:
        done = [one(r) for r in windows]
    result = _as_result(frame, _summed(stats for stats, _ in done))
    result.visible = {rect: visible for rect, (_, visible) in zip(windows, done)}
    return result
