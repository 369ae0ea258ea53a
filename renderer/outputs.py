"""What a rendered frame leaves on disk, the same for `hiviz render` and the farm.

Layout under an output folder (DESIGN.md "Storage"), NNNN the frame number in 4 digits or more:
    frames/NNNN.exr   RGBA + Z + ids (see renderer.images)      frames/NNNN.png  sRGB preview
    work/NNNN.png     log-scale total depth complexity          work/NNNN.exr    raw work images
    stats/NNNN.json   the frame's counters and depth complexity windows.json   per-window records

Depth complexity follows the seed (section 4.3, Figure 8): the mean over the frame's pixels of
each work image ("pyramid": z-pyramid tests, "polygon": samples traversed tiling primitives, the
naive depth complexity in zbuffer mode, "cube": tiling cube faces), and "total", their sum. For
the tiling algorithm (second paper, Figure 3) "polygon" and "cube" are the coverage pyramid's
cells visited tiling polygons and cube silhouettes, "pyramid" is zero, and "total" is the cells
visited per pixel.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from renderer import images
from renderer.render import FrameImages, Rect


def frame_name(frame: int) -> str:
    return f"{frame:04d}"


@dataclass
class WindowRecord:
    """One window of one frame: where, when (seconds since the run started), how long, what work."""

    frame: int
    window: int
    rect: Rect
    start: float
    end: float
    render_ms: float
    counters: dict[str, float] = field(default_factory=dict)
    worker: str = ""

    def to_json(self) -> dict[str, Any]:
        # Field by field, not dataclasses.asdict: that deep-copies, 1/3 of writing windows.json.
        return {
            "frame": int(self.frame),
            "window": int(self.window),
            "rect": [int(v) for v in self.rect],
            "start": self.start,
            "end": self.end,
            "render_ms": self.render_ms,
            "counters": {name: _plain(value) for name, value in _numeric(self.counters).items()},
            "worker": self.worker,
        }


def _plain(value) -> int | float:
    return int(value) if isinstance(value, (int, np.integer)) else float(value)


def _numeric(counters: Mapping[str, Any]) -> dict[str, float]:
    return {
        name: value
        for name, value in counters.items()
        if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    }


def sum_counters(windows: Sequence[WindowRecord]) -> dict[str, float]:
    """Window counters summed over the frame (times too: their sum is the frame's CPU time)."""
    totals: dict[str, float] = {}
    for record in windows:
        for name, value in _numeric(record.counters).items():
            totals[name] = totals.get(name, 0) + value
    return {
        name: (int(v) if float(v).is_integer() and not name.endswith("_ms") else float(v))
        for name, v in totals.items()
    }


def depth_complexity(frame: FrameImages, total: np.ndarray | None = None) -> dict[str, float]:
    """Per-pixel averages of each work image and of their total (seed 4.3); `total` is
    `frame.total_work()` when the caller has it already."""
    averages = {
        name: float(np.mean(values, dtype=np.float64)) for name, values in frame.work.items()
    }
    total = frame.total_work() if total is None else total
    averages["total"] = float(np.mean(total, dtype=np.float64))
    return averages


def frame_stats(
    frame_number: int,
    frame: FrameImages,
    windows: Sequence[WindowRecord],
    info: Mapping[str, Any] | None = None,
    total: np.ndarray | None = None,
) -> dict[str, Any]:
    width, height = frame.size
    window_ms = [record.render_ms for record in windows]
    return {
        "frame": frame_number,
        "width": width,
        "height": height,
        **dict(info or {}),
        "windows": len(windows),
        "window_ms": {"sum": float(sum(window_ms)), "max": float(max(window_ms, default=0.0))},
        "depth_complexity": depth_complexity(frame, total),
        "counters": sum_counters(windows),
    }


def write_json(path: str | os.PathLike, data: Any) -> None:
    with images.atomic_path(path) as temporary:
        temporary.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_outputs(
    out_dir: str | os.PathLike,
    frame: int,
    result,
    windows: Sequence[WindowRecord],
    info: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write one frame's files under `out_dir` (layout above) and return its stats record.

    `result` is a FrameImages or a whole-frame render result; `windows` the frame's window
    records; `info` extra fields for the stats (algorithm, samples, ...).
    """
    out = Path(out_dir)
    frame_images = result if isinstance(result, FrameImages) else FrameImages.of(result)
    name = frame_name(frame)
    total = frame_images.total_work()
    images.write_exr(
        out / "frames" / f"{name}.exr",
        frame_images.rgba,
        frame_images.z,
        frame_images.prim_id,
        frame_images.instance_id,
        metadata={"hiviz:frame": frame},
    )
    images.write_png_preview(out / "frames" / f"{name}.png", frame_images.rgba)
    images.write_work_png(out / "work" / f"{name}.png", total)
    images.write_work_exr(out / "work" / f"{name}.exr", {**frame_images.work, "total": total})
    stats = frame_stats(frame, frame_images, windows, info, total)
    write_json(out / "stats" / f"{name}.json", stats)
    return stats


def write_windows_json(
    out_dir: str | os.PathLike,
    windows: Iterable[WindowRecord],
    info: Mapping[str, Any] | None = None,
) -> None:
    """windows.json: every window of every frame, for the timing heatmap and worker timeline."""
    records = sorted(
        (record.to_json() for record in windows), key=lambda r: (r["frame"], r["window"])
    )
    with images.atomic_path(Path(out_dir) / "windows.json") as temporary:
        temporary.write_text(json_with_rows({**dict(info or {}), "windows": records}, "windows"))


def json_with_rows(data: Mapping[str, Any], key: str) -> str:
    """JSON of `data` with the list `data[key]` (its last key) one item per line: readable, and
    encoded by json's C encoder, which `indent=` turns off (5x slower on a 48-frame job)."""
    if list(data)[-1] != key:
        raise ValueError(f"{key!r} must be the last key")
    head = json.dumps({**data, key: []}, allow_nan=False)  # ends with `[]}`
    rows = ",\n".join(json.dumps(item, allow_nan=False) for item in data[key])
    return f"{head[:-2]}\n{rows}\n]}}\n"
