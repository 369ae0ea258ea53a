"""Small generators of glTF and USD files for tests (valid unless a test breaks them on purpose)."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np

CUBE_POSITIONS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5)
                           for z in (-0.5, 0.5)], dtype=np.float32)
CUBE_INDICES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
                        dtype=np.uint32)


def gltf_document(buffer_uri: str | None, *, nodes=None, extra: dict | None = None,
                  positions=CUBE_POSITIONS, indices=CUBE_INDICES) -> tuple[dict, bytes]:
    """A one-cube glTF JSON (buffer 0 at `buffer_uri`) and the bytes its buffer must hold."""
    pos = np.ascontiguousarray(positions, dtype=np.float32).tobytes()
    idx = np.ascontiguousarray(indices, dtype=np.uint32).tobytes()
    blob = pos + idx
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": nodes if nodes is not None else [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(positions), "type": "VEC3"},
            {"bufferView": 1, "componentType": 5125, "count": int(np.size(indices)),
             "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(pos)},
                        {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx)}],
        "buffers": [{"byteLength": len(blob)}],
    }
    if buffer_uri is not None:
        doc["buffers"][0]["uri"] = buffer_uri
    if extra:
        doc.update(extra)
    return doc, blob


def write_gltf(path: Path, buffer_uri: str = "cube.bin", **kwargs) -> Path:
    doc, blob = gltf_document(buffer_uri, **kwargs)
    if buffer_uri == "embed":
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(blob).decode())
    elif all(c not in buffer_uri for c in "/:%"):  # only plain names: never write elsewhere
        (path.parent / buffer_uri).write_bytes(blob)
    path.write_text(json.dumps(doc))
    return path


def write_glb(path: Path, doc: dict, blob: bytes) -> Path:
    from tests.api.bundles import glb

    path.write_bytes(glb(doc, blob))
    return path


USD_CUBE_MESH = """
def Mesh "{name}" {{
    int[] faceVertexCounts = [4, 4, 4, 4, 4, 4]
    int[] faceVertexIndices = [0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3]
    point3f[] points = [(-0.5, -0.5, -0.5), (-0.5, -0.5, 0.5), (-0.5, 0.5, -0.5), (-0.5, 0.5, 0.5), (0.5, -0.5, -0.5), (0.5, -0.5, 0.5), (0.5, 0.5, -0.5), (0.5, 0.5, 0.5)]
    uniform token subdivisionScheme = "none"
    {extra}
}}
"""


def usda(body: str, metadata: str = "") -> str:
    return f"#usda 1.0\n(\n{metadata}\n)\n{body}\n"


def usd_cube(name: str = "cube", extra: str = "") -> str:
    return USD_CUBE_MESH.format(name=name, extra=extra)
