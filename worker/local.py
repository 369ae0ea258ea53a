"""`hiviz render` without a farm: the farm's planner and assembler over a local process pool.

The farm's plan (windows x chunks of frames, temporal coherence carried through a chunk inside
each window), rendered by a pool of forked processes that inherit the compiled scene. A pool
task renders every window of one chunk of frames and stitches and writes each frame itself, with
the same `worker.assemble` functions as the farm, so the files equal the farm's bit for bit; with
fewer chunks than processes, a pool task is one window and the parent writes the frames.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import time
from collections import defaultdict
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from renderer.render import keep_freed_blocks, prepare_process
from worker.assemble import finish_job, write_frame
from worker.planner import Plan, TaskPlan, plan_job
from worker.scenes import LoadedScene, load_scene
from worker.settings import get_settings
from worker.spec import JobSpec
from worker.storage import JobStore, Storage
from worker.windows import WindowPart, render_window_frames

RESULT_NAMES = ("frames", "work", "stats", "timing", "parts", ".staging", "windows.json", "job.json",
                "plan.json", "report.html", "archive.zip")

# Set in the parent before the pool forks: the children inherit the scene instead of loading it,
# and the queue on which chunk tasks say each frame they wrote (for the progress bar).
_POOL_SCENE: LoadedScene | None = None
_FRAMES_WRITTEN = None


def _render_task(spec_json: str, plan_json: dict, task: TaskPlan) -> list[WindowPart]:
    spec = JobSpec.load(spec_json)
    plan = Plan.from_json(plan_json)
    assert _POOL_SCENE is not None
    return list(render_window_frames(_POOL_SCENE, spec, plan, plan.windows[task.window], task.frames,
                                     worker=f"local.{os.getpid()}"))


def _render_chunk(spec_json: str, plan_json: dict, tasks: list[TaskPlan], out: str,
                  t0: float) -> list[dict]:
    """All windows of one chunk of frames, each frame stitched and written here as soon as its
    windows are rendered: frame writing runs in every process of the pool, and no window result
    crosses a pipe (the parent writing every frame itself was 3/4 of a local render's time).
    Each window keeps its own chain of visible sets through the chunk, as a farm task does, so
    the files equal the farm's. Returns the frames' assembly timings."""
    spec = JobSpec.load(spec_json)
    plan = Plan.from_json(plan_json)
    assert _POOL_SCENE is not None
    store = JobStore.at(out)
    worker = f"local.{os.getpid()}"
    windows = [render_window_frames(_POOL_SCENE, spec, plan, plan.windows[t.window], t.frames,
                                    worker=worker) for t in tasks]
    timings = []
    for frame in tasks[0].frames:
        timings.append(write_frame(store, spec, plan, frame, [next(w) for w in windows], t0))
        _FRAMES_WRITTEN.put(frame)
    return timings


# The files a render writes in its folders (frames/0042.exr, stats/0042.json, work/0042.png...).
_OWN_FILE = re.compile(r"[0-9]{4,}\.(exr|png|json)")


def check_out_dir(out: Path) -> None:
    """OUT/ is new, empty, or an earlier render's (its job.json), whose results this one
    replaces; ValueError otherwise, before anything is deleted: a user's own files there, even
    inside frames/, must not go with the old results."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ValueError(f"{out} is a file, not a folder")
    if any(out.iterdir()) and not (out / "job.json").is_file():
        raise ValueError(f"{out} is not empty and holds no earlier render (no job.json): "
                         "choose a new or empty folder")
    for folder in ("frames", "work", "stats", "timing"):
        for path in sorted((out / folder).rglob("*")) if (out / folder).is_dir() else ():
            if not path.is_dir() and not _OWN_FILE.fullmatch(path.name):
                raise ValueError(f"{path} is not a file a render wrote; the new render would delete "
                                 "it with the old results: move it away, or choose another folder")


def render_local(spec: JobSpec, out_dir: str | os.PathLike, progress: bool = True,
                 processes: int | None = None, report: bool = True, scene=None) -> dict:
    """Render the job into `out_dir` (frames/, work/, stats/, windows.json, report.html, ...).

    `scene`: the `renderer.scene.Scene` that `spec.scene` names, when the caller has loaded it
    already (a scene file is then not parsed twice). Returns the job record written to
    `out_dir/job.json`.
    """
    global _POOL_SCENE, _FRAMES_WRITTEN
    settings = get_settings()
    processes = processes or os.cpu_count() or 1
    out = Path(out_dir)
    check_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    store = JobStore.at(out)
    # Results are published write-once; a previous run's files in OUT/ must not survive.
    for name in RESULT_NAMES:
        store.storage.delete(name)
    plan = plan_job(spec, workers=processes)
    t0 = time.time()
    if scene is not None:
        _POOL_SCENE = LoadedScene(scene, scene.to_core(), spec.scene)
    else:
        _POOL_SCENE = load_scene(spec.scene, Storage(settings.storage_url, settings.storage_options),
                                 settings.cache_dir)
    prepare_process(_POOL_SCENE.core, spec.algorithm)  # the pool's processes inherit it
    store.storage.write_json("plan.json", plan.to_json())

    parts: dict[int, list[WindowPart]] = defaultdict(list)
    written = 0
    assembly: list[dict] = []
    bar = _progress(len(plan.frames), progress)
    spec_json = spec.model_dump_json()
    plan_json = plan.to_json()
    chunks: dict[tuple[int, ...], list[TaskPlan]] = defaultdict(list)
    for t in plan.tasks:
        chunks[tuple(t.frames)].append(t)
    fork = multiprocessing.get_context("fork")
    _FRAMES_WRITTEN = fork.SimpleQueue()
    try:
        with ProcessPoolExecutor(processes, mp_context=fork, initializer=keep_freed_blocks) as pool:
            if len(chunks) >= processes:  # a chunk of frames per pool task, written there
                pending = {pool.submit(_render_chunk, spec_json, plan_json, tasks, str(out), t0)
                           for tasks in chunks.values()}
            else:  # too few chunks to keep the pool busy: a window per pool task
                pending = {pool.submit(_render_task, spec_json, plan_json, t) for t in plan.tasks}
            def frame_written() -> None:
                nonlocal written
                written += 1
                bar.advance(written)

            def frames_the_pool_wrote() -> None:
                while not _FRAMES_WRITTEN.empty():
                    _FRAMES_WRITTEN.get()
                    frame_written()

            try:
                while pending:
                    done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                    frames_the_pool_wrote()
                    for future in done:
                        for item in future.result():
                            if isinstance(item, dict):  # a chunk task's frame timings
                                assembly.append(item)
                                continue
                            parts[item.frame].append(item)
                            if len(parts[item.frame]) == len(plan.windows):
                                assembly.append(write_frame(store, spec, plan, item.frame,
                                                            parts.pop(item.frame), t0))
                                frame_written()
                frames_the_pool_wrote()
            except BaseException:
                # A task failed (or Ctrl-C): the tasks not started are dropped, not run while
                # nobody reads their progress.
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    finally:
        bar.close()
        _POOL_SCENE = _FRAMES_WRITTEN = None
    record = {"id": out.name, "created_at": t0, "started_at": t0, "finished_at": time.time(),
              "mode": "local", "processes": processes}
    return finish_job(store, spec, plan, record, t0, report=report, assembly=assembly)


class _progress:
    """A rich progress bar over frames, or nothing."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

            self.bar = Progress("[progress.description]{task.description}", BarColumn(),
                                MofNCompleteColumn(), TimeElapsedColumn())
            self.bar.start()
            self.task = self.bar.add_task("frames", total=total)

    def advance(self, completed: int) -> None:
        if self.bar:
            self.bar.update(self.task, completed=completed)

    def close(self) -> None:
        if self.bar:
            self.bar.stop()
