"""bench/office.py: prints the module's make-up and the block's totals, writes what it is asked."""

import json
import subprocess
import sys
from pathlib import Path

from renderer.camera_path import parse_camera_path
from renderer.scenes import load_scene_spec
from renderer.scenes.office import build_office_module

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "office.py"


def test_bench_script_reports_and_writes(tmp_path, module):
    npz, cam, walk = tmp_path / "flat.npz", tmp_path / "corridor.json", tmp_path / "walk.json"
    out = subprocess.run([sys.executable, str(SCRIPT), "-n", "2", "--npz", str(npz), "--camera",
                          str(cam), "--walkthrough", str(walk), "--frames", "12"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    assert f"{module.triangle_count} triangles" in out
    assert f"office:2: 8 instances, {8 * module.triangle_count:,} triangles" in out
    for kind, (_, tris) in build_office_module().part_breakdown().items():
        assert any(line.split()[:1] == [kind] and line.split()[-1] == str(tris)
                   for line in out.splitlines()), kind
    assert load_scene_spec(str(npz)).triangle_count == 8 * module.triangle_count
    assert list(parse_camera_path(json.loads(cam.read_text())).frame_range()) == [0]
    assert len(parse_camera_path(json.loads(walk.read_text())).frame_range()) == 12
