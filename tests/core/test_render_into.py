"""A window rendered into a frame's arrays (render_window's `into`, what render_frame's threads do)
gives the same images as one rendered into arrays of its own, and writes nothing outside its
rectangle; arrays that do not fit are refused before anything is written."""

from __future__ import annotations

import numpy as np
import pytest

from renderer import _core
from renderer.render import WORK_IMAGES, FrameImages, RenderOptions, render_window

from .scenes import camera, instanced_boxes

CASES = [("zbuffer", 16, "box"), ("hzb", 1, "box"), ("tiling", 64, "box"), ("tiling", 64, "cosine"),
         ("tiling", 1, "box")]


def arrays(images) -> dict[str, np.ndarray]:
    return {"rgba": images.rgba, "z": images.z, "prim_id": images.prim_id,
            "instance_id": images.instance_id, **{f"work {k}": images.work[k] for k in WORK_IMAGES}}


@pytest.mark.parametrize("algorithm,samples,filter_", CASES)
def test_a_window_rendered_into_a_frame_equals_one_rendered_on_its_own(algorithm, samples, filter_):
    core = instanced_boxes(count=50).to_core()
    cam = camera((3, 4, 15), (0, 0, 0), w=203, h=131)
    opts = RenderOptions(algorithm=algorithm, samples=samples, filter=filter_, temporal=False)
    frame = FrameImages.empty(203, 131)
    sentinel = {name: a.copy() for name, a in arrays(frame).items()}
    for rect in [(40, 30, 100, 64), (150, 80, 53, 51)]:  # one inside, one in the corner
        alone = render_window(core, cam, rect, opts)
        into = render_window(core, cam, rect, opts, into=frame)
        assert (alone.prim_id != 0xFFFFFFFF).mean() > 0.02, rect
        x, y, w, h = rect
        for name, a in arrays(alone).items():
            assert np.array_equal(arrays(into)[name], a), (rect, name)
            assert np.array_equal(arrays(frame)[name][y:y + h, x:x + w], a), (rect, name)
            sentinel[name][y:y + h, x:x + w] = a
    # Outside the two rectangles the frame holds what it was made with.
    for name, a in arrays(frame).items():
        assert np.array_equal(a, sentinel[name]), name


def test_arrays_that_do_not_fit_are_refused_and_left_alone():
    core = instanced_boxes(count=10).to_core()
    # The frame as wide as the window: an array of another dtype, converted, would fit, and the
    # images would go to the converted copy.
    cam = camera(w=32, h=48)
    rect = (0, 0, 32, 32)
    good = FrameImages.empty(32, 48).views(rect)
    parts = [good.rgba, good.z, good.prim_id, good.instance_id, *(good.work[k] for k in WORK_IMAGES)]

    def attempt(changed: list) -> None:
        _core.render(core, cam.to_core(), rect, algorithm="tiling", samples=64, into=tuple(changed))

    wrong = [
        (0, np.zeros((32, 31, 4), np.float32)),                 # not the window's size
        (0, np.zeros((32, 32, 4), np.float64)),                 # not float32
        (1, np.zeros((32, 32), np.float64)),                    # not float32
        (2, np.zeros((32, 32), np.int64)),                      # ids not uint32
        (0, np.zeros((32, 32, 4), np.float32)[:, ::-1]),        # columns backwards
        (4, np.zeros((32, 100), np.float32)[:, :32]),           # another frame's stride
    ]
    for slot, bad in wrong:
        changed = list(parts)
        changed[slot] = bad
        with pytest.raises((ValueError, TypeError)):
            attempt(changed)
    read_only = good.z.copy()
    read_only.flags.writeable = False
    with pytest.raises((ValueError, TypeError)):
        attempt(parts[:1] + [read_only] + parts[2:])
    assert not good.rgba.any() and np.isinf(good.z).all(), "a refused render wrote into the frame"
