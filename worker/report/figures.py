"""The job page's figures as plain data, from a job record, its window records and frame stats.

Shared by the dashboard and a job's `report.html`: nothing here touches Redis, HTTP or the
compiled core, and the inputs are the files a job leaves (job.json, windows.json, stats/*.json),
so a report writer can call `job_view` on a finished output folder and render
`worker/report/templates/report.html.j2` (see `render_report`).
"""

from __future__ import annotations

import functools
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

TEMPLATES = Path(__file__).resolve().parent / "templates"
STATIC = Path(__file__).resolve().parent / "static"
# Viridis at nine stops: perceptually even, legible for colour-blind readers.
VIRIDIS = [(68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142), (33, 144, 141),
           (39, 173, 129), (92, 200, 99), (170, 220, 50), (253, 231, 37)]
PENDING = "#d9dde3"
SERIES_COLORS = ["#3b528b", "#21918c", "#5ec962", "#e0a800", "#c0392b", "#8e44ad"]


def color(t: float) -> str:
    """Viridis colour of t in [0, 1] as #rrggbb."""
    t = min(1.0, max(0.0, t)) * (len(VIRIDIS) - 1)
    i = min(int(t), len(VIRIDIS) - 2)
    u = t - i
    r, g, b = (round(a + (c - a) * u) for a, c in zip(VIRIDIS[i], VIRIDIS[i + 1]))
    return f"#{r:02x}{g:02x}{b:02x}"


def grid_of(windows: Sequence[dict]) -> list[dict[str, int]]:
    """The window grid (index, x, y, w, h) from a plan's windows or window records' rects."""
    cells = {}
    for w in windows:
        if "rect" in w:
            x, y, ww, hh = w["rect"]
            cells[w["window"]] = {"index": w["window"], "x": x, "y": y, "w": ww, "h": hh}
        else:
            cells[w["index"]] = {"index": w["index"], "x": w["x"], "y": w["y"], "w": w["w"],
                                 "h": w["h"]}
    return [cells[k] for k in sorted(cells)]


def cell_details(record: dict) -> dict[str, Any]:
    """What hovering a window shows: ms, worker, primitives tiled, cubes culled, depth."""
    c = record.get("counters", {}) or {}
    _x, _y, w, h = record["rect"]
    culled = int(c.get("nodes_culled_frustum", 0)) + int(c.get("nodes_culled_occlusion", 0))
    # Depth complexity of the window, as its frame's total (seed 4.3; tiling: cells visited per
    # pixel). Records from before `work_total`: samples that touched a primitive.
    work = c.get("work_total", c.get("samples_traversed", c.get("samples_polygon", 0)))
    depth = float(work) / max(1, w * h)
    return {"ms": float(record["render_ms"]), "worker": record.get("worker", ""),
            "tiled": int(c.get("prims_tiled", 0)), "culled": culled, "depth": round(depth, 3),
            "visited": int(c.get("nodes_visited", 0))}


def heatmap(grid: Sequence[dict], records: Iterable[dict], vmax: float) -> list[dict[str, Any]]:
    """One cell per window of the grid, coloured by its time (pending cells grey)."""
    by_window = {r["window"]: r for r in records}
    cells = []
    for g in grid:
        r = by_window.get(g["index"])
        cell = {**g, "done": r is not None}
        if r is not None:
            cell.update(cell_details(r))
            cell["fill"] = color(cell["ms"] / vmax if vmax > 0 else 0.0)
        else:
            cell["fill"] = PENDING
        cells.append(cell)
    return cells


def shot_heatmap(grid: Sequence[dict], records: Iterable[dict]) -> tuple[list[dict], float]:
    """Each window's mean time over every frame rendered so far: the heatmap across the shot."""
    times: dict[int, list[float]] = defaultdict(list)
    for r in records:
        times[r["window"]].append(float(r["render_ms"]))
    means = {w: sum(v) / len(v) for w, v in times.items()}
    vmax = max(means.values(), default=0.0)
    cells = []
    for g in grid:
        m = means.get(g["index"])
        cells.append({**g, "done": m is not None, "ms": m or 0.0, "frames": len(times[g["index"]]),
                      "fill": color(m / vmax if vmax > 0 else 0.0) if m is not None else PENDING})
    return cells, vmax


def compact(v: float) -> str:
    """1480 -> 1.48k: axis labels that fit."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(v) >= scale:
            return f"{v / scale:.3g}{suffix}"
    return f"{v:.3g}"


def line_chart(title: str, series: dict[str, list[float]], xs: list[int], unit: str = "",
               width: int = 560, height: int = 170) -> dict[str, Any]:
    pad_l, pad_r, pad_t, pad_b = 52, 10, 10, 22
    values = [v for s in series.values() for v in s if v is not None and math.isfinite(v)]
    vmax = max(values, default=1.0) or 1.0
    x0, x1 = (xs[0], xs[-1]) if xs else (0, 1)
    span = (x1 - x0) or 1

    def px(x):
        return pad_l + (x - x0) / span * (width - pad_l - pad_r)

    def py(v):
        return height - pad_b - v / vmax * (height - pad_t - pad_b)

    lines = []
    for i, (name, s) in enumerate(series.items()):
        pts = [(px(x), py(v)) for x, v in zip(xs, s)]
        lines.append({"name": name, "color": SERIES_COLORS[i % len(SERIES_COLORS)],
                      "points": " ".join(f"{a:.1f},{b:.1f}" for a, b in pts),
                      "dots": pts if len(pts) <= 60 else [], "last": s[-1] if s else 0.0,
                      "values": [{"x": x, "v": v} for x, v in zip(xs, s)]})
    return {"title": title, "unit": unit, "width": width, "height": height, "lines": lines,
            "vmax": vmax, "vmax_label": compact(vmax), "x0": x0, "x1": x1, "pad_l": pad_l, "pad_r": pad_r, "pad_t": pad_t,
            "pad_b": pad_b, "empty": not xs}


def charts(stats: Sequence[dict]) -> list[dict[str, Any]]:
    stats = sorted(stats, key=lambda s: s["frame"])
    xs = [s["frame"] for s in stats]
    dc = sorted({k for s in stats for k in s.get("depth_complexity", {})})
    out = [line_chart("Depth complexity per pixel (seed 4.3)",
                      {k: [s["depth_complexity"].get(k, 0.0) for s in stats] for k in dc}, xs),
           line_chart("Render time per frame (sum of windows)",
                      {"all windows": [s["window_ms"]["sum"] for s in stats],
                       "slowest window": [s["window_ms"]["max"] for s in stats]}, xs, "ms")]
    for title, names in (("Octree nodes", ["nodes_visited", "nodes_culled_frustum",
                                           "nodes_culled_occlusion"]),
                         ("Primitives", ["prims_in_frustum", "prims_tested", "prims_tiled"])):
        present = [n for n in names if any(n in s.get("counters", {}) for s in stats)]
        if present:
            out.append(line_chart(title, {n: [float(s["counters"].get(n, 0)) for s in stats]
                                          for n in present}, xs))
    return out


def timeline(records: Sequence[dict], width: int = 960, row: int = 22) -> dict[str, Any]:
    workers = sorted({r.get("worker", "") for r in records})
    t0 = min((r["start"] for r in records), default=0.0)
    t1 = max((r["end"] for r in records), default=1.0)
    span = (t1 - t0) or 1.0
    label_w = 150
    bars = []
    for r in records:
        lane = workers.index(r.get("worker", ""))
        x = label_w + (r["start"] - t0) / span * (width - label_w - 8)
        w = max(0.75, (r["end"] - r["start"]) / span * (width - label_w - 8))
        bars.append({"x": round(x, 2), "y": lane * row + 3, "w": round(w, 2), "h": row - 6,
                     "frame": r["frame"], "window": r["window"], "ms": r["render_ms"],
                     "fill": SERIES_COLORS[r["frame"] % 2]})
    return {"workers": workers, "bars": bars, "width": width, "row": row, "label_w": label_w,
            "height": max(1, len(workers)) * row + 18, "span": span, "empty": not records}


def job_view(job: dict[str, Any], windows: dict[str, Any] | None, stats: Sequence[dict],
             *, frames: Sequence[int], grid: Sequence[dict] | None = None,
             selected: int | None = None, assembled: Iterable[int] | None = None,
             link: Callable[[str], str] = lambda rel: rel, api: str | None = None,
             progress: dict | None = None, eta: float | None = None,
             embed_records: bool = False) -> dict[str, Any]:
    """Everything the job page shows.

    `job`: the job record (job.json or the API's job): at least `id`, `state`, `spec`.
    `windows`: windows.json (`width`, `height`, `window_size`, `windows`: records), or the records
    known so far under the same keys. `stats`: the frames' stats/*.json. `frames`: the job's frame
    numbers. `grid`: the plan's windows (else taken from the records). `link(rel)`: the URL of a
    result file by its relative name (`frames/0000.png`), relative for a report. `api`: the
    job's API URL when the page follows it live. `embed_records`: put every window record in the
    page (a report, which has no server to ask).
    """
    spec = job.get("spec", {})
    windows = windows or {}
    records = list(windows.get("windows", []))
    width = int(windows.get("width") or spec.get("width") or 1)
    height = int(windows.get("height") or spec.get("height") or 1)
    grid = list(grid) if grid is not None else grid_of(records)
    by_frame: dict[int, list[dict]] = defaultdict(list)
    for r in records:
        by_frame[r["frame"]].append(r)
    done_frames = set(assembled) if assembled is not None else set(by_frame)
    frames = list(frames)
    if selected is None or selected not in frames:
        selected = next((f for f in frames if f in done_frames), frames[0] if frames else 0)
    vmax = max((float(r["render_ms"]) for r in records), default=0.0)
    vmax_frame = max((float(r["render_ms"]) for r in by_frame.get(selected, [])), default=0.0)
    shot_cells, shot_vmax = shot_heatmap(grid, records)
    strip = []
    for f in frames:
        name = f"{f:04d}"
        rs = by_frame.get(f, [])
        strip.append({"frame": f, "name": name, "assembled": f in done_frames,
                      "ms": sum(float(r["render_ms"]) for r in rs),
                      "preview": link(f"frames/{name}.png"), "work": link(f"work/{name}.png"),
                      "windows": len(rs)})
    by_number = {f["frame"]: f for f in strip}
    details = {f: {str(r["window"]): cell_details(r) for r in rs} for f, rs in by_frame.items()}
    client = {
        "id": job.get("id", ""), "state": job.get("state", ""), "api": api,
        "frames": frames, "assembled": sorted(done_frames), "selected": selected,
        "windows_per_frame": len(grid), "vmax": vmax,
        "preview": link("frames/NAME.png"), "work": link("work/NAME.png"),
        "has_work": "work" in spec.get("outputs", ["work"]),
        "records": details if embed_records else {str(selected): details.get(selected, {})},
    }
    return {
        "client": client, "frames_by_number": by_number, "progress": progress, "eta": eta,
        "selected_assembled": selected in done_frames,
        "links": {"archive": link("archive.zip")},
        "job": job, "spec": spec, "width": width, "height": height, "grid": grid,
        "window_size": windows.get("window_size") or (grid[0]["w"] if grid else 0),
        "frames": strip, "selected": selected, "vmax": vmax,
        "vmax_frame": vmax_frame,
        "cells": heatmap(grid, by_frame.get(selected, []), vmax_frame),
        "shot": {"cells": shot_cells, "vmax": shot_vmax},
        "legend": [color(i / 10) for i in range(11)],
        "charts": charts(stats), "timeline": timeline(records),
        "totals": totals(records),
        "outputs": spec.get("outputs", []),
    }


def totals(records: Sequence[dict]) -> dict[str, Any]:
    ms = [float(r["render_ms"]) for r in records]
    per_worker: dict[str, list[float]] = defaultdict(list)
    for r in records:
        per_worker[r.get("worker", "")].append(float(r["render_ms"]))
    return {"windows": len(ms), "render_s": sum(ms) / 1000.0,
            "mean_ms": sum(ms) / len(ms) if ms else 0.0, "max_ms": max(ms, default=0.0),
            "workers": {w: {"windows": len(v), "render_s": sum(v) / 1000.0}
                        for w, v in sorted(per_worker.items())}}


def environment(*more_templates: Path):
    """The job page's templates (base, job, figures, report), and `more_templates` folders
    searched first (the dashboard's own pages, in api/app/templates)."""
    import jinja2
    import markupsafe

    env = jinja2.Environment(loader=jinja2.FileSystemLoader([*more_templates, TEMPLATES]),
                             autoescape=jinja2.select_autoescape(["html", "j2"]),
                             trim_blocks=True, lstrip_blocks=True)
    # Our own static files, inlined verbatim into a standalone page (never user data).
    env.globals["inline_static"] = lambda name: markupsafe.Markup(
        (STATIC / name).read_text(encoding="utf-8"))
    return env


@functools.cache
def report_environment():
    """The report's environment, one per process: a worker compiles its templates once before
    forking (`warm_report_templates`, about 55 ms) and every finish task's work horse inherits
    them."""
    return environment()


def warm_report_templates() -> None:
    report_environment().get_template("report.html.j2")


def render_report(job: dict[str, Any], windows: dict[str, Any], stats: Sequence[dict],
                  frames: Sequence[int] | None = None) -> str:
    """A finished job's report.html: the dashboard's job page, standalone (CSS and script
    inlined, links relative to the output folder, no live updates)."""
    if frames is None:
        frames = sorted({r["frame"] for r in windows.get("windows", [])})
    view = job_view(job, windows, stats, frames=frames, embed_records=True)
    return report_environment().get_template("report.html.j2").render(
        v=view, standalone=True, live=False, no_auth=False)
