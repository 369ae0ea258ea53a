"""Scene packs: one versioned, memory-mappable file holding a scene and its built octrees.

Layout (little-endian):

    bytes 0..8    magic b"HIVIZPK\\0"
    bytes 8..12   uint32 format version (PACK_FORMAT_VERSION)
    bytes 12..16  uint32 reserved (0)
    bytes 16..24  uint64 header length H
    bytes 32..32+H  UTF-8 JSON header: array table, names, cameras, warnings, counts
    then arrays, each starting at a multiple of ALIGN bytes

The version sits before the JSON so that a reader refuses a pack of another version without
interpreting anything else. Prototypes are concatenated (positions, indices, material ids) with
offset tables, so a pack of a million prototypes still has a small header. `open_pack` maps the
file read-only once and hands out numpy views into it: nothing is copied or parsed, pages are
read when touched, and every process mapping the same pack shares them in the page cache.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from renderer.scene import Prototype, Scene

PACK_MAGIC = b"HIVIZPK\x00"
PACK_SUFFIXES = (".hvpack", ".pack")  # what a scene pack is named (the farm's caches: .hvpack)
PACK_FORMAT_VERSION = 1
ALIGN = 64
_PREFIX = struct.Struct("<8sIIQQ")  # magic, version, reserved, header length, reserved


class PackFormatError(ValueError):
    """The file is not a scene pack this version of hiviz can read."""


def core_structures(core_scene) -> np.ndarray:
    """All the core builds for a scene, for a pack: the octrees and tiling's octrees of BSP
    trees (which the core otherwise builds on a first tiling render), so that no render from the
    pack, in whatever process maps it, builds anything again."""
    core_scene.tiling_info  # noqa: B018 (builds them)
    return core_scene.octree_blob()


def write_pack(scene: Scene, path: str | os.PathLike, octree_blob: np.ndarray | None = None,
               extra: dict[str, Any] | None = None) -> Path:
    """Write `scene` (and the core's octree blob, if built) to `path` atomically."""
    path = Path(path)
    protos = scene.prototypes
    vcounts = np.array([len(p.positions) for p in protos], dtype=np.uint64)
    tcounts = np.array([p.triangle_count for p in protos], dtype=np.uint64)
    arrays = {
        "positions": _concat([p.positions for p in protos], (0, 3), np.float32),
        "indices": _concat([p.indices for p in protos], (0, 3), np.uint32),
        "material_ids": _concat([p.material_ids for p in protos], (0,), np.uint32),
        "vertex_offsets": np.concatenate([[0], np.cumsum(vcounts)]).astype(np.uint64),
        "triangle_offsets": np.concatenate([[0], np.cumsum(tcounts)]).astype(np.uint64),
        "instance_prototypes": np.ascontiguousarray(scene.instance_prototypes, dtype=np.uint32),
        "instance_transforms": np.ascontiguousarray(scene.instance_transforms,
                                                    dtype=np.float32).reshape(-1, 3, 4),
        "material_colors": np.ascontiguousarray(scene.material_colors,
                                                dtype=np.float32).reshape(-1, 3),
        "material_double_sided": np.ascontiguousarray(scene.material_double_sided,
                                                      dtype=np.uint8),
        "bounds": np.ascontiguousarray(scene.bounds(), dtype=np.float64),
        "octree": (np.zeros(0, np.uint8) if octree_blob is None
                   else np.ascontiguousarray(octree_blob, dtype=np.uint8).reshape(-1)),
    }
    header: dict[str, Any] = {
        "format_version": PACK_FORMAT_VERSION,
        "name": scene.name,
        "prototype_names": [p.name for p in protos],
        "material_names": list(scene.material_names),
        "cameras": scene.cameras,
        "warnings": list(scene.warnings),
        "counts": {"triangles": scene.triangle_count, "instances": scene.instance_count,
                   "prototypes": len(protos), "stored_triangles": int(tcounts.sum()),
                   "materials": len(scene.material_colors)},
        "bounds": arrays["bounds"].tolist(),
        "has_octrees": octree_blob is not None and len(arrays["octree"]) > 0,
        **(extra or {}),
    }
    # The table's offsets depend on the header's length, which depends on the offsets' digits:
    # reserve room by laying out with a generous header size, then pad the header to it.
    table: dict[str, dict] = {}
    header["arrays"] = table
    reserve = _align(_PREFIX.size + len(json.dumps(header)) + 96 * len(arrays) + 256)
    offset = reserve
    for name, arr in arrays.items():
        table[name] = {"offset": offset, "dtype": arr.dtype.str, "shape": list(arr.shape)}
        offset = _align(offset + arr.nbytes)
    blob = json.dumps(header, separators=(",", ":")).encode()
    if _PREFIX.size + len(blob) > reserve:
        raise AssertionError("pack header outgrew its reserved space")
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(_PREFIX.pack(PACK_MAGIC, PACK_FORMAT_VERSION, 0, len(blob), 0))
            f.write(blob)
            for name, arr in arrays.items():
                f.seek(table[name]["offset"])
                f.write(memoryview(arr).cast("B") if arr.nbytes else b"")
            f.truncate(max(offset, f.tell()))
        os.replace(tmp, path)
    except BaseException:  # a full disk, a folder at `path`: no half-written pack left beside it
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_pack_header(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON header of a pack (names, counts, cameras, warnings) without mapping its arrays."""
    with open(path, "rb") as f:
        prefix = f.read(_PREFIX.size)
        length = _check_prefix(prefix, Path(path))
        return json.loads(f.read(length))


def open_pack(path: str | os.PathLike) -> tuple[Scene, np.ndarray]:
    """Map a pack read-only: (scene whose arrays are views into the file, octree blob view)."""
    path = Path(path)
    with open(path, "rb") as f:
        mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    length = _check_prefix(mapped[:_PREFIX.size], path)
    header = json.loads(mapped[_PREFIX.size:_PREFIX.size + length])
    buffer = np.frombuffer(mapped, dtype=np.uint8)  # read-only, shares the mapping

    def view(name: str) -> np.ndarray:
        entry = header["arrays"][name]
        dtype = np.dtype(entry["dtype"])
        count = int(np.prod(entry["shape"], dtype=np.int64))
        start = entry["offset"]
        if start + count * dtype.itemsize > len(buffer):
            raise PackFormatError(f"{path.name}: array {name} runs past the end of the file; "
                                  "the pack is truncated: ingest the bundle again")
        return buffer[start:start + count * dtype.itemsize].view(dtype).reshape(entry["shape"])

    positions, indices, material_ids = view("positions"), view("indices"), view("material_ids")
    voff, toff = view("vertex_offsets"), view("triangle_offsets")
    names = header["prototype_names"]
    prototypes = [Prototype(positions=positions[voff[i]:voff[i + 1]],
                            indices=indices[toff[i]:toff[i + 1]],
                            material_ids=material_ids[toff[i]:toff[i + 1]], name=names[i])
                  for i in range(len(names))]
    scene = Scene(prototypes=prototypes, instance_prototypes=view("instance_prototypes"),
                  instance_transforms=view("instance_transforms"),
                  material_colors=view("material_colors"),
                  material_double_sided=view("material_double_sided").view(bool),
                  material_names=header["material_names"], cameras=header["cameras"],
                  warnings=header["warnings"], name=header["name"])
    return scene, view("octree")


def _check_prefix(prefix: bytes, path: Path) -> int:
    if len(prefix) < _PREFIX.size or not prefix.startswith(PACK_MAGIC):
        raise PackFormatError(f"{path.name} is not a hiviz scene pack (bad magic bytes)")
    _, version, _, length, _ = _PREFIX.unpack(prefix)
    if version != PACK_FORMAT_VERSION:
        age = "an older" if version < PACK_FORMAT_VERSION else "a newer"
        raise PackFormatError(
            f"{path.name} is scene pack format version {version}, written by {age} hiviz; this "
            f"hiviz reads version {PACK_FORMAT_VERSION} only. Ingest the original bundle again "
            "(`hiviz ingest BUNDLE -o scene.pack`)" + (" or upgrade hiviz" if version >
                                                       PACK_FORMAT_VERSION else ""))
    return length


def _align(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


def _concat(parts: list[np.ndarray], empty_shape: tuple, dtype) -> np.ndarray:
    if not parts:
        return np.zeros(empty_shape, dtype=dtype)
    return np.ascontiguousarray(np.concatenate([np.asarray(p, dtype=dtype) for p in parts]))
