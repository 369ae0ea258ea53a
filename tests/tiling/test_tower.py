"""The tiling paper's 408-story tower (renderer/scenes/tower.py) and its `tower:N` spec."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.camera_path import camera_at, parse_camera_path
from renderer.render import RenderOptions, render_frame
from renderer.scenes import load_scene_spec
from renderer.scenes.office import FLOOR_Y, MATERIALS, MODULE_HEIGHT, MODULE_SIZE
from renderer.scenes.tower import STORIES, TIERS, bays, tower_module, tower_scene

MATERIAL_INDEX = {name: i for i, (name, _) in enumerate(MATERIALS)}


@pytest.fixture(scope="module")
def full_tower():
    return load_scene_spec("tower:408")


def test_module_is_about_sixteen_thousand_quads():
    positions, indices, materials = tower_module()
    assert 31_000 <= len(indices) <= 33_000  # ~16,000 quads as two triangles each
    assert positions.min(axis=0).tolist() == [0, 0, 0]
    assert positions.max(axis=0).tolist() == [MODULE_SIZE, MODULE_HEIGHT, MODULE_SIZE]
    # Closed, outward faces: no degenerate triangles, every index in range.
    a, b, c = (positions[indices[:, k]].astype(np.float64) for k in range(3))
    assert (np.linalg.norm(np.cross(b - a, c - a), axis=1) > 1e-9).all()
    assert indices.max() < len(positions) and materials.max() < 15


def test_full_tower_counts_and_bounds(full_tower):
    tiers = sum((last - first + 1) * nx * nz for first, last, nx, nz in TIERS)
    assert full_tower.instance_count == tiers == 10_344
    module_triangles = full_tower.prototypes[0].triangle_count
    assert full_tower.triangle_count == 10_344 * module_triangles
    assert 165e6 <= full_tower.triangle_count / 2 <= 169e6  # the paper's ~167M quads
    assert len(full_tower.prototypes) == 1  # instanced, never flattened
    lo, hi = full_tower.bounds()
    assert hi[1] == STORIES * MODULE_HEIGHT and lo[1] == 0
    np.testing.assert_allclose(lo[[0, 2]], -hi[[0, 2]])  # centred on the base


def test_setbacks_stand_on_the_story_below(full_tower):
    offsets = full_tower.instance_transforms[:, :, 3]
    story = np.round(offsets[:, 1] / MODULE_HEIGHT).astype(int) + 1
    for s in range(1, STORIES + 1):
        here = offsets[story == s]
        assert len(here) == np.prod(bays(s))
        if s > 1:  # every bay has a bay of the story below under it
            below = {(x, z) for x, _, z in offsets[story == s - 1].tolist()}
            assert {(x, z) for x, _, z in here.tolist()} <= below


def test_module_variants_for_the_modeling_benchmark():
    positions, indices, materials = tower_module()
    # Parts standing on the floor: only vertices below the floor's top move, up to it, and the
    # slab keeps its own; nothing of any other part stays below the floor.
    raised, same_indices, same_materials = tower_module(parts_on_floor=True)
    assert np.array_equal(indices, same_indices) and np.array_equal(materials, same_materials)
    moved = (raised != positions).any(axis=1)
    assert moved.sum() > 1000
    assert (positions[moved, 1] < FLOOR_Y).all() and (raised[moved, 1] == FLOOR_Y).all()
    assert (raised[moved][:, [0, 2]] == positions[moved][:, [0, 2]]).all()
    slab = np.isin(materials, [MATERIAL_INDEX[m] for m in ("carpet", "ceiling", "concrete")])
    others = np.unique(indices[~slab])
    assert not moved[np.unique(indices[slab])].any()
    assert (raised[others, 1] >= FLOOR_Y).all()
    assert (positions[others, 1] < FLOOR_Y).any()  # the benchmark's module does sink its parts
    # Fewer column sides: only the columns' triangles go.
    column = MATERIAL_INDEX["column"]
    _, fewer, fewer_materials = tower_module(column_segments=12)
    assert (materials == column).sum() == 16 * 32 * 2 and (fewer_materials == column).sum() == 16 * 12 * 2
    assert len(indices) - len(fewer) == 16 * 20 * 2
    variant = tower_scene(2, column_segments=12, parts_on_floor=True)
    assert variant.prototypes[0].triangle_count == len(fewer)
    assert variant.name == "tower:2 (12-sided columns, parts on the floor)" and tower_scene(2).name == "tower:2"
    with pytest.raises(ValueError, match="at least 3 sides"):
        tower_module(column_segments=2)


def test_lowest_stories_are_the_towers_spec():
    small = load_scene_spec("tower:3")
    assert small.instance_count == 3 * np.prod(bays(1))
    assert small.bounds()[1][1] == 3 * MODULE_HEIGHT
    assert small.name == "tower:3"


@pytest.mark.parametrize("spec", ["tower:0", "tower:409", "tower:-1", "tower:x", "tower:"])
def test_bad_tower_specs_say_what_is_accepted(spec):
    with pytest.raises(ValueError, match="1 <= N <= 408"):
        load_scene_spec(spec)


def test_small_tower_renders_identically_with_hzb_and_zbuffer():
    scene = tower_scene(2)
    core = scene.to_core()
    cam = camera_at(parse_camera_path(scene.cameras["exterior"]), 0, 64, 64)
    ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, cam, RenderOptions(algorithm="hzb", samples=1, temporal=False))
    hit = np.isfinite(ref.z)
    assert 0.2 < hit.mean() < 1.0
    assert np.array_equal(got.z, ref.z)  # bit for bit, inf where nothing was hit
    assert np.array_equal(got.prim_id, ref.prim_id) and np.array_equal(got.instance_id, ref.instance_id)
    assert np.array_equal(got.rgba, ref.rgba)
    assert got.stats["prims_tiled"] < ref.stats["prims_tiled"]  # and culls on the way


def test_exterior_camera_looks_up_at_many_stories(full_tower):
    path = full_tower.cameras["exterior"]
    assert next(iter(full_tower.cameras)) == "exterior"  # the default camera of `hiviz render`
    key = path["keys"][0]
    lo, hi = full_tower.bounds()
    eye = np.array(key["position"])
    assert not ((lo <= eye) & (eye <= hi)).all()  # outside the building
    assert key["look_at"][1] > eye[1]  # looking up
    core = full_tower.to_core()
    cam = camera_at(parse_camera_path(path), 0, 64, 64)
    r = render_frame(core, cam, RenderOptions(algorithm="hzb", samples=1))
    inst = r.instance_id[r.instance_id != 0xFFFFFFFF]
    stories = np.unique(np.round(full_tower.instance_transforms[inst, 1, 3] / MODULE_HEIGHT))
    assert len(stories) >= 40
