"""Small scenes for the core's tests, each the smallest that shows its behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.scene import Prototype, Scene, single_mesh_scene


def box_mesh(lo=(-0.5, -0.5, -0.5), hi=(0.5, 0.5, 0.5)):
    """A closed axis-aligned box, counter-clockwise outward faces."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x0, y1, z0], [x1, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x0, y1, z1], [x1, y1, z1]], np.float32)
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], np.uint32)
    return v, f


def triangle_soup(n=600, seed=0, spread=3.0, size=1.0):
    rng = np.random.default_rng(seed)
    centers = rng.uniform(-spread, spread, (n, 1, 3))
    pos = (centers + rng.normal(0, size, (n, 3, 3))).reshape(-1, 3).astype(np.float32)
    idx = np.arange(3 * n, dtype=np.uint32).reshape(-1, 3)
    mats = (np.arange(n) % 4).astype(np.uint32)
    colors = rng.uniform(0.2, 1.0, (4, 3)).astype(np.float32)
    return pos, idx, mats, colors


def instanced_boxes(count=60, seed=1):
    """Boxes placed by rotated, scaled (some mirrored) instances of two prototypes."""
    rng = np.random.default_rng(seed)
    bv, bf = box_mesh()
    sv, sf = box_mesh((-0.2, -1.0, -0.2), (0.2, 1.0, 0.2))
    protos = [Prototype(bv, bf, np.zeros(len(bf), np.uint32)),
              Prototype(sv, sf, np.ones(len(sf), np.uint32))]
    xf = np.zeros((count, 3, 4), np.float32)
    for i in range(count):
        a, b = rng.uniform(0, 2 * np.pi, 2)
        rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
        scale = np.diag(rng.uniform(0.5, 2.0, 3) * (1 if i % 7 else np.array([-1, 1, 1])))
        xf[i, :, :3] = ry @ rz @ scale
        xf[i, :, 3] = rng.uniform(-6, 6, 3)
    return Scene(protos, (np.arange(count) % 2).astype(np.uint32), xf,
                 np.array([[0.9, 0.3, 0.2], [0.2, 0.6, 0.9]], np.float32), np.array([False, False]))


@pytest.fixture
def soup_scene():
    pos, idx, mats, colors = triangle_soup()
    return single_mesh_scene(pos, idx, mats, colors, double_sided=True)


def camera(eye=(0, 0, 10), target=(0, 0, 0), w=160, h=120, **kw):
    return Camera.look_at(eye, target, width=w, height=h, **kw)
