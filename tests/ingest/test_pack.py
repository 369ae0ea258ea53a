"""Scene packs: round trip, zero-copy read-only mapping, version refusal, instancing stays small,
and renders from a pack equal renders of the directly loaded scene, bit for bit."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from renderer.camera import Camera
from renderer.ingest import ingest_bundle, load_scene_file
from renderer.pack import PACK_FORMAT_VERSION, PackFormatError, open_pack, write_pack
from renderer.render import RenderOptions, render_frame
from tests.ingest.hostile import usd_cube, usda


def _same_scene(a, b):
    assert len(a.prototypes) == len(b.prototypes)
    for p, q in zip(a.prototypes, b.prototypes):
        np.testing.assert_array_equal(p.positions, q.positions)
        np.testing.assert_array_equal(p.indices, q.indices)
        np.testing.assert_array_equal(p.material_ids, q.material_ids)
        assert p.name == q.name
    np.testing.assert_array_equal(a.instance_prototypes, b.instance_prototypes)
    np.testing.assert_array_equal(a.instance_transforms, b.instance_transforms)
    np.testing.assert_array_equal(a.material_colors, b.material_colors)
    np.testing.assert_array_equal(a.material_double_sided, b.material_double_sided)
    assert (a.cameras, a.warnings, a.material_names) == (b.cameras, b.warnings, b.material_names)


def test_pack_round_trip_is_a_read_only_mapping(data, tmp_path):
    scene = load_scene_file(data / "gltf-khronos/CesiumMilkTruck/CesiumMilkTruck.glb",
                            sandbox=False)
    write_pack(scene, tmp_path / "s.pack")
    mapped, blob = open_pack(tmp_path / "s.pack")
    _same_scene(scene, mapped)
    arrays = [mapped.prototypes[0].positions, mapped.prototypes[1].indices,
              mapped.instance_transforms, mapped.material_colors]
    for arr in arrays:
        assert not arr.flags.writeable and not arr.flags.owndata  # a view, never a copy
        base = arr
        while isinstance(base, np.ndarray) and base.base is not None:
            base = base.base
        assert type(getattr(base, "obj", base)).__name__ == "mmap"
    assert blob.size == 0


@pytest.mark.parametrize("version", [PACK_FORMAT_VERSION - 1, PACK_FORMAT_VERSION + 1])
def test_other_pack_versions_are_refused(tmp_path, data, version):
    scene = load_scene_file(data / "gltf-khronos/BoxInterleaved/BoxInterleaved.glb", sandbox=False)
    path = write_pack(scene, tmp_path / "s.pack")
    raw = bytearray(path.read_bytes())
    raw[8:12] = struct.pack("<I", version)
    path.write_bytes(bytes(raw))
    with pytest.raises(PackFormatError, match="older" if version < PACK_FORMAT_VERSION
                       else "newer"):
        open_pack(path)


def test_truncated_pack_is_refused(tmp_path, data):
    scene = load_scene_file(data / "gltf-khronos/BoxInterleaved/BoxInterleaved.glb", sandbox=False)
    path = write_pack(scene, tmp_path / "s.pack")
    path.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(PackFormatError, match="truncated"):
        open_pack(path)


def _point_instancer(count: int) -> str:
    positions = ", ".join(f"({i % 100}, {i // 100}, 0)" for i in range(count))
    return usda(f'''def PointInstancer "pi" {{
        rel prototypes = </pi/protos/cube>
        int[] protoIndices = [{", ".join("0" * count)}]
        point3f[] positions = [{positions}]
        def Scope "protos" {{ {usd_cube()} }}
    }}''')


def test_point_instancer_pack_grows_with_the_prototype_not_the_instances(tmp_path):
    sizes = {}
    for count in (10, 5000):
        (tmp_path / f"pi{count}.usda").write_text(_point_instancer(count))
        scene = load_scene_file(tmp_path / f"pi{count}.usda")
        assert scene.instance_count == count and len(scene.prototypes) == 1
        sizes[count] = write_pack(scene, tmp_path / f"pi{count}.pack").stat().st_size
    per_instance = (sizes[5000] - sizes[10]) / 4990
    assert per_instance <= 4 + 48 + 1  # one prototype index and one 3x4 float32 matrix


def test_native_instancing_keeps_one_prototype(tmp_path):
    (tmp_path / "asset.usda").write_text(usda(f'def Xform "asset" {{ {usd_cube("geo")} }}',
                                              'defaultPrim = "asset"'))
    body = "".join(f'''def Xform "i{i}" (instanceable = true
        references = @asset.usda@) {{
        double3 xformOp:translate = ({2 * i}, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
''' for i in range(50))
    (tmp_path / "scene.usda").write_text(usda(body, "metersPerUnit = 1"))
    scene = load_scene_file(tmp_path / "scene.usda")
    assert scene.instance_count == 50 and len(scene.prototypes) == 1
    np.testing.assert_allclose(scene.bounds(), [[-0.5, -0.5, -0.5], [98.5, 0.5, 0.5]])


RENDER_ASSETS = ["gltf-khronos/CesiumMilkTruck/CesiumMilkTruck.glb",
                 "gltf-blender-io/02_node_hierarchy/02_node_hierarchy.gltf",
                 "openusd/testUsdAbcCamera/testShotFlattened.usd",
                 "openusd/testUsdImagingGLPointInstancer/pi_ni.usda"]


def _framing(scene) -> Camera:
    lo, hi = scene.bounds()
    center, radius = (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)
    eye = center + radius * np.array([1.2, 0.9, 1.6])
    return Camera.look_at(eye, center, fov_y=45, near=radius * 0.05, far=radius * 10,
                          width=96, height=72)


@pytest.mark.parametrize("relative", RENDER_ASSETS)
def test_render_from_pack_is_bit_identical(data, tmp_path, relative):
    direct = load_scene_file(data / relative)
    summary = ingest_bundle(data / relative, tmp_path / "s.pack")
    assert summary["octree_bytes"] > 0
    packed, blob = open_pack(tmp_path / "s.pack")
    camera = _framing(direct)
    reference = render_frame(direct.to_core(), camera, RenderOptions(algorithm="zbuffer"),
                             window=32, threads=1)
    assert (reference.prim_id != 0xFFFFFFFF).mean() > 0.02  # the asset is in view
    for algorithm in ("zbuffer", "hzb"):
        res = render_frame(packed.to_core(octrees=blob), camera,
                           RenderOptions(algorithm=algorithm), window=32, threads=1)
        for name in ("rgba", "z", "prim_id", "instance_id"):
            np.testing.assert_array_equal(getattr(res, name), getattr(reference, name),
                                          err_msg=f"{algorithm} {name}")


def test_opening_a_large_pack_reads_no_array_pages(tmp_path):
    import time

    import psutil

    from renderer.scene import single_mesh_scene

    n = 2_000_000  # triangles; the pack holds ~50 MB of arrays
    rng = np.random.default_rng(0)
    scene = single_mesh_scene(rng.random((n, 3), dtype=np.float32),
                              rng.integers(0, n, (n, 3), dtype=np.uint32))
    path = write_pack(scene, tmp_path / "big.pack")
    del scene
    proc = psutil.Process()
    rss0 = proc.memory_info().rss
    t0 = time.perf_counter()
    mapped, _ = open_pack(path)
    elapsed = time.perf_counter() - t0
    grown = proc.memory_info().rss - rss0
    assert elapsed < 0.1 and grown < 4 << 20, (elapsed, grown)
    assert mapped.triangle_count == n


def test_a_pack_that_cannot_be_published_leaves_no_temporary_file(tmp_path):
    """Writing a pack over a folder (or on a full disk) left its `.tmpPID` file beside it."""
    from renderer.scenes import load_scene_spec

    target = tmp_path / "taken.pack"
    target.mkdir()
    with pytest.raises(OSError):
        write_pack(load_scene_spec("office:1"), target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.pack"]
