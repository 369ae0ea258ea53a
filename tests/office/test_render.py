"""Rendered with the core, the walk-through looks into an office: cubicles, columns, stairwells,
the floors above and below, and the corridor running deep into the block."""

import numpy as np
import pytest

from renderer.camera_path import camera_at, parse_camera_path
from renderer.render import NO_HIT, RenderOptions, render_frame
from renderer.scenes import load_scene_spec
from renderer.scenes.office import MATERIAL_INDEX, MODULE_SIZE

N = 3


@pytest.fixture(scope="module")
def office3():
    scene = load_scene_spec(f"office:{N}")
    return scene, scene.to_core()


def _render(office3, camera_name, frame, size=96):
    scene, core = office3
    path = parse_camera_path(scene.cameras[camera_name])
    cam = camera_at(path, frame, size, size)
    res = render_frame(core, cam, RenderOptions(algorithm="hzb"), window=48, threads=2)
    hit = res.prim_id != NO_HIT
    materials = scene.prototypes[0].material_ids[res.prim_id[hit]]
    floors = (res.instance_id[hit] // N) % N  # instance index = (i * N + j) * N + k
    return res, hit, materials, floors


def test_corridor_view_sees_an_office_deep_into_the_block(office3):
    res, hit, materials, _ = _render(office3, "corridor", 0)
    assert hit.mean() > 0.85  # an interior: floor, ceiling, furniture nearly everywhere
    assert res.z[hit].max() > 1.5 * MODULE_SIZE  # sight runs past the neighbouring module
    assert len(np.unique(res.instance_id[hit])) >= 4
    seen = set(materials.tolist())
    for name in ("carpet", "ceiling", "partition", "column", "light"):
        assert MATERIAL_INDEX[name] in seen, name


def test_walkthrough_sees_other_floors_through_the_stairwells(office3):
    middle = (N - 1) // 2
    below = above = 0
    for frame in (0, 24, 28):
        _, hit, materials, floors = _render(office3, "walkthrough", frame)
        below += int((floors == middle - 1).sum())
        # The ceiling is the upper module's slab; anything else of it is seen through a hole.
        above += int(((floors == middle + 1) & (materials != MATERIAL_INDEX["ceiling"])).sum())
        assert hit.mean() > 0.85
    assert below > 50 and above > 50
