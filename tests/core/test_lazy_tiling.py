"""Tiling's octrees of BSP trees are built on a first tiling render, not with the scene: a
zbuffer or hzb user of a large flat mesh never pays for them. Packs carry them once built."""

from __future__ import annotations

import numpy as np

from renderer.pack import core_structures
from renderer.render import RenderOptions, render_frame

from .scenes import camera, instanced_boxes

TILING = RenderOptions(algorithm="tiling", samples=64)


def _same(a, b) -> None:
    assert np.array_equal(a.rgba, b.rgba)
    assert np.array_equal(a.prim_id, b.prim_id) and np.array_equal(a.instance_id, b.instance_id)


def test_hzb_never_builds_tiling_structures_and_a_tiling_render_does():
    core = instanced_boxes().to_core()
    cam = camera((4, 5, 14))
    render_frame(core, cam, RenderOptions(algorithm="hzb"))
    render_frame(core, cam, RenderOptions(algorithm="zbuffer"))
    assert not core.tiling_built
    render_frame(core, cam, TILING)
    assert core.tiling_built


def test_blobs_with_and_without_tiling_load_and_tile_identically():
    scene = instanced_boxes()
    cam = camera((4, 5, 14))
    plain = scene.to_core()
    without = plain.octree_blob()  # octrees only: tiling was never asked for
    full = core_structures(scene.to_core())
    assert len(full) > len(without)
    from_plain = scene.to_core(octrees=without)
    from_full = scene.to_core(octrees=full)
    assert not from_plain.tiling_built and from_full.tiling_built
    reference = render_frame(plain, cam, TILING)
    _same(render_frame(from_plain, cam, TILING), reference)
    _same(render_frame(from_full, cam, TILING), reference)
    assert from_plain.tiling_info == from_full.tiling_info == plain.tiling_info


def test_windows_on_threads_share_one_build():
    scene = instanced_boxes()
    cam = camera((4, 5, 14), w=192, h=128)
    whole = render_frame(scene.to_core(), cam, TILING)
    fresh = scene.to_core()
    assert not fresh.tiling_built
    _same(render_frame(fresh, cam, TILING, window=32, threads=2), whole)
