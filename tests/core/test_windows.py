"""A window's pixels equal the full frame's pixels, bit for bit (DESIGN.md "Camera")."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.render import RenderOptions, render_frame

from .scenes import camera, instanced_boxes


@pytest.mark.parametrize("samples", [1, 16])
@pytest.mark.parametrize("algorithm", ["zbuffer", "hzb"])
def test_stitched_windows_equal_whole_frame(algorithm, samples):
    core = instanced_boxes(count=50).to_core()
    cam = camera((3, 4, 15), (0, 0, 0), w=203, h=131)  # not a multiple of any window size
    opts = RenderOptions(algorithm=algorithm, samples=samples, temporal=False)
    whole = render_frame(core, cam, opts)
    assert (whole.prim_id != 0xFFFFFFFF).mean() > 0.2
    for size in (32, 48, 64, 100):
        parts = render_frame(core, cam, opts, window=size, threads=2)
        assert np.array_equal(parts.rgba, whole.rgba), size
        assert np.array_equal(parts.z, whole.z), size
        assert np.array_equal(parts.prim_id, whole.prim_id), size
        assert np.array_equal(parts.instance_id, whole.instance_id), size


def test_temporal_windows_over_frames_equal_whole_frames():
    core = instanced_boxes(count=50).to_core()
    opts = RenderOptions(algorithm="hzb", temporal=True)
    prev_whole = prev_win = None
    for a in np.linspace(0, 0.3, 4):
        cam = camera((15 * np.sin(a), 3, 15 * np.cos(a)), w=150, h=100)
        whole = render_frame(core, cam, opts, previous=prev_whole)
        win = render_frame(core, cam, opts, window=48, previous=prev_win)
        assert np.array_equal(whole.rgba, win.rgba) and np.array_equal(whole.prim_id, win.prim_id)
        prev_whole, prev_win = whole.visible, win.visible
    assert win.stats["temporal_nodes_reused"] > 0
