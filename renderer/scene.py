"""The scene as plain arrays: what loaders produce, what scene packs store, what the core renders.

Nothing here parses files or talks to storage. Instancing is first class: a prototype is stored
once and placed by any number of instances; nothing flattens instances into one mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Prototype:
    """A triangle mesh in its own coordinates (meters, +Y up after ingest)."""

    positions: np.ndarray  # (V, 3) float32
    indices: np.ndarray  # (T, 3) uint32, counter-clockwise front faces (right-handed)
    material_ids: np.ndarray  # (T,) uint32 into Scene.material_colors
    name: str = ""

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])


@dataclass
class Scene:
    """Prototypes placed by instances, with materials and the cameras found in the source."""

    prototypes: list[Prototype]
    instance_prototypes: np.ndarray  # (N,) uint32
    instance_transforms: np.ndarray  # (N, 3, 4) float32: world = M[:, :3] @ p + M[:, 3]
    material_colors: np.ndarray  # (M, 3) float32 linear RGB base color
    material_double_sided: np.ndarray  # (M,) bool: no back-face culling for these triangles
    material_names: list[str] = field(default_factory=list)
    # Camera paths found in the scene, by name (USD prim path, glTF camera/node name).
    cameras: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    name: str = ""
    # The core's built octrees (`octree_blob()`), when the scene came from a scene pack.
    octrees: np.ndarray | None = field(default=None, repr=False)

    @property
    def triangle_count(self) -> int:
        """Triangles as rendered: every instance counts its prototype's triangles."""
        counts = np.array([p.triangle_count for p in self.prototypes], dtype=np.int64)
        if len(self.instance_prototypes) == 0:
            return 0
        return int(counts[self.instance_prototypes.astype(np.int64)].sum())

    @property
    def instance_count(self) -> int:
        return int(self.instance_prototypes.shape[0])

    def bounds(self) -> np.ndarray:
        """World-space axis-aligned bounds as [[min xyz], [max xyz]] (zeros for an empty scene)."""
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for proto_index, proto in enumerate(self.prototypes):
            if len(proto.positions) == 0:
                continue
            pmin, pmax = proto.positions.min(axis=0), proto.positions.max(axis=0)
            corners = np.array(
                [[x, y, z] for x in (pmin[0], pmax[0]) for y in (pmin[1], pmax[1])
                 for z in (pmin[2], pmax[2])], dtype=np.float64)
            xforms = self.instance_transforms[self.instance_prototypes == proto_index]
            if len(xforms) == 0:
                continue
            world = np.einsum("nij,kj->nki", xforms[:, :, :3].astype(np.float64), corners)
            world += xforms[:, None, :, 3]
            lo = np.minimum(lo, world.reshape(-1, 3).min(axis=0))
            hi = np.maximum(hi, world.reshape(-1, 3).max(axis=0))
        if not np.isfinite(lo).all():
            return np.zeros((2, 3))
        return np.stack([lo, hi])

    def to_core(self, octrees: np.ndarray | None = None):
        """The compiled scene. `octrees` is a blob from `octree_blob()` (no rebuild) or None."""
        from renderer import _core

        if octrees is None:
            octrees = self.octrees

        return _core.Scene(
            prototypes=[(p.positions, p.indices, p.material_ids) for p in self.prototypes],
            instance_prototypes=self.instance_prototypes,
            instance_transforms=self.instance_transforms,
            material_colors=self.material_colors,
            material_double_sided=self.material_double_sided.astype(np.uint8),
            octrees=octrees,
        )


def _ids32(values, what: str, count: int | None = None, of: str = "") -> np.ndarray:
    """Integer ids as uint32, refusing what the cast would wrap (2^32 to 0, -1 to 4294967295)
    or truncate, and, given `count` (what they index, named by `of`), ids past it: `hiviz
    inspect` then refuses what a render would (the core's Scene.validate checks again)."""
    values = np.asarray(values)
    if values.size and not np.issubdtype(values.dtype, np.integer):
        raise ValueError(f"{what} must be integers, got {values.dtype}")
    top = 2**32 if count is None else min(count, 2**32)
    if values.size and (int(values.min()) < 0 or int(values.max()) >= top):
        bad = int(values.min()) if int(values.min()) < 0 else int(values.max())
        shown = f"lie in 0..{count - 1} ({of})" if count is not None else "be 0 or more"
        raise ValueError(f"{what} must {shown}, got {bad}")
    return np.ascontiguousarray(values, dtype=np.uint32)


def single_mesh_scene(positions, indices, material_ids=None, colors=None, double_sided=False,
                      name: str = "") -> Scene:
    """A scene of one mesh placed once at the origin (tests, `.npz` files)."""
    positions = np.asarray(positions)
    if positions.dtype == bool or not (np.issubdtype(positions.dtype, np.floating)
                                       or np.issubdtype(positions.dtype, np.integer)):
        raise ValueError(f"positions must be real numbers, got {positions.dtype}")
    positions = np.ascontiguousarray(positions, dtype=np.float32).reshape(-1, 3)
    indices = _ids32(indices, "indices", len(positions), "the vertices").reshape(-1, 3)
    if colors is None:
        colors = np.array([[0.8, 0.8, 0.8]], dtype=np.float32)
    colors = np.ascontiguousarray(colors, dtype=np.float32).reshape(-1, 3)
    if material_ids is None:
        material_ids = np.zeros(len(indices), dtype=np.uint32)
    material_ids = _ids32(material_ids, "material_ids", len(colors), "the colors")
    return Scene(
        prototypes=[Prototype(positions, indices, material_ids, name=name)],
        instance_prototypes=np.zeros(1, dtype=np.uint32),
        instance_transforms=np.eye(3, 4, dtype=np.float32)[None].copy(),
        material_colors=colors,
        material_double_sided=np.full(len(colors), bool(double_sided)),
        name=name,
    )
