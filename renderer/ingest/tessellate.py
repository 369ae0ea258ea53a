"""Implicit USD gprims (Cube, Sphere, Cylinder, Cone, Capsule, Plane) as triangle meshes.

Shapes come from trimesh.creation (built along +Z, centered) and are turned to the gprim's axis.
"""

from __future__ import annotations

import numpy as np
import trimesh

SEGMENTS = 32  # around the axis; enough for a silhouette at film resolution of a small prop

# Cyclic permutations taking +Z to the named axis (determinant +1, so winding is kept).
_TO_AXIS = {"Z": np.eye(3), "X": np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float),
            "Y": np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float)}


def gprim_mesh(kind: str, size: float = 2.0, radius: float = 1.0, height: float = 2.0,
               axis: str = "Z", width: float = 2.0, length: float = 2.0):
    """(positions (V,3) float64, indices (T,3) int64) of a gprim with USD's parameters."""
    if kind == "Cube":
        mesh = trimesh.creation.box(extents=[size, size, size])
    elif kind == "Sphere":
        mesh = trimesh.creation.uv_sphere(radius=radius, count=[SEGMENTS // 2, SEGMENTS])
    elif kind == "Cylinder":
        mesh = trimesh.creation.cylinder(radius=radius, height=height, sections=SEGMENTS)
    elif kind == "Cone":  # trimesh's cone sits on z=0; USD's is centered with its apex at +axis
        mesh = trimesh.creation.cone(radius=radius, height=height, sections=SEGMENTS)
        mesh.apply_translation([0.0, 0.0, -height / 2.0])
    elif kind == "Capsule":  # both measure `height` between the hemisphere centers
        mesh = trimesh.creation.capsule(height=height, radius=radius,
                                        count=[SEGMENTS, SEGMENTS])
    elif kind == "Plane":
        w, h = width / 2.0, length / 2.0
        positions = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], float)
        return positions @ _TO_AXIS[axis].T, np.array([[0, 1, 2], [0, 2, 3]])
    else:
        raise ValueError(kind)
    positions = np.asarray(mesh.vertices, dtype=np.float64)
    if kind != "Cube":
        positions = positions @ _TO_AXIS[axis].T
    return positions, np.asarray(mesh.faces, dtype=np.int64)
