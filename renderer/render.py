"""The Python face of the core: render one window, or a whole frame as a grid of windows.

A window's pixels equal the full frame's there, bit for bit, so a frame can be cut into windows
rendered anywhere (threads here, farm workers elsewhere) and stitched by plain copying.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from renderer.camera import Camera

Algorithm = Literal["zbuffer", "hzb", "tiling"]
NO_HIT = np.uint32(0xFFFFFFFF)
WORK_IMAGES = ("pyramid", "polygon", "cube")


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
                  previous=None) -> WindowResult:
    """Render window (x0, y0, w, h) of `camera`'s frame. Releases the GIL while rendering."""
    from renderer import _core

    if not (options.algorithm == "hzb" and options.temporal):
        previous = None
    raw = _core.render(
        core_scene, camera.to_core(), tuple(int(v) for v in window), algorithm=options.algorithm,
        samples=int(options.samples), cull_backfaces=options.cull_backfaces,
        use_pyramid=options.use_pyramid, ambient=float(options.ambient),
        background=tuple(float(v) for v in options.background), previous=previous,
        filter=options.filter, exact_masks=options.exact_masks)
    return WindowResult(tuple(window), raw["rgba"], raw["z"], raw["prim_id"], raw["instance_id"],
                        dict(raw["work"]), dict(raw["stats"]), raw["visible"])


def window_grid(width: int, height: int, size: int) -> list[tuple[int, int, int, int]]:
    """Windows of `size` pixels covering the frame, row by row; the last row and column may be partial."""
    if size < 1:
        raise ValueError("window size must be at least 1 pixel")
    return [(x, y, min(size, width - x), min(size, height - y))
            for y in range(0, height, size) for x in range(0, width, size)]


class FrameCanvas:
    """A frame-sized result that window results are pasted into, from any thread: windows do not
    overlap, and numpy copies without the GIL, so pasting runs beside the other windows' rendering
    instead of after the last of them (a 512 x 512 frame of 16 windows: 6 ms)."""

    def __init__(self, width: int, height: int, covered: bool = False):
        # `covered`: the windows pasted will cover the frame, so nothing needs clearing first.
        def full(shape, value, dtype):
            return np.empty(shape, dtype) if covered else np.full(shape, value, dtype)

        self.width, self.height = width, height
        self.rgba = full((height, width, 4), 0, np.float32)
        self.z = full((height, width), np.inf, np.float32)
        self.prim = full((height, width), NO_HIT, np.uint32)
        self.inst = full((height, width), NO_HIT, np.uint32)
        self.work = {k: full((height, width), 0, np.float32) for k in WORK_IMAGES}

    def paste(self, p: WindowResult) -> None:
        x, y, w, h = p.window
        self.rgba[y:y + h, x:x + w] = p.rgba
        self.z[y:y + h, x:x + w] = p.z
        self.prim[y:y + h, x:x + w] = p.prim_id
        self.inst[y:y + h, x:x + w] = p.instance_id
        for k in WORK_IMAGES:
            self.work[k][y:y + h, x:x + w] = p.work[k]

    def result(self, stats_of: list[dict[str, float]]) -> WindowResult:
        """The frame, its stats the sums of the windows'."""
        stats: dict[str, float] = {}
        for part in stats_of:
            for k, v in part.items():
                stats[k] = stats.get(k, 0) + v
        return WindowResult((0, 0, self.width, self.height), self.rgba, self.z, self.prim, self.inst,
                            self.work, stats, None)


def stitch(width: int, height: int, parts: list[WindowResult]) -> WindowResult:
    """Copy window results into one frame-sized result; stats are summed."""
    canvas = FrameCanvas(width, height)
    for p in parts:
        canvas.paste(p)
    return canvas.result([p.stats for p in parts])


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
    canvas = FrameCanvas(camera.width, camera.height, covered=True)  # the grid covers the frame

    def one(rect):
        part = render_window(core_scene, camera, rect, options, previous.get(rect))
        canvas.paste(part)
        return part.stats, part.visible

    if threads > 1:
        done = list(_thread_pool(threads).map(one, windows))
    else:
        done = [one(r) for r in windows]
    result = canvas.result([stats for stats, _ in done])
    result.visible = {rect: visible for rect, (_, visible) in zip(windows, done)}
    return result
