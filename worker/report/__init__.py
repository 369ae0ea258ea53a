"""`report.html`: one self-contained page about a finished job (no CDN, no script fetched).

Per-window timing heatmap of every frame drawn on the frame's own window grid (hover: ms,
worker, primitives tiled, nodes culled, depth complexity), the heatmap across the shot,
depth-complexity images, charts of the per-frame stats, frame previews and a worker timeline.
Previews and work images are embedded as small PNG thumbnails, linked to the full files beside
the report. The templates are jinja2 files in `templates/`; the dashboard can include the macros
of `_figures.html.j2`.
"""

from __future__ import annotations

import base64
import math
import tempfile
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jinja2

from worker.storage import JobStore, frame_name

TEMPLATES = Path(__file__).parent / "templates"
THUMB_WIDTH = 192
MAX_THUMB_FRAMES = 120
# Viridis at five stops: perceptually even, legible for colour-blind readers.
VIRIDIS = [(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)]


def environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                              autoescape=jinja2.select_autoescape(["html", "j2"]),
                              trim_blocks=True, lstrip_blocks=True)


def color(t: float) -> str:
    """Viridis colour of t in [0, 1] as #rrggbb."""
    t = min(1.0, max(0.0, t)) * (len(VIRIDIS) - 1)
    i = min(int(t), len(VIRIDIS) - 2)
    u = t - i
    r, g, b = (round(a + (c - a) * u) for a, c in zip(VIRIDIS[i], VIRIDIS[i + 1]))
    return f"#{r:02x}{g:02x}{b:02x}"


def heatmap_cells(records: Sequence[Any], vmax: float) -> list[dict[str, Any]]:
    cells = []
    for r in records:
        c = r.counters
        x, y, w, h = r.rect
        culled = int(c.get("nodes_culled_frustum", 0)) + int(c.get("nodes_culled_occlusion", 0))
        cells.append({
            "x": x, "y": y, "w": w, "h": h, "ms": r.render_ms, "worker": r.worker,
            "window": r.window, "frame": r.frame,
            "fill": color(r.render_ms / vmax if vmax > 0 else 0.0),
            "tiled": int(c.get("prims_tiled", 0)), "culled": culled,
            "depth": float(c.get("samples_traversed", 0)) / max(1, w * h),
        })
    return cells


def line_chart(series: dict[str, list[float]], xs: list[int], width: int = 640, height: int = 180,
               ) -> dict[str, Any]:
    """SVG geometry for a line chart of several series over frames."""
    pad_l, pad_r, pad_t, pad_b = 48, 12, 10, 24
    values = [v for s in series.values() for v in s if v is not None and math.isfinite(v)]
    vmax = max(values, default=1.0) or 1.0
    x0, x1 = (xs[0], xs[-1]) if xs else (0, 1)
    span = (x1 - x0) or 1

    def px(x):
        return pad_l + (x - x0) / span * (width - pad_l - pad_r)

    def py(v):
        return height - pad_b - v / vmax * (height - pad_t - pad_b)

    palette = ["#3b528b", "#21918c", "#5ec962", "#e0a800", "#c0392b", "#8e44ad"]
    lines = []
    for i, (name, s) in enumerate(series.items()):
        points = " ".join(f"{px(x):.1f},{py(v):.1f}" for x, v in zip(xs, s))
        lines.append({"name": name, "points": points, "color": palette[i % len(palette)],
                      "last": s[-1] if s else 0.0})
    return {"width": width, "height": height, "lines": lines, "vmax": vmax, "x0": x0, "x1": x1,
            "pad_l": pad_l, "pad_b": pad_b, "pad_t": pad_t, "pad_r": pad_r}


def timeline(records: Sequence[Any], width: int = 900, row: int = 18) -> dict[str, Any]:
    workers = sorted({r.worker for r in records})
    t_end = max((r.end for r in records), default=1.0) or 1.0
    t_start = min((r.start for r in records), default=0.0)
    span = (t_end - t_start) or 1.0
    label_w = 160
    bars = []
    for r in records:
        lane = workers.index(r.worker)
        x = label_w + (r.start - t_start) / span * (width - label_w - 10)
        w = max(0.5, (r.end - r.start) / span * (width - label_w - 10))
        bars.append({"x": x, "y": lane * row + 2, "w": w, "h": row - 4, "frame": r.frame,
                     "window": r.window, "ms": r.render_ms})
    return {"workers": workers, "bars": bars, "width": width, "height": max(1, len(workers)) * row,
            "row": row, "span": span, "label_w": label_w}


def thumbnail(store: JobStore, rel: str) -> str | None:
    """A data: URI of a PNG downscaled to THUMB_WIDTH, or None if the file is not there."""
    if not store.storage.exists(rel):
        return None
    import OpenImageIO as oiio

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in.png"
        src.write_bytes(store.storage.read_bytes(rel))
        buf = oiio.ImageBuf(str(src))
        spec = buf.spec()
        if spec.width > THUMB_WIDTH:
            h = max(1, round(spec.height * THUMB_WIDTH / spec.width))
            buf = oiio.ImageBufAlgo.resize(buf, roi=oiio.ROI(0, THUMB_WIDTH, 0, h, 0, 1, 0, spec.nchannels))
        out = Path(tmp) / "thumb.png"
        buf.write(str(out))
        return "data:image/png;base64," + base64.b64encode(out.read_bytes()).decode()


def write_report(path: str | Path, spec, plan, records: Sequence[Any], stats: Sequence[dict],
                 store: JobStore, job: dict[str, Any]) -> None:
    by_frame: dict[int, list] = defaultdict(list)
    for r in records:
        by_frame[r.frame].append(r)
    vmax = max((r.render_ms for r in records), default=0.0)
    frames = []
    for i, f in enumerate(plan.frames):
        name = frame_name(f)
        embed = i < MAX_THUMB_FRAMES
        frames.append({
            "frame": f, "name": name, "cells": heatmap_cells(by_frame.get(f, []), vmax),
            "ms": sum(r.render_ms for r in by_frame.get(f, [])),
            "preview": thumbnail(store, f"frames/{name}.png") if embed else None,
            "work": thumbnail(store, f"work/{name}.png") if embed else None,
        })
    # The heatmap across the shot: each window's mean time over all frames.
    mean_ms: dict[int, list[float]] = defaultdict(list)
    for r in records:
        mean_ms[r.window].append(r.render_ms)
    shot_records = []
    for w in plan.windows:
        times = mean_ms.get(w.index, [0.0])
        shot_records.append(type("R", (), {
            "rect": (w.x, w.y, w.w, w.h), "render_ms": sum(times) / len(times), "worker": "all",
            "window": w.index, "frame": -1, "counters": {}})())
    shot_vmax = max((r.render_ms for r in shot_records), default=0.0)

    xs = [s["frame"] for s in stats]
    charts = []
    if stats:
        dc_names = sorted({k for s in stats for k in s.get("depth_complexity", {})})
        charts.append(("Depth complexity per pixel (seed 4.3)", line_chart(
            {k: [s["depth_complexity"].get(k, 0.0) for s in stats] for k in dc_names}, xs)))
        charts.append(("Render time per frame, sum of windows (ms)", line_chart(
            {"window ms": [s["window_ms"]["sum"] for s in stats],
             "slowest window": [s["window_ms"]["max"] for s in stats]}, xs)))
        counters = ["nodes_visited", "nodes_culled_frustum", "nodes_culled_occlusion"]
        charts.append(("Octree nodes", line_chart(
            {k: [float(s["counters"].get(k, 0)) for s in stats] for k in counters}, xs)))
        prims = ["prims_in_frustum", "prims_tested", "prims_tiled"]
        charts.append(("Primitives", line_chart(
            {k: [float(s["counters"].get(k, 0)) for s in stats] for k in prims}, xs)))

    html = environment().get_template("report.html.j2").render(
        spec=spec.to_json(), plan=plan, job=job, frames=frames, vmax=vmax,
        legend=[color(i / 10) for i in range(11)],
        shot={"cells": heatmap_cells(shot_records, shot_vmax), "vmax": shot_vmax},
        charts=charts, stats=stats, timeline=timeline(records),
        timing=job.get("timing", {}))
    Path(path).write_text(html, encoding="utf-8")
