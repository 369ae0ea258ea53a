"""`hiviz ingest` and `hiviz inspect` through the real typer app."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from api.cli import _register_all, app
from renderer.pack import open_pack
from tests.ingest.hostile import write_gltf
from tests.ingest.library import library_scene

_register_all()
runner = CliRunner()


def test_ingest_then_inspect_the_pack(data, tmp_path):
    source = data / "openusd/testUsdAbcCamera/testShotFlattened.usd"
    result = runner.invoke(app, ["ingest", str(source), "-o", str(tmp_path / "s.pack")])
    assert result.exit_code == 0, result.output
    scene, blob = open_pack(tmp_path / "s.pack")
    assert scene.triangle_count == 504 and blob.size > 0
    result = runner.invoke(app, ["inspect", str(tmp_path / "s.pack"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert (summary["triangles"], summary["instances"], summary["prototypes"]) == (504, 42, 1)
    assert summary["cameras"]["/World/main_cam"]["frames"] == [1, 20]
    assert summary["pack"]["octrees"] is True


def test_inspect_a_bundle_in_text(data):
    result = runner.invoke(app, ["inspect", str(data / "gltf-khronos/Cameras/Cameras.gltf")])
    assert result.exit_code == 0, result.output
    assert "triangles   2 rendered" in result.output and "orthographic" in result.output


def test_ingest_refusal_exits_2_with_the_reason(data, tmp_path):
    bad = data / "malformed/assimp/IndexOutOfRange/IndexOutOfRange.gltf"
    result = runner.invoke(app, ["ingest", str(bad), "-o", str(tmp_path / "s.pack")])
    assert result.exit_code == 2
    assert "out of range" in result.output and "invalid_geometry" in result.output
    assert not (tmp_path / "s.pack").exists()


def test_root_lets_a_local_scene_reach_its_library_and_no_further(tmp_path):
    scene = library_scene(tmp_path / "library")
    refused = runner.invoke(app, ["inspect", str(scene)])
    assert refused.exit_code == 2
    assert "outside the bundle" in refused.output and "--root" in refused.output
    # A root below the library folder still confines the references.
    inner = runner.invoke(app, ["inspect", str(scene), "--root", str(scene.parent)])
    assert inner.exit_code == 2 and "outside the bundle" in inner.output

    result = runner.invoke(app, ["inspect", str(scene), "--root", str(tmp_path / "library"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["triangles"] == 1
    result = runner.invoke(app, ["ingest", str(scene), "--root", str(tmp_path / "library"),
                                 "-o", str(tmp_path / "tri.pack")])
    assert result.exit_code == 0, result.output
    assert open_pack(tmp_path / "tri.pack")[0].triangle_count == 1
    # The scene file must lie under its root.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    outside = runner.invoke(app, ["inspect", str(scene), "--root", str(elsewhere)])
    assert outside.exit_code == 2 and "not inside the bundle root" in outside.output


def test_inspect_refuses_an_npz_a_render_would_refuse(tmp_path):
    """An index past the vertices passed `hiviz inspect`, then failed the render (found by the
    docs helper)."""
    import numpy as np

    np.savez(tmp_path / "bad.npz", positions=np.zeros((3, 3), np.float32), indices=np.array([[0, 1, 9]]))
    result = runner.invoke(app, ["inspect", str(tmp_path / "bad.npz")])
    assert result.exit_code == 2 and "indices must lie in 0..2" in result.output


def test_ingest_to_a_folder_or_into_a_missing_folder_exits_2_leaving_nothing(tmp_path):
    """Both gave a traceback, and a folder left a `NAME.pack.tmpPID` file beside it."""
    scene = write_gltf(tmp_path / "scene.gltf")
    (tmp_path / "out.pack").mkdir()
    result = runner.invoke(app, ["ingest", str(scene), "-o", str(tmp_path / "out.pack")])
    assert result.exit_code == 2 and "is a folder" in result.output, result.output
    result = runner.invoke(app, ["ingest", str(scene), "-o", str(tmp_path / "no" / "x.pack")])
    assert result.exit_code == 2 and "does not exist" in result.output, result.output
    assert "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cube.bin", "out.pack", "scene.gltf"]
    assert not any((tmp_path / "out.pack").iterdir())


def test_float32_overflow_is_refused_alike_by_ingest_and_inspect(tmp_path):
    """A translation of 1e39 (finite in float64 only): ingest crashed in the octree build and
    inspect showed bounds 0..0."""
    scene = write_gltf(tmp_path / "scene.gltf", nodes=[{"mesh": 0, "translation": [1e39, 0, 0]}])
    for args in (["ingest", str(scene), "-o", str(tmp_path / "s.pack")], ["inspect", str(scene)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert "no renderable triangles" in result.output and "not finite" in result.output
    assert not (tmp_path / "s.pack").exists()
