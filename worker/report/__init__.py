"""A finished job's report.html: the dashboard's job page as one standalone file.

The figures (`worker.report.figures`) and the job page's templates (`templates/`, `static/`)
are the dashboard's own: the API imports them from here, so the local `hiviz render`, the farm
and the browser show the same page (the dashboard's other pages are in api/app/templates; the
base template carries the dashboard's navigation for the live page, and leaves it out of the
standalone report). A report links the job's files relative to its folder (`frames/NNNN.png`, ...).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from worker.report.figures import render_report


def write_report(path: str | Path, windows_json: str | Path, stats: Sequence[dict],
                 job: dict[str, Any], frames: Sequence[int]) -> None:
    """Write report.html from the job record, its windows.json and the frames' stats."""
    windows = json.loads(Path(windows_json).read_text(encoding="utf-8"))
    html = render_report(job, windows, stats, frames=list(frames))
    Path(path).write_text(html, encoding="utf-8")
