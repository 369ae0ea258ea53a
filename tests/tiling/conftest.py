"""Small scenes for the tiling algorithm, built in code (no fixtures on disk)."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.scene import Prototype, Scene, single_mesh_scene


def icosphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere of outward counter-clockwise triangles."""
    t = (1 + 5 ** 0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int, cache: dict[tuple[int, int], int] = cache) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        f = [g for a, b, c in f for g in ([a, mid(a, b), mid(c, a)], [b, mid(b, c), mid(a, b)],
                                          [c, mid(c, a), mid(b, c)],
                                          [mid(a, b), mid(b, c), mid(c, a)])]
    return np.array(verts, np.float32), np.array(f, np.uint32)


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box of 12 outward counter-clockwise triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(hi if (i >> a) & 1 else lo)[a] for a in range(3)] for i in range(8)],
                       np.float32)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    tris = [[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads]
    return corners, np.array(tris, np.uint32)


@pytest.fixture(scope="session")
def crossing_scene() -> Scene:
    """Interpenetrating triangles at many depths and a sphere: BSP cuts, shared edges, slivers."""
    rng = np.random.default_rng(7)
    pos, idx, mats = [], [], []
    for k in range(40):
        c = rng.uniform([-1.2, -1.0, -1.5], [1.2, 1.0, 1.5])
        tri = c + rng.normal(0, 0.6, (3, 3))
        idx.append([len(pos), len(pos) + 1, len(pos) + 2])
        pos.extend(tri)
        mats.append(k % 6)
    sv, sf = icosphere(2)
    base = len(pos)
    pos.extend(sv * 0.7 + np.array([0.3, 0.1, 0.2]))
    idx.extend((sf + base).tolist())
    mats.extend([6] * len(sf))
    colors = rng.uniform(0.15, 1.0, (7, 3)).astype(np.float32)
    # The random triangles are seen from both sides.
    return single_mesh_scene(np.array(pos, np.float32), np.array(idx, np.uint32),
                             np.array(mats, np.uint32), colors, double_sided=True)


@pytest.fixture(scope="session")
def instanced_scene() -> Scene:
    """Spheres and boxes by instancing: separated ones and two that overlap (a conflict group)."""
    sv, sf = icosphere(2)
    bv, bf = box_mesh([-0.5, -0.5, -0.5], [0.5, 0.5, 0.5])
    protos = [Prototype(sv, sf, np.zeros(len(sf), np.uint32)),
              Prototype(bv, bf, np.ones(len(bf), np.uint32))]
    places = [(0, (-1.6, 0, 0)), (1, (1.6, 0.3, -0.5)), (0, (0, 0, -3)),
              (1, (0.25, -0.2, 0.6)), (0, (0.55, 0.1, 0.7)),  # these two interpenetrate
              (1, (-0.8, 1.2, -1.5))]
    xf = np.zeros((len(places), 3, 4), np.float32)
    for i, (_, t) in enumerate(places):
        xf[i, :, :3] = np.eye(3) * (0.8 if i != 2 else 1.5)
        xf[i, :, 3] = t
    # A rotation on one box, so its faces are not axis aligned on screen.
    a = 0.6
    xf[1, :, :3] = 0.8 * np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return Scene(prototypes=protos, instance_prototypes=np.array([p for p, _ in places], np.uint32),
                 instance_transforms=xf,
                 material_colors=np.array([[0.9, 0.4, 0.2], [0.2, 0.6, 0.9]], np.float32),
                 material_double_sided=np.zeros(2, bool))


@pytest.fixture(scope="session")
def camera() -> Camera:
    return Camera.look_at((0.4, 0.7, 4.5), (0, 0, 0), fov_y=55, near=0.1, far=100,
                          width=120, height=90)
