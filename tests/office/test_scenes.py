"""office:N by instancing, office-flat:N as one mesh, and the scene specs that name them."""

import numpy as np
import pytest

from renderer.scenes import load_scene_spec, save_npz_scene
from renderer.scenes.office import MODULE_HEIGHT, MODULE_SIZE, office_flat_scene, office_scene


def _array_bytes(scene):
    protos = sum(p.positions.nbytes + p.indices.nbytes + p.material_ids.nbytes
                 for p in scene.prototypes)
    return (protos + scene.instance_prototypes.nbytes + scene.instance_transforms.nbytes
            + scene.material_colors.nbytes + scene.material_double_sided.nbytes)


def test_office_33_is_half_a_billion_triangles_in_a_few_megabytes(module):
    scene = office_scene(33)
    assert scene.instance_count == 33 ** 3
    assert 480e6 <= scene.triangle_count <= 560e6  # the seed: 538M
    assert len(scene.prototypes) == 1  # stored once
    assert _array_bytes(scene) < 5 * 2**20


def test_instances_tile_the_block_at_the_module_pitch(module):
    n = 3
    scene = office_scene(n)
    xf = scene.instance_transforms
    assert np.array_equal(xf[:, :, :3], np.broadcast_to(np.eye(3, dtype=np.float32), (n**3, 3, 3)))
    pitch = np.array([MODULE_SIZE, MODULE_HEIGHT, MODULE_SIZE])
    steps = xf[:, :, 3] / pitch
    assert np.array_equal(steps, np.round(steps))
    assert {tuple(s) for s in steps.astype(int)} == {
        (i, j, k) for i in range(n) for j in range(n) for k in range(n)}
    # The module fills its cell exactly, so neighbours meet with neither gap nor overlap.
    extent = module.positions.max(axis=0) - module.positions.min(axis=0)
    assert np.array_equal(extent, pitch) and np.array_equal(module.positions.min(axis=0), [0, 0, 0])
    assert np.allclose(scene.bounds(), [[0, 0, 0], n * pitch])


def test_flat_scene_is_the_instanced_geometry(module):
    instanced, flat = office_scene(2), office_flat_scene(2)
    assert flat.instance_count == 1 and len(flat.prototypes) == 1
    assert flat.triangle_count == instanced.triangle_count == 8 * module.triangle_count
    proto = flat.prototypes[0]
    world = np.concatenate([module.positions[module.indices] + t[:, 3]
                            for t in instanced.instance_transforms])
    assert np.array_equal(proto.positions[proto.indices], world)
    assert np.array_equal(proto.material_ids, np.tile(module.material_ids, 8))


def test_flat_office_7_is_about_five_million_triangles(module):
    # Counted from the module, not built: office-flat:7 takes ~150 MB.
    assert 4.8e6 <= 7 ** 3 * module.triangle_count <= 5.5e6


def test_specs_name_office_blocks():
    assert load_scene_spec("office:2").triangle_count == office_scene(2).triangle_count
    assert load_scene_spec(" office:1 ").instance_count == 1
    flat = load_scene_spec("office-flat:1")
    assert flat.instance_count == 1 and flat.name == "office-flat:1"
    assert "walkthrough" in flat.cameras and "corridor" in flat.cameras


@pytest.mark.parametrize("spec, message", [
    ("office:0", "1 <= N"), ("office:-1", "integer"), ("office:abc", "integer"),
    ("office:", "integer"), ("office:65", "1 <= N <= 64"), ("office-flat:11", "office:N"),
    ("officez:2", "accepted"), ("", "accepted"), ("scene.obj", "office:N"),
])
def test_bad_specs_say_what_is_accepted(spec, message):
    with pytest.raises(ValueError, match=message):
        load_scene_spec(spec)


def test_npz_round_trip(tmp_path):
    path = tmp_path / "office1.npz"
    save_npz_scene(path, office_flat_scene(1))
    scene = load_scene_spec(str(path))
    ref = office_flat_scene(1)
    assert np.array_equal(scene.prototypes[0].positions, ref.prototypes[0].positions)
    assert np.array_equal(scene.prototypes[0].indices, ref.prototypes[0].indices)
    assert np.array_equal(scene.prototypes[0].material_ids, ref.prototypes[0].material_ids)
    assert np.array_equal(scene.material_colors, ref.material_colors)
    assert not scene.material_double_sided.any()


def test_npz_minimal_and_double_sided(tmp_path):
    path = tmp_path / "tri.npz"
    np.savez(path, positions=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64),
             indices=np.array([0, 1, 2], np.int64), double_sided=np.array(True))
    scene = load_scene_spec(str(path))
    assert scene.triangle_count == 1 and scene.prototypes[0].positions.dtype == np.float32
    assert scene.material_double_sided.all()


def test_npz_errors(tmp_path):
    with pytest.raises(ValueError, match="no such scene file"):
        load_scene_spec(str(tmp_path / "missing.npz"))
    bad = tmp_path / "bad.npz"
    np.savez(bad, positions=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="missing array.*indices"):
        load_scene_spec(str(bad))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        load_scene_spec(str(junk))
    with pytest.raises(ValueError, match="only a single mesh"):
        save_npz_scene(tmp_path / "x.npz", office_scene(2))
    # Found by the command-line helper: a zip's header with no zip behind it was a traceback
    # (BadZipFile), and indices of 2^32 or more wrapped silently to 0 in the cast to 32 bits.
    torn = tmp_path / "torn.npz"
    torn.write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match="not a readable"):
        load_scene_spec(str(torn))
    tri = np.eye(3, dtype=np.float32)
    for indices, shown in (([[0, 1, 2**40]], "2^40"), ([[0, 1, -1]], "-1")):
        wrapped = tmp_path / "wrapped.npz"
        np.savez(wrapped, positions=tri, indices=np.array(indices, np.int64))
        with pytest.raises(ValueError, match=r"indices must lie in 0\.\.2"):
            load_scene_spec(str(wrapped))
    halves = tmp_path / "halves.npz"
    np.savez(halves, positions=tri, indices=np.array([[0, 1, 2]]), material_ids=np.array([0.5]))
    with pytest.raises(ValueError, match="material_ids must be integers"):
        load_scene_spec(str(halves))


def test_scene_files_go_through_ingest(tmp_path):
    import trimesh

    path = tmp_path / "box.glb"
    trimesh.creation.box(extents=(1, 2, 3)).export(path)
    scene = load_scene_spec(str(path))
    assert scene.triangle_count == 12
    assert np.allclose(scene.bounds(), [[-0.5, -1, -1.5], [0.5, 1, 1.5]], atol=1e-5)
    junk = tmp_path / "junk.glb"
    junk.write_bytes(b"definitely not glTF")
    with pytest.raises(ValueError, match="junk.glb"):
        load_scene_spec(str(junk))


def test_fewer_column_sides_change_only_the_columns(module):
    """The modeling benchmark's variant (bench/tiling.py): only the columns' triangles go, the
    name says so, and the benchmark's scene is untouched."""
    column = list(module.material_names).index("column")
    variant = office_scene(2, column_segments=12)
    v = variant.prototypes[0]
    assert (module.material_ids == column).sum() == 16 * 32 * 2
    assert (v.material_ids == column).sum() == 16 * 12 * 2
    assert v.triangle_count == module.triangle_count - 16 * 20 * 2
    assert np.array_equal(v.material_ids[v.material_ids != column], module.material_ids[module.material_ids != column])
    assert variant.name == "office:2 (12-sided columns)" and office_scene(2).name == "office:2"
    assert office_scene(2).prototypes[0].triangle_count == module.triangle_count
    with pytest.raises(ValueError, match="at least 3 sides"):
        office_scene(2, column_segments=2)
