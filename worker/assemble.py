"""Stitching window parts into frames, and the files that close a job.

The same functions run in `hiviz render` (parts from a local process pool) and on the farm (parts
from storage), so both write identical files. Pasting copies pixels: the frame equals a
whole-frame render bit for bit, since each window is exactly the frame's pixels there.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

from renderer.outputs import FrameImages, WindowRecord, write_outputs, write_windows_json
from worker.planner import Plan
from worker.spec import JobSpec
from worker.storage import JobStore, frame_name
from worker.windows import WindowPart

# What write_outputs produces, by the output names of a job spec.
OUTPUT_FILES = {"exr": ("frames/{n}.exr",), "png": ("frames/{n}.png",),
                "work": ("work/{n}.png", "work/{n}.exr"), "stats": ("stats/{n}.json",)}


def stitch(plan: Plan, parts: Iterable[WindowPart]) -> FrameImages:
    parts = list(parts)
    work_names = sorted({name for p in parts for name in p.work})
    frame = FrameImages.empty(plan.width, plan.height, work_names)
    seen = set()
    for part in parts:
        frame.paste(part.rect, part)
        seen.add(part.window)
    missing = {w.index for w in plan.windows} - seen
    if missing:
        raise ValueError(f"cannot assemble: windows {sorted(missing)} are missing")
    return frame


def window_record(part: WindowPart, t0: float) -> WindowRecord:
    """The window's record with times in seconds since the job started (`t0`, epoch)."""
    return WindowRecord(frame=part.frame, window=part.window, rect=tuple(part.rect),
                        start=part.start - t0, end=part.end - t0, render_ms=part.render_ms,
                        counters=dict(part.stats), worker=part.worker)


def frame_info(spec: JobSpec, plan: Plan) -> dict[str, Any]:
    return {"scene": spec.scene, "algorithm": spec.algorithm, "samples": spec.samples,
            "filter": spec.filter, "temporal": spec.temporal, "window_size": plan.window_size}


def write_frame(store: JobStore, spec: JobSpec, plan: Plan, frame: int,
                parts: Sequence[WindowPart], t0: float) -> dict[str, float]:
    """Stitch a frame and publish its files; its timing file, written last, marks it done.

    Returns where the time went, in ms: stitch, encode (the image and stats writers, which a
    whole-frame render pays too) and publish (renames or uploads into storage)."""
    clock = time.perf_counter()
    parts = sorted(parts, key=lambda p: p.window)
    images = stitch(plan, parts)
    records = [window_record(p, t0) for p in parts]
    wanted = {pattern.format(n=frame_name(frame)) for out in spec.outputs for pattern in OUTPUT_FILES[out]}
    timings = {"frame": frame, "stitch_ms": (time.perf_counter() - clock) * 1000}
    with store.storage.staging_dir() as tmp:
        clock = time.perf_counter()
        write_outputs(tmp, frame, images, records, frame_info(spec, plan))
        timings["encode_ms"] = (time.perf_counter() - clock) * 1000
        clock = time.perf_counter()
        for path in list(tmp.rglob("*")):
            if path.is_file() and path.relative_to(tmp).as_posix() not in wanted:
                path.unlink()
        store.storage.publish_tree(tmp, once=True)
    store.write_timing(frame, [r.to_json() for r in records])
    timings["publish_ms"] = (time.perf_counter() - clock) * 1000
    return timings


def load_records(store: JobStore, frames: Iterable[int]) -> list[WindowRecord]:
    records = []
    for f in frames:
        for r in store.read_timing(f):
            records.append(WindowRecord(r["frame"], r["window"], tuple(r["rect"]), r["start"],
                                        r["end"], r["render_ms"], r.get("counters", {}),
                                        r.get("worker", "")))
    return records


def assembly_summary(assembly: Sequence[dict]) -> dict[str, float]:
    keys = ("read_ms", "stitch_ms", "encode_ms", "publish_ms")
    return {"frames": len(assembly),
            **{k.replace("_ms", "_s"): sum(a.get(k, 0.0) for a in assembly) / 1000 for k in keys}}


def timing_summary(records: Sequence[WindowRecord], wall_s: float) -> dict[str, Any]:
    render_ms = [r.render_ms for r in records]
    busy = {}
    for r in records:
        busy[r.worker] = busy.get(r.worker, 0.0) + r.render_ms / 1000.0
    return {
        "windows": len(records),
        "render_s_total": sum(render_ms) / 1000.0,
        "render_ms_mean": sum(render_ms) / len(render_ms) if render_ms else 0.0,
        "render_ms_max": max(render_ms, default=0.0),
        "wall_s": wall_s,
        "first_start_s": min((r.start for r in records), default=0.0),
        "last_end_s": max((r.end for r in records), default=0.0),
        "workers": {name: {"render_s": s, "windows": sum(1 for r in records if r.worker == name)}
                    for name, s in sorted(busy.items())},
    }


def finish_job(store: JobStore, spec: JobSpec, plan: Plan, job: dict[str, Any],
               t0: float, report: bool = True, assembly: Sequence[dict] = ()) -> dict[str, Any]:
    """windows.json, job.json (final), report.html and archive.zip of a finished job."""
    from worker.report import write_report

    records = load_records(store, plan.frames)
    wall_s = time.time() - t0
    summary = timing_summary(records, wall_s)
    summary["assembly"] = assembly_summary(assembly)
    job_json = {**job, "spec": spec.to_json(), "state": "finished", "plan": {
        "window_size": plan.window_size, "windows": len(plan.windows), "frames": len(plan.frames),
        "tasks": len(plan.tasks), "chunk": spec.chunk}, "timing": summary}
    with store.storage.staging_dir() as tmp:
        write_windows_json(tmp, records, {"width": plan.width, "height": plan.height,
                                          "window_size": plan.window_size, "t0": t0})
        if report:
            stats = [store.storage.read_json(f"stats/{frame_name(f)}.json") for f in plan.frames
                     if "stats" in spec.outputs]
            write_report(tmp / "report.html", tmp / "windows.json", stats, job_json, plan.frames)
        store.storage.publish_tree(tmp)
    store.storage.write_json("job.json", job_json)
    store.write_archive()
    return job_json
