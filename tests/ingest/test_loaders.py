"""Real assets load with the triangle, instance and camera counts of an independent count.

glTF counts come from the JSON directly; USD counts from pxr (instance proxies traversed), so a
loader bug cannot hide behind itself.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from renderer.ingest import load_scene_file
from tests.ingest.hostile import gltf_document, usd_cube, usda, write_glb

GLTF_ASSETS = ["gltf-khronos/Cameras/Cameras.gltf", "gltf-khronos/BoxInterleaved/BoxInterleaved.glb",
               "gltf-khronos/CesiumMilkTruck/CesiumMilkTruck.glb",
               "gltf-blender-io/02_shared_mesh/02_shared_mesh.gltf",
               "gltf-blender-io/02_node_hierarchy/02_node_hierarchy.gltf",
               "gltf-blender-io/24_gpu_instancing/24_gpu_instancing.gltf"]


def _gltf_json(path):
    raw = path.read_bytes()
    if raw[:4] == b"glTF":
        size = struct.unpack_from("<I", raw, 12)[0]
        return json.loads(raw[20:20 + size])
    return json.loads(raw)


def _gltf_expected(doc):
    """(rendered triangles, instances, unique meshes, perspective cameras) from the JSON."""
    tris = inst = cams = 0
    meshes = set()
    stack = list(doc["scenes"][doc.get("scene", 0)]["nodes"])
    while stack:
        node = doc["nodes"][stack.pop()]
        stack += node.get("children", [])
        if "camera" in node and doc["cameras"][node["camera"]]["type"] == "perspective":
            cams += 1
        if "mesh" not in node:
            continue
        meshes.add(node["mesh"])
        ext = node.get("extensions", {}).get("EXT_mesh_gpu_instancing")
        copies = doc["accessors"][ext["attributes"]["TRANSLATION"]]["count"] if ext else 1
        per = sum(doc["accessors"][p["indices"]]["count"] // 3
                  for p in doc["meshes"][node["mesh"]]["primitives"] if p.get("mode", 4) == 4)
        tris += per * copies
        inst += copies
    return tris, inst, len(meshes), cams


@pytest.mark.parametrize("relative", GLTF_ASSETS)
def test_gltf_asset_counts(data, relative):
    scene = load_scene_file(data / relative)
    tris, inst, meshes, cams = _gltf_expected(_gltf_json(data / relative))
    assert (scene.triangle_count, scene.instance_count, len(scene.prototypes),
            len(scene.cameras)) == (tris, inst, meshes, cams)


def test_shared_mesh_is_one_prototype_placed_twice(data):
    scene = load_scene_file(data / "gltf-blender-io/02_shared_mesh/02_shared_mesh.gltf")
    assert len(scene.prototypes) == 1 and scene.instance_count == 2
    assert not np.allclose(scene.instance_transforms[0], scene.instance_transforms[1])


def test_gpu_instancing_keeps_1899_teapots_as_instances(data):
    scene = load_scene_file(data / "gltf-blender-io/24_gpu_instancing/24_gpu_instancing.gltf")
    teapot = max(range(len(scene.prototypes)), key=lambda i: scene.prototypes[i].triangle_count)
    assert int((scene.instance_prototypes == teapot).sum()) == 958 + 941
    assert sum(p.triangle_count for p in scene.prototypes) < 10_000  # stored once


def _usd_expected(path):
    """(mesh triangles, placed gprims/meshes, cameras) counted with pxr, instances expanded."""
    stage = Usd.Stage.Open(str(path))
    tris = placed = 0

    def count(prim, copies):
        nonlocal tris, placed
        if UsdGeom.Imageable(prim).ComputeVisibility() == "invisible":
            return
        if prim.IsA(UsdGeom.PointInstancer):
            pi = UsdGeom.PointInstancer(prim)
            ids = list(pi.GetProtoIndicesAttr().Get() or [])
            hidden = set(pi.GetInvisibleIdsAttr().Get() or [])
            targets = pi.GetPrototypesRel().GetTargets()
            for j, target in enumerate(targets):
                n = sum(1 for k, v in enumerate(ids) if v == j and k not in hidden)
                if n:
                    count(stage.GetPrimAtPath(target), copies * n)
            return
        if prim.IsA(UsdGeom.Mesh):
            fvc = UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get() or []
            tris += copies * sum(max(c - 2, 0) for c in fvc)
            placed += copies
        elif prim.IsA(UsdGeom.Gprim):
            placed += copies
        for child in prim.GetFilteredChildren(Usd.TraverseInstanceProxies()):
            count(child, copies)

    for child in stage.GetPseudoRoot().GetFilteredChildren(Usd.TraverseInstanceProxies()):
        count(child, 1)
    cams = sum(1 for p in stage.Traverse() if p.IsA(UsdGeom.Camera))
    return tris, placed, cams


USD_ASSETS = ["openusd/testUsdAbcCamera/testShotFlattened.usd",
              "openusd/testUsdImagingGLPointInstancer/pi_basic.usda",
              "openusd/testUsdImagingGLPointInstancer/pi_ni.usda",
              "openusd/testUsdImagingGLPointInstancer/pi_pi.usda",
              "usd-wg/SubdivisionSurfaces/Creases_SpinningPyramids.usda",
              "usd-wg/SubdivisionSurfaces/Pyramid/Pyramid.usd",
              "usd-wg/test_assets/schemaTests/usdGeom/meshes/5_face/5_face.usda",
              "usd-wg/test_assets/schemaTests/usdGeom/meshes/mixed_faceVertexCounts/mixed.usda",
              "usd-wg/test_assets/schemaTests/usdGeom/meshes/doubleSided/doubleSided_quad.usda"]


@pytest.mark.parametrize("relative", USD_ASSETS)
def test_usd_asset_counts(data, relative):
    scene = load_scene_file(data / relative)
    mesh_tris, placed, cams = _usd_expected(data / relative)
    mesh_protos = [i for i, p in enumerate(scene.prototypes) if p.name.startswith("/")]
    loaded_mesh_tris = sum(scene.prototypes[i].triangle_count
                           for i in scene.instance_prototypes.tolist() if i in set(mesh_protos))
    assert (loaded_mesh_tris, scene.instance_count, len(scene.cameras)) == (mesh_tris, placed,
                                                                            cams)


def test_usdz_package_loads(data):
    scene = load_scene_file(data / "usd-wg/test_assets/USDZ/BoxAnimated/BoxAnimated.usdz")
    assert scene.triangle_count == 254


def test_native_instances_share_prototypes(data):
    scene = load_scene_file(data / "openusd/testUsdImagingGLPointInstancer/pi_ni.usda")
    assert scene.instance_count == 24 and len(scene.prototypes) < scene.instance_count


def test_subdivision_meshes_are_rendered_as_cages_with_a_warning(data):
    scene = load_scene_file(data / "usd-wg/SubdivisionSurfaces/Pyramid/Pyramid.usd")
    assert any("control cage" in w for w in scene.warnings)


def test_zup_centimeter_stage_is_normalized_to_yup_meters(tmp_path):
    body = '''def Cube "c" {
        double size = 100
        double3 xformOp:translate = (0, 0, 300)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }'''
    (tmp_path / "zcm.usda").write_text(usda(body, 'upAxis = "Z"\nmetersPerUnit = 0.01'))
    bounds = load_scene_file(tmp_path / "zcm.usda").bounds()
    np.testing.assert_allclose(bounds, [[-0.5, 2.5, -0.5], [0.5, 3.5, 0.5]], atol=1e-6)


def test_zup_centimeter_asset_bounds_match_pxr(data):
    path = data / "openusd/testUsdAbcCamera/testShotFlattened.usd"
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    box = UsdGeom.BBoxCache(Usd.TimeCode.EarliestTime(), ["default", "render"]).ComputeWorldBound(
        stage.GetPseudoRoot()).ComputeAlignedRange()
    lo, hi = np.array(box.GetMin()) * 0.01, np.array(box.GetMax()) * 0.01
    expected = [[lo[0], lo[2], -hi[1]], [hi[0], hi[2], -lo[1]]]  # Z-up -> Y-up: (x, z, -y)
    np.testing.assert_allclose(load_scene_file(path).bounds(), expected, atol=1e-4)


def test_purpose_and_visibility(tmp_path):
    body = (usd_cube("shown") + usd_cube("guide", 'uniform token purpose = "guide"')
            + usd_cube("proxy", 'uniform token purpose = "proxy"')
            + usd_cube("render", 'uniform token purpose = "render"')
            + usd_cube("hidden", 'token visibility = "invisible"'))
    (tmp_path / "p.usda").write_text(usda(body))
    scene = load_scene_file(tmp_path / "p.usda")
    assert sorted(p.name for p in scene.prototypes) == ["/render", "/shown"]


def test_left_handed_orientation_flips_winding(tmp_path):
    (tmp_path / "r.usda").write_text(usda(usd_cube("c")))
    (tmp_path / "l.usda").write_text(usda(usd_cube("c", 'uniform token orientation = "leftHanded"')))
    right = load_scene_file(tmp_path / "r.usda").prototypes[0].indices
    left = load_scene_file(tmp_path / "l.usda").prototypes[0].indices
    np.testing.assert_array_equal(left, right[:, [0, 2, 1]])


def test_material_colors(tmp_path):
    body = usd_cube("red", "color3f[] primvars:displayColor = [(1, 0, 0)]") + '''
    def Material "M" {
        token outputs:surface.connect = </M/S.outputs:surface>
        def Shader "S" {
            uniform token info:id = "UsdPreviewSurface"
            color3f inputs:diffuseColor = (0, 0, 1)
            token outputs:surface
        }
    }''' + usd_cube("blue", 'rel material:binding = </M>\nprepend apiSchemas = ["MaterialBindingAPI"]'
                            ).replace('def Mesh "blue" {', 'def Mesh "blue" (\n prepend apiSchemas = '
                                      '["MaterialBindingAPI"]\n) {').replace(
        '\nprepend apiSchemas = ["MaterialBindingAPI"]', '')
    (tmp_path / "m.usda").write_text(usda(body))
    scene = load_scene_file(tmp_path / "m.usda")
    colors = {p.name: tuple(scene.material_colors[p.material_ids[0]]) for p in scene.prototypes}
    assert colors == {"/red": (1.0, 0.0, 0.0), "/blue": (0.0, 0.0, 1.0)}


def test_gltf_base_color_and_double_sided(tmp_path):
    doc, blob = gltf_document(None)
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorFactor": [0.25, 0.5, 1.0, 1.0]},
                         "doubleSided": True}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    scene = load_scene_file(write_glb(tmp_path / "m.glb", doc, blob))
    mat = scene.prototypes[0].material_ids[0]
    assert tuple(scene.material_colors[mat]) == (0.25, 0.5, 1.0)
    assert bool(scene.material_double_sided[mat])


def test_gltf_points_and_lines_are_skipped_with_a_warning(tmp_path):
    doc, blob = gltf_document(None)
    doc["meshes"][0]["primitives"].append({"attributes": {"POSITION": 0}, "mode": 1})
    scene = load_scene_file(write_glb(tmp_path / "m.glb", doc, blob))
    assert scene.triangle_count == 12 and any("mode 1" in w for w in scene.warnings)
