"""Every refusal of untrusted input: a hostile file made here, a typed error, an untouched canary."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from renderer.ingest import IngestLimits, load_scene_file
from renderer.ingest.errors import (
    CycleError,
    InvalidGeometry,
    LimitExceeded,
    MagicMismatch,
    MalformedFile,
    MissingReference,
    ParserCrashed,
    ParserOutOfMemory,
    ParserTimeout,
    UnsafeReference,
)
from tests.ingest.conftest import Canary
from tests.ingest.hostile import gltf_document, usd_cube, usda, write_glb, write_gltf

# ---- references out of the bundle -----------------------------------------------------------

@pytest.mark.parametrize("uri", ["../canary.bin", "sub/../../canary.bin", "{abs}",
                                 "file://{abs}", "http://example.com/canary.bin",
                                 "%2E%2E/canary.bin"])
def test_gltf_buffer_uri_outside_the_bundle_is_refused(bundle_dir, canary, uri):
    uri = uri.format(abs=canary.path)
    scene = write_gltf(bundle_dir / "scene.gltf", buffer_uri=uri)
    with pytest.raises(UnsafeReference) as err:
        load_scene_file(scene)
    assert uri in str(err.value) or "canary" in str(err.value)
    assert not canary.opened()


def test_gltf_image_uri_outside_the_bundle_is_refused(bundle_dir, canary):
    scene = write_gltf(bundle_dir / "scene.gltf", buffer_uri="cube.bin",
                       extra={"images": [{"uri": "../canary.bin"}]})
    with pytest.raises(UnsafeReference, match="canary"):
        load_scene_file(scene)
    assert not canary.opened()


def test_symlink_inside_the_bundle_is_refused(bundle_dir, canary):
    (bundle_dir / "cube.bin").symlink_to(canary.path)
    doc, _ = gltf_document("cube.bin")
    (bundle_dir / "scene.gltf").write_text(json.dumps(doc))
    with pytest.raises(UnsafeReference, match="symbolic link"):
        load_scene_file(bundle_dir / "scene.gltf")
    assert not canary.opened()


def test_scene_file_that_is_a_symlink_is_refused(bundle_dir, tmp_path):
    target = write_gltf(tmp_path / "real.gltf", buffer_uri="cube.bin")
    watched = Canary(tmp_path / "watch.gltf", target.read_bytes())
    (bundle_dir / "scene.gltf").symlink_to(watched.path)
    with pytest.raises(UnsafeReference, match="symbolic link"):
        load_scene_file(bundle_dir / "scene.gltf")
    assert not watched.opened()


@pytest.mark.parametrize("arc", [
    "subLayers = [@../canary.usda@]",
    "subLayers = [@{abs}@]",
    "subLayers = [@file:{abs}@]",
])
def test_usd_sublayer_outside_the_bundle_is_refused(bundle_dir, tmp_path, arc):
    canary = Canary(tmp_path / "canary.usda", usda(usd_cube()).encode())
    arc = arc.format(abs=canary.path)
    (bundle_dir / "scene.usda").write_text(usda(usd_cube("inside"), arc))
    with pytest.raises(UnsafeReference):
        load_scene_file(bundle_dir / "scene.usda")
    assert not canary.opened()


@pytest.mark.parametrize("arc", ["references = @../canary.usda@", "payload = @../canary.usda@",
                                 "references = @http://example.com/canary.usda@"])
def test_usd_reference_or_payload_outside_the_bundle_is_refused(bundle_dir, tmp_path, arc):
    canary = Canary(tmp_path / "canary.usda", usda(usd_cube()).encode())
    (bundle_dir / "scene.usda").write_text(usda(f'def Xform "a" (\n prepend {arc}\n) {{}}'))
    with pytest.raises(UnsafeReference, match="canary"):
        load_scene_file(bundle_dir / "scene.usda")
    assert not canary.opened()


def test_usd_asset_path_attribute_outside_the_bundle_is_refused(bundle_dir, canary):
    body = usd_cube(extra='asset texture = @../canary.bin@')
    (bundle_dir / "scene.usda").write_text(usda(body))
    with pytest.raises(UnsafeReference, match="canary"):
        load_scene_file(bundle_dir / "scene.usda")
    assert not canary.opened()


def test_reference_inside_a_nested_layer_is_checked_too(bundle_dir, tmp_path):
    canary = Canary(tmp_path / "canary.usda", usda(usd_cube()).encode())
    (bundle_dir / "sub").mkdir()
    (bundle_dir / "sub" / "inner.usda").write_text(usda("", "subLayers = [@../../canary.usda@]"))
    (bundle_dir / "scene.usda").write_text(usda(usd_cube(), "subLayers = [@sub/inner.usda@]"))
    with pytest.raises(UnsafeReference, match="inner.usda"):
        load_scene_file(bundle_dir / "scene.usda")
    assert not canary.opened()


# ---- zip archives ----------------------------------------------------------------------------

def _zip(path, entries: dict[str, bytes], symlinks: dict[str, str] | None = None):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
        for name, target in (symlinks or {}).items():
            info = zipfile.ZipInfo(name)
            info.external_attr = (0o120777 << 16)
            z.writestr(info, target)
    return path


def _cube_entries():
    doc, blob = gltf_document("cube.bin")
    return {"scene.gltf": json.dumps(doc).encode(), "cube.bin": blob}


def test_zip_bundle_loads(tmp_path):
    scene = load_scene_file(_zip(tmp_path / "b.zip", _cube_entries()))
    assert scene.triangle_count == 12


def test_zip_slip_entry_is_refused(tmp_path, canary):
    entries = _cube_entries() | {"../canary.bin": b"overwritten"}
    with pytest.raises(UnsafeReference, match="canary"):
        load_scene_file(_zip(tmp_path / "b.zip", entries))
    assert canary.path.read_bytes() == b"\x00" * 4096


def test_zip_symlink_entry_is_refused(tmp_path, canary):
    archive = _zip(tmp_path / "b.zip", {"scene.gltf": _cube_entries()["scene.gltf"]},
                   {"cube.bin": str(canary.path)})
    with pytest.raises(UnsafeReference, match="symbolic link"):
        load_scene_file(archive)
    assert not canary.opened()


def test_zip_gltf_referencing_next_to_the_archive_is_refused(tmp_path, canary):
    doc, _ = gltf_document("../canary.bin")
    archive = _zip(tmp_path / "b.zip", {"scene.gltf": json.dumps(doc).encode()})
    with pytest.raises(UnsafeReference):
        load_scene_file(archive)
    assert not canary.opened()


def test_zip_entry_count_is_capped(tmp_path):
    entries = _cube_entries() | {f"pad/{i}.txt": b"x" for i in range(20)}
    with pytest.raises(LimitExceeded, match="entry count"):
        load_scene_file(_zip(tmp_path / "b.zip", entries), max_zip_entries=10)


def test_zip_entry_name_flagged_utf8_that_is_not_is_a_malformed_archive(tmp_path):
    """zipfile raises UnicodeDecodeError for it, which the upload check let through as a 500."""
    data = bytearray(_zip(tmp_path / "ok.zip", _cube_entries()).read_bytes())
    entry = data.rfind(b"PK\x01\x02")  # the last central directory entry
    flags = int.from_bytes(data[entry + 8:entry + 10], "little") | 0x800  # names are UTF-8
    data[entry + 8:entry + 10] = flags.to_bytes(2, "little")
    data[entry + 46] = 0xFF  # its name's first byte: never UTF-8
    (tmp_path / "b.zip").write_bytes(bytes(data))
    with pytest.raises(MalformedFile, match="not a readable zip archive"):
        load_scene_file(tmp_path / "b.zip")


def test_zip_directory_is_capped_by_its_size_before_it_is_parsed(tmp_path):
    """Parsing a directory costs about 330 bytes per entry: 11 M empty entries (a 512 MiB
    upload) would take 3.5 GiB before the entry count was checked. Its declared size is
    checked first."""
    entries = _cube_entries() | {f"pad/{i:05d}.txt": b"" for i in range(400)}
    with pytest.raises(LimitExceeded, match="zip directory bytes"):
        load_scene_file(_zip(tmp_path / "b.zip", entries), max_zip_entries=10)


def test_zip_directory_size_is_the_one_zipfile_reads_zip64_included(tmp_path):
    """zipfile takes the directory size from the zip64 record before its locator, whatever the
    end record says: an end record declaring 22 bytes over a zip64 record declaring the real
    directory passed a check of the end record alone."""
    import struct

    entries = _cube_entries() | {f"pad/{i:05d}.txt": b"" for i in range(400)}
    data = _zip(tmp_path / "plain.zip", entries).read_bytes()
    end = data.rfind(b"PK\x05\x06")
    *_, n_total, size, offset, _ = struct.unpack("<4s4H2LH", data[end:end + 22])
    zip64 = struct.pack("<4sQ2H2L4Q", b"PK\x06\x06", 44, 45, 45, 0, 0, n_total, n_total, size, offset)
    locator = struct.pack("<4sLQL", b"PK\x06\x07", 0, end, 1)
    small_end = struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 0xFFFF, 0xFFFF, 22, offset, 0)
    (tmp_path / "b.zip").write_bytes(data[:end] + zip64 + locator + small_end)
    assert len(zipfile.ZipFile(tmp_path / "b.zip").infolist()) == len(entries)  # zipfile reads it all
    with pytest.raises(LimitExceeded, match="zip directory bytes"):
        load_scene_file(tmp_path / "b.zip", max_zip_entries=10)


def test_zip_bomb_ratio_is_refused_before_inflating(tmp_path):
    entries = _cube_entries() | {"bomb.bin": b"\x00" * (64 << 20)}
    archive = _zip(tmp_path / "b.zip", entries)
    assert archive.stat().st_size < 1 << 20
    with pytest.raises(LimitExceeded, match="compression ratio"):
        load_scene_file(archive)


def test_zip_of_many_entries_each_under_the_entry_check_is_refused_by_its_total_ratio(tmp_path):
    """Entries of exactly 1 MiB of zeros escaped the per-entry ratio check (it starts above
    1 MiB): 2,000 of them, a 2.2 MB upload, wrote 2 GB to the worker's disk."""
    entries = _cube_entries() | {f"p/{i}.bin": b"\x00" * (1 << 20) for i in range(24)}
    archive = _zip(tmp_path / "b.zip", entries)
    with pytest.raises(LimitExceeded, match="compression ratio of the whole archive"):
        load_scene_file(archive)
    # The same bytes, incompressible, are an ordinary bundle.
    rng = np.random.default_rng(0)
    entries = _cube_entries() | {f"p/{i}.bin": rng.bytes(1 << 20) for i in range(24)}
    assert load_scene_file(_zip(tmp_path / "ok.zip", entries)).triangle_count == 12


@pytest.mark.filterwarnings("ignore:Duplicate name")
@pytest.mark.parametrize("names,why", [
    (["scene.gltf", "scene.gltf"], "'scene.gltf' is in the archive twice"),
    (["scene.gltf", "./scene.gltf"], "'scene.gltf' is in the archive twice"),
    (["a", "a/b"], "'a' is both a file and a folder"),
    (["a/b", "a"], "'a' is both a file and a folder"),
    ([".", "x"], "zip entry '.' names no file"),
])
def test_zip_entries_that_extract_to_one_path_are_refused_saying_which(tmp_path, names, why):
    """They failed as raw FileExistsError text with the server's temp path in it."""
    archive = tmp_path / "b.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for name, data in _cube_entries().items():
            if name not in names:
                z.writestr(name, data)
        for name in names:
            z.writestr(name, _cube_entries()["scene.gltf"])
    with pytest.raises(MalformedFile) as refused:
        load_scene_file(archive)
    assert why in refused.value.message and "hiviz-ingest" not in refused.value.message


def test_a_buffer_uri_naming_a_folder_is_refused_as_not_a_file(tmp_path):
    doc, _ = gltf_document(".")
    archive = _zip(tmp_path / "b.zip", {"scene.gltf": json.dumps(doc).encode()})
    with pytest.raises(MissingReference, match="'.' is a folder of the bundle, not a file"):
        load_scene_file(archive)


def test_bundle_size_is_capped(tmp_path):
    scene = write_gltf(tmp_path / "scene.gltf", buffer_uri="cube.bin")
    with pytest.raises(LimitExceeded, match="size"):
        load_scene_file(scene, max_bundle_bytes=100)
    archive = _zip(tmp_path / "b.zip", _cube_entries())
    assert sum(len(v) for v in _cube_entries().values()) > archive.stat().st_size + 1
    with pytest.raises(LimitExceeded, match="uncompressed size"):
        load_scene_file(archive, max_bundle_bytes=archive.stat().st_size + 1)


# ---- magic bytes -----------------------------------------------------------------------------

@pytest.mark.parametrize("name,content", [("scene.glb", b'{"asset": {"version": "2.0"}}'),
                                          ("scene.gltf", b"glTF\x02\x00\x00\x00"),
                                          ("scene.usdc", b"#usda 1.0\n"),
                                          ("scene.usda", b"PXR-USDC" + b"\x00" * 80),
                                          ("scene.zip", b"#usda 1.0\n"),
                                          ("scene.usdz", b"glTF\x02\x00\x00\x00")])
def test_magic_bytes_must_match_the_extension(tmp_path, name, content):
    (tmp_path / name).write_bytes(content)
    with pytest.raises(MagicMismatch, match="first bytes"):
        load_scene_file(tmp_path / name)


# ---- caps before allocating ------------------------------------------------------------------

def test_triangle_count_is_capped(tmp_path):
    nodes = [{"children": list(range(1, 11))}] + [{"mesh": 0}] * 10
    scene = write_gltf(tmp_path / "scene.gltf", nodes=nodes)
    assert load_scene_file(scene).triangle_count == 120
    with pytest.raises(LimitExceeded, match="rendered triangles"):
        load_scene_file(scene, max_triangles=100)
    with pytest.raises(LimitExceeded, match="stored triangles"):
        load_scene_file(scene, max_prototype_triangles=11)


def test_instance_count_is_capped_before_matrices_are_built(tmp_path):
    doc, blob = gltf_document(None)
    count = 1000
    translations = b"\x00" * (12 * count)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob),
                               "byteLength": len(translations)})
    doc["accessors"].append({"bufferView": 2, "componentType": 5126, "count": count,
                             "type": "VEC3"})
    doc["buffers"][0]["byteLength"] = len(blob) + len(translations)
    doc["nodes"] = [{"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {
        "attributes": {"TRANSLATION": 2}}}}]
    scene = write_glb(tmp_path / "scene.glb", doc, blob + translations)
    assert load_scene_file(scene).instance_count == count
    with pytest.raises(LimitExceeded, match="instance count"):
        load_scene_file(scene, max_instances=999)


def _zero_filled_instances(path, count: int):
    """A one-cube glb placed `count` times by a TRANSLATION accessor without a bufferView."""
    doc, blob = gltf_document(None)
    doc["accessors"].append({"componentType": 5126, "count": count, "type": "VEC3"})
    doc["nodes"] = [{"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {
        "attributes": {"TRANSLATION": 2}}}}]
    return write_glb(path, doc, blob)


def test_accessors_without_a_buffer_view_are_capped_by_the_bytes_of_the_file(tmp_path):
    """Zeros made of nothing: 700 bytes declared 9 M instances (a 5.5 GB process) or 100 M
    positions (6 GB before the memory cap). They may not outgrow the file max_zip_ratio times."""
    assert load_scene_file(_zero_filled_instances(tmp_path / "few.glb", 10)).instance_count == 10
    with pytest.raises(LimitExceeded, match="zero-filled accessor bytes"):
        load_scene_file(_zero_filled_instances(tmp_path / "many.glb", 100_000))
    doc, blob = gltf_document("cube.bin")
    doc["accessors"][0] = {"componentType": 5126, "count": 3_000_000, "type": "VEC3"}
    del doc["meshes"][0]["primitives"][0]["indices"]
    (tmp_path / "cube.bin").write_bytes(blob)
    (tmp_path / "scene.gltf").write_text(json.dumps(doc))
    with pytest.raises(LimitExceeded, match=r"zero-filled accessor bytes \(at accessors\[0\]"):
        load_scene_file(tmp_path / "scene.gltf")


def test_prototype_count_is_capped(tmp_path):
    body = "".join(usd_cube(f"c{i}") for i in range(5))
    (tmp_path / "scene.usda").write_text(usda(body))
    assert len(load_scene_file(tmp_path / "scene.usda").prototypes) == 5
    with pytest.raises(LimitExceeded, match="prototype count"):
        load_scene_file(tmp_path / "scene.usda", max_prototypes=4)


def test_node_depth_is_capped(tmp_path):
    depth = 40
    nodes = [{"children": [i + 1]} for i in range(depth)] + [{"mesh": 0}]
    scene = write_gltf(tmp_path / "scene.gltf", nodes=nodes)
    assert load_scene_file(scene).triangle_count == 12
    with pytest.raises(LimitExceeded, match="node depth"):
        load_scene_file(scene, max_node_depth=20)
    body = 'def Xform "a" {\n' * depth + usd_cube() + "}\n" * depth
    (tmp_path / "deep.usda").write_text(usda(body))
    with pytest.raises(LimitExceeded, match="nesting depth"):
        load_scene_file(tmp_path / "deep.usda", max_node_depth=20)


def test_data_uri_size_is_checked_before_decoding(tmp_path):
    scene = write_gltf(tmp_path / "scene.gltf", buffer_uri="embed")
    assert load_scene_file(scene).triangle_count == 12
    with pytest.raises(LimitExceeded, match="data: URI"):
        load_scene_file(scene, max_data_uri_bytes=100)


# ---- cycles ----------------------------------------------------------------------------------

def test_gltf_node_cycle_is_refused(data):
    with pytest.raises(CycleError, match="cycle"):
        load_scene_file(data / "malformed/assimp/RecursiveNodes/RecursiveNodes.gltf")


def test_gltf_node_with_two_parents_is_refused(tmp_path):
    nodes = [{"children": [2]}, {"children": [2]}, {"mesh": 0}]
    doc, blob = gltf_document("cube.bin", nodes=nodes)
    doc["scenes"] = [{"nodes": [0, 1]}]
    (tmp_path / "cube.bin").write_bytes(blob)
    (tmp_path / "scene.gltf").write_text(json.dumps(doc))
    with pytest.raises(CycleError, match="two parents"):
        load_scene_file(tmp_path / "scene.gltf")


def test_usd_sublayer_cycle_is_refused(tmp_path):
    (tmp_path / "a.usda").write_text(usda(usd_cube(), "subLayers = [@b.usda@]"))
    (tmp_path / "b.usda").write_text(usda("", "subLayers = [@a.usda@]"))
    with pytest.raises(CycleError, match="sublayer cycle"):
        load_scene_file(tmp_path / "a.usda")


def test_usd_reference_cycle_is_refused(tmp_path):
    (tmp_path / "a.usda").write_text(usda('def Xform "A" (\n references = @b.usda@</B>\n) {}',
                                          'defaultPrim = "A"'))
    (tmp_path / "b.usda").write_text(usda('def Xform "B" (\n references = @a.usda@</A>\n) {}',
                                          'defaultPrim = "B"'))
    with pytest.raises(CycleError, match="cycle"):
        load_scene_file(tmp_path / "a.usda")


def test_usd_errors_in_a_zip_name_layers_by_their_place_in_the_bundle(tmp_path):
    """They listed the server's /tmp/hiviz-ingest-XXXX/bundle/... paths (and C++ function
    names, for parse errors)."""
    archive = _zip(tmp_path / "cycle.zip", {
        "scene.usda": usda('def Xform "A" (\n references = @sub/b.usda@</B>\n) {}').encode(),
        "sub/b.usda": usda('def Xform "B" (\n references = @../scene.usda@</A>\n) {}').encode()})
    with pytest.raises(CycleError) as refused:
        load_scene_file(archive)
    assert "@sub/b.usda@" in refused.value.message and "hiviz-ingest" not in refused.value.message
    archive = _zip(tmp_path / "garbage.zip", {
        "scene.usda": b'#usda 1.0\ndef Mesh "X" { int[] faceVertexCounts = [3\n'})
    with pytest.raises(MalformedFile) as refused:
        load_scene_file(archive)
    message = refused.value.message
    assert "USD could not parse it: scene.usda:3:1: parse error" in message
    assert "hiviz-ingest" not in message and "pxrInternal" not in message


def test_point_instancer_containing_itself_is_refused(tmp_path):
    body = '''def PointInstancer "pi" {
        rel prototypes = </pi>
        int[] protoIndices = [0]
        point3f[] positions = [(0, 0, 0)]
    }'''
    (tmp_path / "scene.usda").write_text(usda(body))
    with pytest.raises(CycleError, match="contains itself"):
        load_scene_file(tmp_path / "scene.usda")


# ---- non-finite values and bad indices -------------------------------------------------------

def test_non_finite_vertices_are_dropped_and_a_scene_left_with_none_is_refused_saying_why(data):
    # Every vertex of the box is infinite: nothing is left to draw. (Accepted with a warning,
    # such a scene rendered the background only, on a farm, frame after frame.)
    with pytest.raises(InvalidGeometry) as refused:
        load_scene_file(data / "malformed/assimp/BoxWithInfinites/BoxWithInfinites.glb")
    assert "no renderable triangles" in refused.value.message and "non-finite vertices" in refused.value.message


def test_non_finite_transform_drops_the_node_with_a_warning(tmp_path):
    nodes = [{"children": [1, 2]}, {"mesh": 0, "translation": [float("nan"), 0, 0]},
             {"mesh": 0, "translation": [2, 0, 0]}]
    doc, blob = gltf_document("cube.bin", nodes=nodes)
    (tmp_path / "cube.bin").write_bytes(blob)
    (tmp_path / "scene.gltf").write_text(json.dumps(doc).replace("NaN", "1e999"))
    scene = load_scene_file(tmp_path / "scene.gltf")
    assert scene.instance_count == 1
    assert any("non-finite transform" in w for w in scene.warnings)
    body = usd_cube("bad", 'double3 xformOp:translate = (1e999, 0, 0)\n'
                           'uniform token[] xformOpOrder = ["xformOp:translate"]') + usd_cube("ok")
    (tmp_path / "scene.usda").write_text(usda(body))
    scene = load_scene_file(tmp_path / "scene.usda")
    assert scene.instance_count == 1 and any("not finite" in w for w in scene.warnings)


def test_values_finite_in_float64_only_are_dropped_like_non_finite_ones(tmp_path):
    """1e39 is finite in float64 but infinite as the float32 the renderer stores: such scenes
    passed the checks, then failed building octrees as a server error, with bounds 0..0."""
    cases = {  # a bad node beside a good one
        "translate.gltf": [{"children": [1, 2]}, {"mesh": 0, "translation": [1e39, 0, 0]},
                           {"mesh": 0}],
        "scales.gltf": [{"children": [1, 3]}, {"scale": [1e30] * 3, "children": [2]},
                        {"mesh": 0, "scale": [1e30] * 3}, {"mesh": 0}],
    }
    for name, nodes in cases.items():
        doc, blob = gltf_document("cube.bin", nodes=nodes)
        (tmp_path / "cube.bin").write_bytes(blob)
        (tmp_path / name).write_text(json.dumps(doc))
        scene = load_scene_file(tmp_path / name)
        assert scene.instance_count == 1, name
        assert any("not finite" in w for w in scene.warnings), name
        assert np.isfinite(scene.bounds()).all() and scene.bounds()[1][0] == 0.5, name
        scene.to_core()  # the renderer's own checks pass
    lone = write_gltf(tmp_path / "lone.gltf", nodes=[{"mesh": 0, "translation": [1e39, 0, 0]}])
    with pytest.raises(InvalidGeometry, match="no renderable triangles.*not finite"):
        load_scene_file(lone)
    doc, blob = gltf_document("cube.bin", extra={"materials": [
        {"pbrMetallicRoughness": {"baseColorFactor": [1e39, 0, 0, 1]}}]})
    doc["meshes"][0]["primitives"][0]["material"] = 0
    (tmp_path / "color.gltf").write_text(json.dumps(doc))
    scene = load_scene_file(tmp_path / "color.gltf")
    assert np.isfinite(scene.material_colors).all()
    assert any("colour (1e+39, 0, 0) is not finite" in w for w in scene.warnings)
    body = ('def Cube "big" {\n double size = 1e39\n}\n'
            + usd_cube("far", 'double3 xformOp:translate = (1e41, 0, 0)\n'  # (cm: 1e39 m)
                              'uniform token[] xformOpOrder = ["xformOp:translate"]')
            + usd_cube("ok"))
    (tmp_path / "scene.usda").write_text(usda(body))
    scene = load_scene_file(tmp_path / "scene.usda")
    assert scene.instance_count == 1 and np.isfinite(scene.bounds()).all()
    assert any("/big: non-finite Cube parameters" in w for w in scene.warnings)
    assert any("/far" in w and "not finite" in w for w in scene.warnings)
    scene.to_core()


@pytest.mark.parametrize("name", ["IndexOutOfRange.gltf", "AllIndicesOutOfRange.gltf"])
def test_gltf_indices_out_of_range_are_an_error(data, name):
    with pytest.raises(InvalidGeometry, match="out of range"):
        load_scene_file(data / "malformed/assimp/IndexOutOfRange" / name)


def test_usd_indices_out_of_range_are_an_error(tmp_path):
    body = usd_cube().replace("[0, 1, 3, 2,", "[0, 1, 3, 99,")
    (tmp_path / "scene.usda").write_text(usda(body))
    with pytest.raises(InvalidGeometry, match="out of range"):
        load_scene_file(tmp_path / "scene.usda")


def test_usd_negative_face_vertex_count_is_named(tmp_path):
    body = usd_cube().replace("faceVertexCounts = [4, 4, 4, 4, 4, 4]",
                              "faceVertexCounts = [-4, 12, 4, 4, 4, 4]")
    (tmp_path / "scene.usda").write_text(usda(body))
    with pytest.raises(InvalidGeometry, match=r"face 0 has a negative vertex count \(-4\)"):
        load_scene_file(tmp_path / "scene.usda")


@pytest.mark.parametrize("attributes,why", [
    ({"TRANSLATION": 0, "ROTATION": 0}, r"ROTATION is accessors\[0\], a VEC3; ROTATION must be VEC4"),
    ({"SCALE": 1}, r"SCALE is accessors\[1\], a SCALAR; SCALE must be VEC3"),
    ({"TRANSLATION": "x"}, "TRANSLATION refers to accessors 'x'"),
    ([0], "attributes is not an object"),
])
def test_gpu_instancing_attribute_of_the_wrong_type_is_named(tmp_path, attributes, why):
    """A VEC3 ROTATION failed as "not enough values to unpack (at gltf.py:476)", a string index
    as a TypeError."""
    nodes = [{"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {"attributes": attributes}}}]
    scene = write_gltf(tmp_path / "scene.gltf", nodes=nodes)
    with pytest.raises(MalformedFile, match=why):
        load_scene_file(scene)


def test_accessor_past_its_buffer_view_is_malformed(tmp_path):
    doc, blob = gltf_document("cube.bin")
    doc["accessors"][0]["count"] = 9  # 9 positions in a view of 8
    (tmp_path / "cube.bin").write_bytes(blob)
    (tmp_path / "scene.gltf").write_text(json.dumps(doc))
    with pytest.raises(MalformedFile, match=r"accessors\[0\] needs"):
        load_scene_file(tmp_path / "scene.gltf")


# ---- the parser child ------------------------------------------------------------------------

def test_parser_crash_fails_the_ingest_and_the_caller_lives(tmp_path):
    # usd-core's text parser recurses per nesting level and overflows its stack (SIGSEGV).
    n = 200_000
    (tmp_path / "crash.usda").write_text("#usda 1.0\n" + 'def "a" {\n' * n + "}\n" * n)
    with pytest.raises(ParserCrashed, match="SIGSEGV"):
        load_scene_file(tmp_path / "crash.usda")
    assert load_scene_file(write_gltf(tmp_path / "ok.gltf")).triangle_count == 12


def test_parser_time_limit(tmp_path):
    # Deeply nested parentheses make usd-core's parser backtrack for minutes.
    n = 200_000
    (tmp_path / "slow.usda").write_text('#usda 1.0\ndef "a" {\n custom double x = '
                                        + "(" * n + "1" + ")" * n + "\n}\n")
    with pytest.raises(ParserTimeout, match="longer than 2 s"):
        load_scene_file(tmp_path / "slow.usda", time_seconds=2)


def test_parser_memory_cap(tmp_path):
    doc, blob = gltf_document("cube.bin")
    doc["accessors"][0] = {"componentType": 5126, "count": 1_000_000_000, "type": "VEC3"}
    (tmp_path / "cube.bin").write_bytes(blob)
    (tmp_path / "scene.gltf").write_text(json.dumps(doc))
    with pytest.raises(ParserOutOfMemory, match="memory cap"):
        load_scene_file(tmp_path / "scene.gltf", memory_bytes=3 << 30,
                        max_bundle_bytes=64 << 30, max_zip_ratio=1e12)


def test_parser_memory_cap_fits_the_worker_container():
    """The parser child runs in a worker's container: a cap above its limit (8 GiB against
    3 GiB) let the kernel kill the worker instead of the parse failing with a reason."""
    import re

    root = Path(__file__).resolve().parents[2]
    k8s = (root / "deploy/k8s/base/worker.yaml").read_text()
    limit = re.search(r"limits:\s*(?:\n\s+\w+: .*)*?\n\s+memory: (\d+)Gi", k8s)
    compose = re.search(r"worker:.*?memory: (\d+)g", (root / "docker-compose.yml").read_text(),
                        re.DOTALL)
    assert limit and compose
    room = 512 << 20  # the worker process, the forkserver and the waiting work horse
    for gib in (int(limit.group(1)), int(compose.group(1))):
        assert IngestLimits().parser_memory_cap(container_limit=gib << 30) <= (gib << 30) - room
    # Outside a container a big scene keeps room (a 20M-triangle glTF needs 3 to 4 GiB), and a
    # cap given is the cap.
    assert IngestLimits().parser_memory_cap(container_limit=64 << 30) == 8 << 30
    assert IngestLimits(memory_bytes=1 << 30).parser_memory_cap(container_limit=3 << 30) == 1 << 30


def test_a_small_bundle_parses_under_a_small_memory_cap(tmp_path):
    """Reading a file allocated max_bundle_bytes (2 GiB) whatever its size, and the cap counted
    address space that libraries only reserve: a 1 KB glTF needed 2.7 GiB."""
    scene = load_scene_file(write_gltf(tmp_path / "scene.gltf"), memory_bytes=1 << 30)
    assert scene.triangle_count == 12

    # The cap is what the parse may add to what the child inherits (the preloaded numpy, pxr
    # and trimesh, about 150 MiB, more with a BLAS thread per core): counted whole, a 256 MiB
    # cap left a 1M-triangle parse no room at all.
    side = 710
    ys, xs = np.mgrid[0:side, 0:side]
    positions = np.stack([xs.ravel(), ys.ravel(), np.zeros(side * side)], 1).astype(np.float32)
    i = (ys[:-1, :-1] * side + xs[:-1, :-1]).ravel()
    tris = np.concatenate([np.stack([i, i + 1, i + side], 1), np.stack([i + 1, i + side + 1, i + side], 1)])
    blob = positions.tobytes() + tris.astype(np.uint32).tobytes()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
           "buffers": [{"byteLength": len(blob)}],
           "bufferViews": [{"buffer": 0, "byteLength": positions.nbytes},
                           {"buffer": 0, "byteOffset": positions.nbytes, "byteLength": tris.size * 4}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": len(positions), "type": "VEC3",
                          "min": positions.min(0).tolist(), "max": positions.max(0).tolist()},
                         {"bufferView": 1, "componentType": 5125, "count": tris.size, "type": "SCALAR"}]}
    big = load_scene_file(write_glb(tmp_path / "grid.glb", doc, blob), memory_bytes=256 << 20)
    assert big.triangle_count == len(tris) > 1_000_000
