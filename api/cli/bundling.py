"""`hiviz submit FILE`: a scene file and the files it references, as the one upload the API takes.

An upload is read alone (nothing outside it is ever opened), so a `.gltf` whose buffers and
images are files beside it, or a USD layer with sublayers, references and textures, goes up as a
`.zip` named like the scene, holding it at the top and its dependencies at their relative paths.
Dependencies outside the scene's folder are refused here, as the server would refuse them.
"""

from __future__ import annotations

import json
import os
import tempfile
import urllib.parse
import zipfile
from pathlib import Path

USD_SUFFIXES = (".usd", ".usda", ".usdc")


class BundleError(ValueError):
    """The scene's dependencies cannot be packed into one upload."""


def dependencies(scene: Path) -> list[Path]:
    """The local files `scene` (a .gltf or a USD layer) references, as absolute paths."""
    suffix = scene.suffix.lower()
    if suffix == ".gltf":
        return _gltf_dependencies(scene)
    if suffix in USD_SUFFIXES:
        return _usd_dependencies(scene)
    return []


def _gltf_dependencies(scene: Path) -> list[Path]:
    try:
        doc = json.loads(scene.read_text(encoding="utf-8-sig"))
    except (OSError, ValueError) as exc:
        raise BundleError(f"{scene.name}: not a readable glTF file ({exc})") from None
    uris = [item.get("uri") for key in ("buffers", "images") for item in doc.get(key) or []
            if isinstance(item, dict)]
    return [_absolute(scene.parent / urllib.parse.unquote(u)) for u in uris
            if isinstance(u, str) and u and not u.startswith("data:")]


def _absolute(path: Path) -> Path:
    """The path as referenced, made absolute and normalised but not resolved: a reference
    through a symbolic link keeps its name in the archive."""
    return Path(os.path.normpath(os.path.abspath(path)))


def _usd_dependencies(scene: Path) -> list[Path]:
    from pxr import UsdUtils

    layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(str(scene))
    paths = [Path(layer.realPath) for layer in layers if layer.realPath] + [Path(a) for a in assets]
    return [_absolute(p) for p in paths if p.resolve() != scene.resolve()]


def upload_file(scene: Path, workdir: Path) -> tuple[Path, int]:
    """The file to upload for `scene` and how many files it references: itself when none, else a
    zip in `workdir` named like it, with the scene at the top and its dependencies at their
    relative paths. (A reference to a missing file is left for the server to name.)"""
    scene = _absolute(scene)
    deps = sorted({p for p in dependencies(scene) if p.is_file()})
    if not deps:
        return scene, 0
    folder = scene.parent
    # Inside the folder by name and by what the name leads to (a link out of it is outside).
    outside = [p for p in deps if folder not in p.parents
               or folder.resolve() not in p.resolve().parents]
    if outside:
        raise BundleError(f"{scene.name} references {outside[0]}, outside its folder {folder}: "
                          "an upload holds only what is under the scene's folder; zip the scene "
                          "with its files yourself, keeping it at the top")
    archive = workdir / f"{scene.stem}.zip"
    with zipfile.ZipFile(archive, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.write(scene, scene.name)
        for path in deps:
            z.write(path, path.relative_to(folder).as_posix())
    return archive, len(deps)


def temporary_folder() -> tempfile.TemporaryDirectory:
    return tempfile.TemporaryDirectory(prefix="hiviz-upload-")
