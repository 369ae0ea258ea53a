"""`hiviz render` without a farm: the farm's planner and assembler over a local process pool.

The tasks are the farm's tasks (one window over a chunk of frames, temporal coherence carried
inside), rendered by a pool of forked processes that inherit the compiled scene; frames are
stitched and written by the same `worker.assemble` functions as on the farm, as soon as all their
windows are back, so the files equal the farm's bit for bit.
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

# Set in the parent before the pool forks: the children inherit the scene instead of loading it.
_POOL_SCENE: LoadedScene | None = None


def _render_task(spec_json: str, plan_json: dict, task: TaskPlan) -> list[WindowPart]:
    spec = JobSpec.model_validate_json(spec_json)
    plan = Plan.from_json(plan_json)
    assert _POOL_SCENE is not None
    return list(render_window_frames(_POOL_SCENE, spec, plan, plan.windows[task.window], task.frames,
                                     worker=f"local.{os.getpid()}"))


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
    global _POOL_SCENE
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
    try:
        with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("fork"),
                                 initializer=keep_freed_blocks) as pool:
            pending = {pool.submit(_render_task, spec_json, plan_json, t) for t in plan.tasks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    for part in future.result():
                        parts[part.frame].append(part)
                        if len(parts[part.frame]) == len(plan.windows):
                            assembly.append(write_frame(store, spec, plan, part.frame,
                                                        parts.pop(part.frame), t0))
                            written += 1
                            bar.advance(written)
    finally:
        bar.close()
        _POOL_SCENE = None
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
