"""A small asset library on disk: a glTF whose buffer lives in a sibling folder, lib/."""

from __future__ import annotations

import json

import numpy as np

TRIANGLE = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], dtype=np.float32)


def library_scene(root, buffer_uri: str = "../lib/tri.bin"):
    """`root/scenes/tri.gltf`, one triangle whose buffer is `root/lib/tri.bin` (and, for a
    self-contained copy, `root/scenes/tri.bin` too); `buffer_uri` is the glTF's reference."""
    (root / "lib").mkdir(parents=True)
    (root / "scenes").mkdir()
    for folder in ("lib", "scenes"):
        (root / folder / "tri.bin").write_bytes(TRIANGLE.tobytes())
    gltf = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                       "min": [-1, -1, 0], "max": [1, 1, 0]}],
        "bufferViews": [{"buffer": 0, "byteLength": TRIANGLE.nbytes}],
        "buffers": [{"uri": buffer_uri, "byteLength": TRIANGLE.nbytes}],
    }
    scene = root / "scenes" / "tri.gltf"
    scene.write_text(json.dumps(gltf))
    return scene
