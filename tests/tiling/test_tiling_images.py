"""Tiling against the z-buffer at the same samples: box-filtered 64 samples and point sampled."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.render import RenderOptions, render_frame

SCENES = ["crossing_scene", "instanced_scene"]


@pytest.mark.parametrize("scene_name", SCENES)
def test_box_filtered_tiling_matches_zbuffer_at_64_samples(scene_name, camera, request):
    scene = request.getfixturevalue(scene_name)
    core = scene.to_core()
    ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=64))
    got = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=64, filter="box"))
    assert ref.rgba[..., 3].max() == 1.0 and ref.rgba[..., 3].min() < 1.0  # something and background
    diff = np.abs(got.rgba.astype(np.float64) - ref.rgba)
    for c in range(4):
        assert (diff[..., c] <= 2 / 255).mean() >= 0.999, f"channel {c}"
        assert diff[..., c].mean() < 0.1 / 255, f"channel {c}"
    assert np.isfinite(got.rgba).all()
    # Same coverage everywhere: alpha is a sample count, quantization-free.
    assert np.abs(got.rgba[..., 3] - ref.rgba[..., 3]).max() < 1e-6


@pytest.mark.parametrize("scene_name", SCENES)
def test_point_sampled_tiling_sees_the_zbuffers_primitives(scene_name, camera, request):
    scene = request.getfixturevalue(scene_name)
    core = scene.to_core()
    ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=1))
    same = (got.prim_id == ref.prim_id) & (got.instance_id == ref.instance_id)
    # Exact masks: the rasterizer's own predicate decides every sample near an edge. Differences
    # may remain only where fragments of the BSP meet interpenetrating surfaces (depth rounding).
    assert (~same).mean() <= 0.002
    hit = ref.prim_id != 0xFFFFFFFF
    assert np.array_equal(got.rgba[same & hit], ref.rgba[same & hit])
    assert np.array_equal(got.z[same & hit], ref.z[same & hit])


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    h, w = mask.shape
    pad = np.pad(mask, radius)
    out = np.zeros((h, w), bool)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            out |= pad[dy:dy + h, dx:dx + w]
    return out


def edge_pixels(ids: np.ndarray, radius: int) -> np.ndarray:
    """Pixels within `radius` pixels of a change of primitive in `ids`."""
    h, w = ids.shape
    pad = np.pad(ids, radius, mode="edge")
    near = np.zeros((h, w), bool)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            near |= pad[radius + dy:radius + dy + h, radius + dx:radius + dx + w] != ids
    return near


def test_table_masks_differ_only_near_edges_and_rarely(crossing_scene, camera):
    """The paper's pure table lookup (64 intervals a side of an 8 x 8 pixel block) quantizes an
    edge to 1/8 pixel: a pixel center within that of an edge may change sides, nothing else."""
    core = crossing_scene.to_core()
    ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=1))
    got = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=1, exact_masks=False))
    ids = ref.prim_id.astype(np.int64) | (ref.instance_id.astype(np.int64) << 32)
    gids = got.prim_id.astype(np.int64) | (got.instance_id.astype(np.int64) << 32)
    differ = gids != ids
    # Edges: where the point-sampled primitive changes, or an edge crosses a pixel at 64 samples
    # (tips of slivers that no pixel center hits).
    fine = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=64))
    crossed = (fine.rgba[..., 3] > 0) & (fine.rgba[..., 3] < 1)
    near_edge = edge_pixels(ids, 1) | dilate(crossed, 1)
    assert differ.any()  # quantization does show at this size
    assert not (differ & ~near_edge).any()
    rate = differ.sum() / near_edge.sum()
    assert rate < 0.15, rate  # measured about 0.05: an edge pixel's center within 1/16 pixel


def test_cosine_filter_is_normalized_and_smooths(crossing_scene, camera):
    core = crossing_scene.to_core()
    box = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=64, filter="box"))
    cos = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=64, filter="cosine"))
    assert np.isfinite(cos.rgba).all() and cos.rgba.min() >= 0
    assert cos.rgba[..., 3].max() <= 1 + 1e-6
    # Far from any edge both filters give the flat color; near edges the cosine kernel blurs.
    ids = box.prim_id.astype(np.int64)
    flat = ~edge_pixels(ids, 2) & (ids != 0xFFFFFFFF)
    assert flat.sum() > 100
    assert np.abs(cos.rgba[flat] - box.rgba[flat]).max() < 1e-3
    assert np.abs(cos.rgba - box.rgba).max() > 0.05
    # Same ids and depth: they do not depend on the filter.
    assert np.array_equal(cos.prim_id, box.prim_id) and np.array_equal(cos.z, box.z)


@pytest.fixture(scope="module", params=["instanced", "flat"])
def office_block(request):
    """office:2, eight instances of a 15K-triangle module, each one BSP tree whose subtrees are
    culled by their bounds; and office-flat:2, the same eight modules as one 120K-triangle mesh,
    whose octree of BSP trees is split into cubes, so fragments are clipped to median planes."""
    from renderer.camera_path import camera_at, parse_camera_path
    from renderer.scenes.office import office_flat_scene, office_scene, walkthrough_path

    scene = office_scene(2) if request.param == "instanced" else office_flat_scene(2)
    path = parse_camera_path(walkthrough_path(2, frames=6))
    return request.param, scene.to_core(), [camera_at(path, f, 320, 240) for f in (0, 3)]


def test_tiling_matches_zbuffer_through_split_cubes_and_culled_subtrees(office_block):
    kind, core, cams = office_block
    info = core.tiling_info
    assert info["cuts"] > 1000  # BSP splits
    if kind == "flat":
        assert info["octree_nodes"] > 8  # the mesh's cubes were split
    for cam in cams:
        ref = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=64))
        got = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=64))
        diff = np.abs(got.rgba.astype(np.float64) - ref.rgba)
        for c in range(4):
            assert (diff[..., c] <= 2 / 255).mean() >= 0.999, f"channel {c}"
            assert diff[..., c].mean() < 0.1 / 255, f"channel {c}"
        assert np.abs(got.rgba[..., 3] - ref.rgba[..., 3]).max() < 1e-6
        # Coverage is exact; a sample's owner may differ only where two surfaces meet (a part
        # standing on the floor): there the z-buffer's depth rounding picks, tiling's BSP order
        # is geometric. Those pixels lie on the z-buffer image's primitive boundaries.
        ids = ref.prim_id.astype(np.int64) << 32 | ref.instance_id
        differs = (diff[..., :3] > 2 / 255).any(axis=2)
        assert not (differs & ~edge_pixels(ids, 1)).any()
        assert got.stats["nodes_culled_occlusion"] > 0  # cubes or subtrees were culled
        ref1 = render_frame(core, cam, RenderOptions(algorithm="zbuffer", samples=1))
        got1 = render_frame(core, cam, RenderOptions(algorithm="tiling", samples=1))
        same = (got1.prim_id == ref1.prim_id) & (got1.instance_id == ref1.instance_id)
        assert (~same).mean() <= 0.002


@pytest.mark.parametrize("samples", [64, 1])
def test_a_polygon_crossing_the_far_plane_is_cut_there_as_the_zbuffer_cuts_it(samples):
    """Subcells a polygon covers whole were written whole, without the per-sample far-plane
    test: a quad seen obliquely, most of it past the far plane, kept 133 of its pixels (of 64 x
    64) that the z-buffer cuts away."""
    from renderer.camera import Camera
    from renderer.scene import single_mesh_scene

    quad = np.array([[-4, -1, 0], [4, -1, 0], [4, -1, -40], [-4, -1, -40]], np.float32)
    scene = single_mesh_scene(quad, np.array([[0, 1, 2], [0, 2, 3]], np.uint32))
    core = scene.to_core()
    for far in (6.0, 12.0, 25.0):
        camera = Camera.look_at((0, 0.5, 2), (0, -1, -10), near=0.1, far=far, width=64, height=64)
        ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", samples=samples))
        got = render_frame(core, camera, RenderOptions(algorithm="tiling", samples=samples))
        assert 0 < ref.rgba[..., 3].sum() < 64 * 64 * 0.9, far  # cut by the far plane, not gone
        assert np.abs(got.rgba[..., 3] - ref.rgba[..., 3]).max() < 1e-6, far
        assert np.array_equal(np.isfinite(got.z), np.isfinite(ref.z)), far


# Single triangles clipped by the near plane whose snapped polygons are not the z-buffer's fan:
# found by differential fuzzing (tiling against the z-buffer on random scenes and cameras).
NEAR_CLIPPED = {
    # A snapped clip point dents the polygon (not convex): 2 pixels lost a sample.
    "dented": (
        [[-11.759175, 15.872775, 2.0079842], [11.460182, -18.298996, 1.4557348],
         [-0.14876074, -1.2148473, 1.7316102]],
        [[1.0842246, -1.6484883, -0.6595172, 0.514104],
         [-1.4576979, -0.8984124, -1.0331985, 1.3408431],
         [0.4330078, 1.1032543, -1.8268178, -0.87654525]],
        {"position": (-1.6337397416641086, -2.014507815093358, 3.0289168069536885),
         "rotation": ((0.676170161968542, -0.18375839546615305, -0.7134611160807157),
                      (-0.0, 0.9683956387005639, -0.2494190989995088),
                      (0.7367454866257653, 0.16864975256854567, 0.65480023586979)),
         "fov_y": 43.0347972631903, "near": 0.36828299373953144, "far": 1330877.0348829755,
         "width": 39, "height": 66}, True),
    # The two clip points snap to one position (an edge of no length): 8 pixels lost samples.
    "coincident clip points": (
        [[4.8151655, 2.6095645, -20.342287], [-1.0989763, 2.0514379, 26.313004],
         [1.8566773, 2.3314018, 2.9867694]],
        [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
        {"position": (-9.217179924936653, 1.5019555072058897, 2.770729910811004),
         "rotation": ((0.1889330352902039, 0.10287349091551554, -0.9765865824610155),
                      (-0.0, 0.9944975088887623, 0.1047602253436192),
                      (0.981989973561864, -0.019792667351855718, 0.1878934329429004)),
         "fov_y": 47.20855553399262, "near": 3.561315020029825, "far": 10.992020314723659,
         "width": 73, "height": 54}, False),
}


@pytest.mark.parametrize("case", list(NEAR_CLIPPED))
def test_a_near_clipped_triangle_covers_the_zbuffers_samples(case):
    from renderer.camera import Camera
    from renderer.scene import Prototype, Scene

    points, transform, camera_args, culls = NEAR_CLIPPED[case]
    scene = Scene([Prototype(np.array(points, np.float32), np.array([[0, 1, 2]], np.uint32),
                             np.zeros(1, np.uint32))], np.zeros(1, np.uint32),
                  np.array([transform], np.float32), np.array([[0.5, 0.5, 0.5]], np.float32),
                  np.array([False]))
    core, camera = scene.to_core(), Camera(**camera_args)
    for samples in (64, 1):
        options = {"samples": samples, "cull_backfaces": culls}
        ref = render_frame(core, camera, RenderOptions(algorithm="zbuffer", **options))
        got = render_frame(core, camera, RenderOptions(algorithm="tiling", **options))
        assert samples == 1 or ref.rgba[..., 3].sum() > 0  # (a sliver may miss every center)
        assert np.abs(got.rgba[..., 3] - ref.rgba[..., 3]).max() < 1e-6, samples
        assert np.array_equal(got.prim_id, ref.prim_id), samples
