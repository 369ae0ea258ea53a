"""The examples of docs/camera-paths.md are valid paths that mean what the page says."""

from __future__ import annotations

import json
import re
from pathlib import Path

from renderer.camera_path import parse_camera_path

PAGE = Path(__file__).resolve().parents[2] / "docs" / "camera-paths.md"


def test_every_example_on_the_page_parses():
    blocks = re.findall(r"```json\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)
    assert len(blocks) == 3
    keyed, per_frame, named = (parse_camera_path(json.loads(b)) for b in blocks)
    assert keyed.frame_range() == range(48) and keyed.interpolation == "catmull-rom"
    assert per_frame.frame_range() == range(10, 12)
    assert named.scene_camera == "/World/main_cam" and named.fps == 12
