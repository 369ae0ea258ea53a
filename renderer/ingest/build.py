"""Shared by both loaders: assembling a `Scene` under the caps, geometry checks, camera paths.

Loaders hand over prototypes in their own space and instances as 4x4 world matrices (float64);
this module checks counts before allocating, drops what is non-finite with a warning, refuses
indices out of range, and converts world matrices of cameras into camera-path JSON (version 1).
"Finite" is in float32, what the renderer stores: 1e39 is finite in float64 but not there.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import trimesh.transformations as tf

from renderer.ingest.errors import InvalidGeometry, LimitExceeded
from renderer.ingest.limits import IngestLimits
from renderer.scene import Prototype, Scene

DEFAULT_COLOR = (0.8, 0.8, 0.8)
F32_MAX = float(np.finfo(np.float32).max)


def finite32(values) -> np.ndarray:
    """Elementwise: finite once stored as float32 (NaN, inf and |x| > 3.4e38 are not)."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.abs(values) <= F32_MAX


class SceneBuilder:
    def __init__(self, limits: IngestLimits, name: str = ""):
        self.limits = limits
        self.name = name
        self.prototypes: list[Prototype] = []
        self.instance_protos: list[np.ndarray] = []
        self.instance_mats: list[np.ndarray] = []
        self.instances = 0
        self.triangles = 0  # rendered (instances expanded)
        self.stored_triangles = 0
        self.materials: dict[tuple, int] = {}
        self.material_names: list[str] = []
        self.cameras: dict[str, dict] = {}
        self._warnings: Counter[str] = Counter()

    def warn(self, message: str) -> None:
        self._warnings[message] += 1

    def check_prototype_budget(self, triangles: int, what: str) -> None:
        """Called with a mesh's declared size before its arrays are read."""
        if len(self.prototypes) + 1 > self.limits.max_prototypes:
            raise LimitExceeded("prototype count", len(self.prototypes) + 1,
                                self.limits.max_prototypes)
        if self.stored_triangles + triangles > self.limits.max_prototype_triangles:
            raise LimitExceeded(f"stored triangles (at {what})", self.stored_triangles + triangles,
                                self.limits.max_prototype_triangles)

    def material(self, color, double_sided: bool, name: str = "") -> int:
        if not finite32(color[:3]).all():
            shown = ", ".join(f"{float(c):g}" for c in color[:3])
            self.warn(f"material {name or 'unnamed'!r}: colour ({shown}) is not finite, the "
                      "default grey used")
            color = DEFAULT_COLOR
        color = tuple(float(np.float32(c)) for c in color[:3])
        key = (color, bool(double_sided))
        if key not in self.materials:
            self.materials[key] = len(self.materials)
            self.material_names.append(name or f"rgb({color[0]:.3g},{color[1]:.3g},{color[2]:.3g})")
        return self.materials[key]

    def add_prototype(self, positions: np.ndarray, indices: np.ndarray, material_ids: np.ndarray,
                      name: str) -> int | None:
        """Add a checked mesh; returns its index, or None when nothing renderable is left."""
        positions, indices, material_ids = clean_mesh(positions, indices, material_ids, name,
                                                      self.warn)
        if len(indices) == 0:
            self.warn(f"{name}: no renderable triangles, skipped")
            return None
        self.check_prototype_budget(len(indices), name)
        indices, used = compact_vertices(indices, len(positions))
        self.prototypes.append(Prototype(
            positions=np.ascontiguousarray(positions[used], dtype=np.float32),
            indices=np.ascontiguousarray(indices, dtype=np.uint32),
            material_ids=np.ascontiguousarray(material_ids, dtype=np.uint32), name=name))
        self.stored_triangles += len(indices)
        return len(self.prototypes) - 1

    def reserve_instances(self, count: int, what: str) -> None:
        """Check an instance count before its matrices are computed."""
        if self.instances + count > self.limits.max_instances:
            raise LimitExceeded(f"instance count (at {what})", self.instances + count,
                                self.limits.max_instances)

    def add_instances(self, proto: int, world: np.ndarray, what: str) -> None:
        """Place prototype `proto` at each 4x4 (or a (N,4,4) stack of) world matrices."""
        world = np.asarray(world, dtype=np.float64).reshape(-1, 4, 4)
        # The stored 3x4 must be finite in float32, and so must the world coordinates it gives
        # the prototype's vertices (bounded by |M| |p|max + |t|: scales of 1e30 twice, a
        # translation of 1e39, are finite in float64 only).
        reach = np.abs(self.prototypes[proto].positions).max(axis=0, initial=0.0).astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            extent = np.abs(world[:, :3, :3]) @ reach + np.abs(world[:, :3, 3])
        finite = finite32(world[:, :3, :]).all(axis=(1, 2)) & finite32(extent).all(axis=1)
        if not finite.all():
            self.warn(f"{what}: {int((~finite).sum())} instance transform(s) not finite (or "
                      "placing the mesh past the 32-bit float range, 3.4e38), dropped")
            world = world[finite]
        if len(world) == 0:
            return
        self.reserve_instances(len(world), what)
        tris = self.prototypes[proto].triangle_count * len(world)
        if self.triangles + tris > self.limits.max_triangles:
            raise LimitExceeded(f"rendered triangles (at {what})", self.triangles + tris,
                                self.limits.max_triangles)
        self.instances += len(world)
        self.triangles += tris
        self.instance_protos.append(np.full(len(world), proto, dtype=np.uint32))
        self.instance_mats.append(world[:, :3, :].astype(np.float32))

    def add_camera(self, name: str, path: dict) -> None:
        """Keep a scene camera as camera-path JSON, if it validates against the schema."""
        from renderer.camera_path import CameraPathError, parse_camera_path

        first = path["frames"][0]
        if first < 0:  # the schema numbers frames from 0
            path = camera_path(path["cameras"][-first:], path["fps"], 0)
            self.warn(f"camera {name!r}: {-first} frame(s) before frame 0 dropped")
            if not path["cameras"]:
                return
        try:
            parse_camera_path(path)
        except CameraPathError as exc:
            self.warn(f"camera {name!r} skipped: {exc.errors[0][0]}: {exc.errors[0][1]}")
            return
        base, n = name, 2
        while name in self.cameras:
            name, n = f"{base}#{n}", n + 1
        self.cameras[name] = path

    def build(self) -> Scene:
        if not self.materials:
            self.material(DEFAULT_COLOR, False, "default")
        colors = np.array([k[0] for k in self.materials], dtype=np.float32).reshape(-1, 3)
        double = np.array([k[1] for k in self.materials], dtype=bool)
        protos = (np.concatenate(self.instance_protos) if self.instance_protos
                  else np.zeros(0, dtype=np.uint32))
        mats = (np.concatenate(self.instance_mats) if self.instance_mats
                else np.zeros((0, 3, 4), dtype=np.float32))
        warnings = [m if c == 1 else f"{m} (x{c})" for m, c in self._warnings.items()]
        if len(protos) == 0 or not any(p.triangle_count for p in self.prototypes):
            # Every frame would be the background: say so now, not after a farm rendered it.
            why = "; ".join(warnings[:5]) or "nothing in it places a mesh with triangles in the scene"
            raise InvalidGeometry(f"the scene has no renderable triangles ({why})")
        return Scene(prototypes=self.prototypes, instance_prototypes=protos,
                     instance_transforms=np.ascontiguousarray(mats), material_colors=colors,
                     material_double_sided=double, material_names=self.material_names,
                     cameras=self.cameras, warnings=warnings, name=self.name)


def clean_mesh(positions, indices, material_ids, name: str, warn):
    """Refuse out-of-range indices; drop degenerate-by-construction and non-finite triangles."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    indices = np.asarray(indices).reshape(-1, 3)
    material_ids = np.asarray(material_ids, dtype=np.uint32).reshape(-1)
    if indices.size and (indices.min() < 0 or indices.max() >= len(positions)):
        bad = indices[(indices < 0) | (indices >= len(positions))]
        raise InvalidGeometry(
            f"{name}: vertex index {int(bad.flat[0])} is out of range ({len(positions)} vertices, "
            f"{bad.size} bad indices); the file is corrupt: re-export it")
    indices = indices.astype(np.int64)
    finite = finite32(positions).all(axis=1)
    if not finite.all():
        keep = finite[indices].all(axis=1)
        warn(f"{name}: {int((~finite).sum())} non-finite vertices (NaN, infinite or past the "
             f"32-bit float range); {int((~keep).sum())} triangles using them dropped")
        indices, material_ids = indices[keep], material_ids[keep]
    return positions, indices, material_ids


def compact_vertices(indices: np.ndarray, vertex_count: int):
    """Indices renumbered over the vertices they use, and which vertices those are."""
    used = np.zeros(vertex_count, dtype=bool)
    used[indices.reshape(-1)] = True
    if used.all():
        return indices, slice(None)
    remap = np.cumsum(used) - 1
    return remap[indices], used


def fan_triangulate(counts: np.ndarray, flat: np.ndarray, name: str, warn):
    """Triangles (T,3) and their face index from polygons given as counts + flat vertex indices."""
    counts = np.asarray(counts, dtype=np.int64)
    flat = np.asarray(flat, dtype=np.int64)
    if (counts < 0).any():
        face = int(np.argmax(counts < 0))
        raise InvalidGeometry(f"{name}: face {face} has a negative vertex count "
                              f"({int(counts[face])}); the file is corrupt")
    if counts.sum() != len(flat):
        raise InvalidGeometry(f"{name}: face vertex counts add up to {int(counts.sum())} but there "
                              f"are {len(flat)} face vertex indices; the file is corrupt")
    small = counts < 3
    if small.any():
        warn(f"{name}: {int(small.sum())} faces with fewer than 3 vertices skipped")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    tri_per_face = np.maximum(counts - 2, 0)
    face = np.repeat(np.arange(len(counts)), tri_per_face)
    k = np.arange(int(tri_per_face.sum())) - np.repeat(np.cumsum(tri_per_face) - tri_per_face,
                                                        tri_per_face)
    s = starts[face]
    tris = np.stack([flat[s], flat[s + k + 1], flat[s + k + 2]], axis=1) if len(face) else \
        np.zeros((0, 3), dtype=np.int64)
    return tris, face


def camera_orientable(world: np.ndarray) -> bool:
    """Whether a camera's 4x4 world matrix has a view direction: finite, and its 3x3 part not
    singular (a zero rotation quaternion or scale leaves none)."""
    m = np.asarray(world, dtype=np.float64)
    if not np.isfinite(m).all():
        return False
    s = np.linalg.svd(m[:3, :3], compute_uv=False)
    return bool(s[-1] > 1e-9 * s[0])


def camera_frame(world: np.ndarray, fov_y: float, near: float, far: float) -> dict:
    """One explicit camera of a camera path from a camera's 4x4 world matrix (scale removed)."""
    m = np.asarray(world, dtype=np.float64)
    u, _, vt = np.linalg.svd(m[:3, :3])
    rot = u @ vt  # nearest rotation: strips scale and shear
    if np.linalg.det(rot) < 0:
        rot = -rot
    r4 = np.eye(4)
    r4[:3, :3] = rot
    w, x, y, z = tf.quaternion_from_matrix(r4)
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return {"position": [float(v) for v in m[:3, 3]], "rotation": [float(x), float(y), float(z),
                                                                    float(w)],
            "fov_y": float(fov_y), "near": float(near), "far": float(far)}


def camera_path(frames: list[dict], fps: float, first_frame: int) -> dict:
    """Camera-path JSON (schema version 1) with one explicit camera per frame."""
    return {"version": 1, "fps": float(fps), "frames": [int(first_frame),
                                                        int(first_frame) + len(frames) - 1],
            "cameras": frames}
