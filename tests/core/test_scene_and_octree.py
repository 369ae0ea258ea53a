"""Octrees are built once, serialize to bytes and load back without rebuilding (seed 2.1.3)."""

from __future__ import annotations

import numpy as np
import psutil

from renderer.render import RenderOptions, render_frame
from renderer.scene import Prototype, Scene

from .scenes import camera, instanced_boxes, triangle_soup


def test_octree_blob_round_trip_renders_identically():
    scene = instanced_boxes()
    built = scene.to_core()
    blob = built.octree_blob()
    loaded = scene.to_core(octrees=blob)
    assert loaded.build_info["build_seconds"] == 0 and loaded.build_info["nodes"] == built.build_info["nodes"]
    cam = camera((4, 5, 14))
    a = render_frame(built, cam, RenderOptions())
    b = render_frame(loaded, cam, RenderOptions())
    assert np.array_equal(a.rgba, b.rgba) and np.array_equal(a.prim_id, b.prim_id)


def test_octree_follows_the_seed_rules():
    pos, idx, mats, colors = triangle_soup(n=20000, size=0.05, spread=4)
    proto = Prototype(pos, idx, mats)
    scene = Scene([proto], np.zeros(1, np.uint32), np.eye(3, 4, dtype=np.float32)[None].copy(), colors,
                  np.zeros(4, bool))
    info = scene.to_core().build_info
    assert info["nodes"] > 100
    # Small primitives go into several children; merged nodes keep leaves reasonably full.
    assert 1.0 < info["refs_per_primitive"] < 3.0
    assert 10 <= info["items_per_leaf"] <= 64


def test_instances_are_not_flattened():
    # 500M triangles: one 15K-triangle prototype placed 33^3 times.
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (15000 * 3, 3)).astype(np.float32)
    proto = Prototype(pos, np.arange(45000, dtype=np.uint32).reshape(-1, 3), np.zeros(15000, np.uint32))
    g = np.stack(np.meshgrid(*[np.arange(33) * 10.0] * 3, indexing="ij"), -1).reshape(-1, 3)
    xf = np.zeros((len(g), 3, 4), np.float32)
    xf[:, :, :3] = np.eye(3)
    xf[:, :, 3] = g
    scene = Scene([proto], np.zeros(len(g), np.uint32), xf, np.ones((1, 3), np.float32), np.zeros(1, bool))
    before = psutil.Process().memory_info().rss
    core = scene.to_core()
    grown = psutil.Process().memory_info().rss - before
    assert core.triangle_count == 15000 * 35937
    assert grown < 200 * 2**20, f"building a 539M-triangle instanced scene took {grown / 2**20:.0f} MiB"


def test_scene_too_tangled_for_bsp_builds_and_tiling_says_why():
    # Large triangles that all cut each other: clipping them into cubes and BSP leaves would
    # multiply the pieces without bound. The build stays small; tiling refuses with the reason.
    import pytest

    from renderer.render import render_window

    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (4000 * 3, 3)).astype(np.float32)
    scene = Scene([Prototype(pos, np.arange(12000, dtype=np.uint32).reshape(-1, 3), np.zeros(4000, np.uint32))],
                  np.zeros(1, np.uint32), np.eye(3, 4, dtype=np.float32)[None].copy(), np.ones((1, 3), np.float32),
                  np.zeros(1, bool))
    before = psutil.Process().memory_info().rss
    core = scene.to_core()
    assert psutil.Process().memory_info().rss - before < 500 * 2**20
    cam = camera((5, 5, 30), (5, 5, 5), w=32, h=32)
    assert (render_window(core, cam, (0, 0, 32, 32), RenderOptions()).prim_id != 0xFFFFFFFF).any()
    with pytest.raises(ValueError, match="too many pieces"):
        render_window(core, cam, (0, 0, 32, 32), RenderOptions(algorithm="tiling", samples=64))
