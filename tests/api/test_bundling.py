"""`hiviz submit FILE` packs a scene file with what it references (api/cli/bundling.py)."""

from __future__ import annotations

import json
import os
import zipfile

import pytest

from api.cli.bundling import BundleError, upload_file


def _gltf(path, uri):
    path.write_text(json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": uri, "byteLength": 1}]}))
    return path


def test_a_reference_through_a_link_keeps_its_name_and_a_link_out_is_refused(tmp_path):
    """Names were resolved through symbolic links, so the zip held the link's target under the
    target's name and the server missed the buffer the scene names (found by the reviewing
    helper)."""
    scene_dir = tmp_path / "shot"
    scene_dir.mkdir()
    (scene_dir / "real.bin").write_bytes(b"x")
    os.symlink("real.bin", scene_dir / "data.bin")
    upload, referenced = upload_file(_gltf(scene_dir / "a.gltf", "data.bin"), tmp_path)
    assert referenced == 1 and zipfile.ZipFile(upload).namelist() == ["a.gltf", "data.bin"]
    (tmp_path / "secret.bin").write_bytes(b"s")
    os.symlink("../secret.bin", scene_dir / "esc.bin")
    with pytest.raises(BundleError, match="outside its folder"):
        upload_file(_gltf(scene_dir / "b.gltf", "esc.bin"), tmp_path)


def test_a_scene_without_references_goes_as_it_is(tmp_path):
    scene = _gltf(tmp_path / "c.gltf", "data:application/octet-stream;base64,AA==")
    assert upload_file(scene, tmp_path) == (scene, 0)
