"""The finest level's exact masks come from vector compares where the CPU has AVX-512 or AVX2
(renderer/core/src/cell_masks.h), else from the tables and a sample-by-sample settle. Every path
must give the same images, bit for bit: each runs in a fresh interpreter (the choice is made once
per process, from the CPU and HIVIZ_CELL_MASKS), and their arrays' digests are compared."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

RENDER = """
    import hashlib, json
    import numpy as np
    from renderer import _core
    from renderer.camera import Camera
    from renderer.render import RenderOptions, render_frame
    from renderer.scene import single_mesh_scene
    from renderer.camera_path import camera_at, parse_camera_path
    from renderer.scenes.office import corridor_camera, office_scene

    rng = np.random.default_rng(11)
    tris = rng.uniform(-1.5, 1.5, (300, 1, 3)) + rng.normal(0, 0.5, (300, 3, 3))
    crossing = single_mesh_scene(tris.reshape(-1, 3).astype(np.float32), np.arange(900, dtype=np.uint32).reshape(-1, 3),
                                 rng.integers(0, 6, 300).astype(np.uint32),
                                 rng.uniform(0.15, 1.0, (6, 3)).astype(np.float32), double_sided=True).to_core()
    office = office_scene(2).to_core()
    corridor = camera_at(parse_camera_path(corridor_camera(2)), 0, 160, 120)
    cams = {"crossing": (crossing, Camera.look_at((0.3, 0.2, 4), (0, 0, 0), width=150, height=110)),
            "office": (office, corridor)}
    digests = {}
    for name, (core, cam) in cams.items():
        for samples, filt in ((64, "box"), (64, "cosine"), (1, "box")):
            for exact in (True, False):
                r = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=samples, filter=filt,
                                                           exact_masks=exact), window=48)
                h = hashlib.sha256()
                for a in (r.rgba, r.z, r.prim_id, r.instance_id, *(r.work[k] for k in sorted(r.work))):
                    h.update(np.ascontiguousarray(a).tobytes())
                digests[f"{name} {samples} {filt} exact={exact}"] = (h.hexdigest(), float(r.rgba[..., 3].sum()))
    print(json.dumps({"path": _core.cell_masks(), "digests": digests}))
"""


def render_with(choice: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "HIVIZ_CELL_MASKS"}
    if choice:
        env["HIVIZ_CELL_MASKS"] = choice
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(RENDER)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def cpu_flags() -> set[str]:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def test_vector_and_table_masks_give_the_same_images_bit_for_bit():
    flags = cpu_flags()
    best, avx2, table = render_with(None), render_with("avx2"), render_with("table")
    # The fastest path this CPU has is the one chosen, and each forced one is taken.
    expected = "avx512" if "avx512f" in flags else ("avx2" if {"avx2", "fma"} <= flags else "table")
    assert best["path"] == expected
    assert avx2["path"] == ("avx2" if {"avx2", "fma"} <= flags else "table")
    assert table["path"] == "table"
    for name, (digest, coverage) in table["digests"].items():
        assert coverage > 100, f"{name}: the frame shows almost nothing"
        assert best["digests"][name][0] == digest, f"{name}: {best['path']} differs from the tables"
        assert avx2["digests"][name][0] == digest, f"{name}: {avx2['path']} differs from the tables"
