"""Windows stitched equal the full frame, bit for bit (the cosine kernel reaches into an apron)."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.render import RenderOptions, render_frame


@pytest.mark.parametrize("filter_name", ["box", "cosine"])
def test_stitched_windows_equal_the_full_frame(filter_name, crossing_scene, camera):
    core = crossing_scene.to_core()
    cam = camera.with_size(130, 104)  # not a multiple of any window size below
    opts = RenderOptions(algorithm="tiling", samples=64, filter=filter_name)
    full = render_frame(core, cam, opts)
    for size in (32, 48, 64, 100):
        parts = render_frame(core, cam, opts, window=size, threads=2)
        assert np.array_equal(parts.rgba, full.rgba), size
        assert np.array_equal(parts.z, full.z), size
        assert np.array_equal(parts.prim_id, full.prim_id), size
        assert np.array_equal(parts.instance_id, full.instance_id), size


def test_point_sampled_windows_equal_the_full_frame(instanced_scene, camera):
    core = instanced_scene.to_core()
    cam = camera.with_size(130, 104)
    for exact in (True, False):  # table masks too: level-0 blocks sit on the global 8-pixel grid
        opts = RenderOptions(algorithm="tiling", samples=1, exact_masks=exact)
        full = render_frame(core, cam, opts)
        parts = render_frame(core, cam, opts, window=36)
        assert np.array_equal(parts.rgba, full.rgba)
        assert np.array_equal(parts.prim_id, full.prim_id)
