"""Tiny scene bundles made by the tests: a cube glTF (binary or JSON) with a camera, and hostile
variants. Generated here, so no third-party asset (or license) is involved."""

from __future__ import annotations

import io
import json
import struct
import zipfile

import numpy as np

CUBE_INDICES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
                        dtype=np.uint32)


def cube_document(size: float = 1.0, camera: bool = True, uri: str | None = None
                  ) -> tuple[dict, bytes]:
    h = size / 2
    pos = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], np.float32)
    blob = pos.tobytes() + CUBE_INDICES.tobytes()
    nodes = [{"mesh": 0, "name": "cube"}]
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes,
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3",
             "min": [-h, -h, -h], "max": [h, h, h]},
            {"bufferView": 1, "componentType": 5125, "count": 36, "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": pos.nbytes},
                        {"buffer": 0, "byteOffset": pos.nbytes, "byteLength": CUBE_INDICES.nbytes}],
        "buffers": [{"byteLength": len(blob), **({"uri": uri} if uri else {})}],
    }
    if camera:
        doc["cameras"] = [{"type": "perspective", "perspective": {
            "yfov": 0.8, "znear": 0.1, "zfar": 100.0, "aspectRatio": 1.0}}]
        nodes.append({"camera": 0, "name": "Cam", "translation": [0.4, 0.6, 3.0]})
        doc["scenes"][0]["nodes"].append(1)
    return doc, blob


def glb(doc: dict, blob: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\x00" * (-len(blob) % 4)
    body = (struct.pack("<II", len(text), 0x4E4F534A) + text
            + struct.pack("<II", len(blob), 0x004E4942) + blob)
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def cube_glb(size: float = 1.0, camera: bool = True) -> bytes:
    return glb(*cube_document(size, camera))


def zip_of(entries: dict[str, bytes], symlinks: dict[str, str] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
        for name, target in (symlinks or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = (0o120777 << 16)
            zf.writestr(info, target)
    return buf.getvalue()


def escaping_gltf() -> bytes:
    """A .gltf whose buffer points outside the bundle."""
    doc, _ = cube_document(uri="../../../../etc/passwd")
    return json.dumps(doc).encode()


def index_out_of_range_glb() -> bytes:
    doc, blob = cube_document()
    bad = np.frombuffer(blob, np.uint8).copy()
    idx = np.frombuffer(bad[96:], np.uint32).copy()
    idx[5] = 1000
    return glb(doc, bad[:96].tobytes() + idx.tobytes())
