"""Scenes by name: procedural benchmark scenes and plain array files.

`load_scene_spec` is what `hiviz render SCENE` and the farm's workers call with a user's string:
- `office:N`: the seed's office block, N x N x N modules by instancing (renderer.scenes.office);
- `office-flat:N`: the same geometry flattened into one mesh (renderers without instancing);
- `tower:N`: the lowest N stories of the tiling paper's 408-story tower (renderer.scenes.tower);
- a path to a `.npz` with arrays `positions` (V, 3), `indices` (T, 3) and optional
  `material_ids` (T,), `colors` (M, 3) and `double_sided` (a bool);
- glTF, USD and scene-pack files, through `renderer.ingest`.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from renderer.pack import PACK_SUFFIXES
from renderer.scene import Scene, single_mesh_scene

# office:33 is the seed's 538M-polygon block (35,937 instances); beyond 64 the instance arrays alone
# pass 12 MB and a render of it is no longer a benchmark anyone waits for.
MAX_OFFICE_N = 64
# office-flat:N stores N^3 x ~15K triangles: N = 10 is 15M triangles, about 300 MB of arrays.
MAX_OFFICE_FLAT_N = 10
TOWER_STORIES = 408  # renderer.scenes.tower.STORIES, kept here so parsing a spec imports nothing

INGEST_SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc", ".usdz", ".zip", *PACK_SUFFIXES)
# The single files whose references are read from the folders around them (not archives).
SCENE_FILE_SUFFIXES = (".glb", ".gltf", ".usd", ".usda", ".usdc")

ACCEPTED = (f"office:N (1 <= N <= {MAX_OFFICE_N}), office-flat:N (1 <= N <= {MAX_OFFICE_FLAT_N}), "
            f"tower:N (1 <= N <= {TOWER_STORIES} stories), "
            f"a .npz of arrays (positions, indices[, material_ids, colors, double_sided]), "
            f"or a scene file ({', '.join(INGEST_SUFFIXES)})")

_PROCEDURAL = re.compile(r"^(office|office-flat|tower):(.*)$")


def is_procedural(spec: str) -> bool:
    """Whether `spec` names a generated scene (`office:N`, `office-flat:N`, `tower:N`)."""
    return isinstance(spec, str) and bool(_PROCEDURAL.match(spec.strip()))


def load_scene_spec(spec: str, root: str | Path | None = None) -> Scene:
    """The scene a user names with `spec` (see the module docstring); ValueError if unknown.

    `root`: for a single glTF or USD file, the folder its references may reach (default: the
    file's own folder), e.g. an asset library whose layers share a `../_common/`."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"empty scene spec; accepted: {ACCEPTED}")
    spec = spec.strip()
    path = Path(spec)
    if root is not None and path.suffix.lower() not in SCENE_FILE_SUFFIXES:
        raise ValueError(f"a root folder applies to a glTF or USD file, not to {spec!r}")
    if _PROCEDURAL.match(spec):
        return _builtin(spec)

    suffix = path.suffix.lower()
    if suffix == ".npz":
        return load_npz_scene(path)
    if suffix in INGEST_SUFFIXES:
        from renderer import ingest
        from renderer.ingest.errors import IngestError

        try:
            return ingest.load_scene_file(path, **({} if root is None else {"root": root}))
        except IngestError as exc:  # callers of a spec handle ValueError; the code stays in __cause__
            raise ValueError(f"{spec}: {exc}") from exc
    raise ValueError(f"unknown scene spec {spec!r}; accepted: {ACCEPTED}")


def builtin_cameras(spec: str) -> dict[str, dict]:
    """The camera paths of a built-in scene (`office:N`, `office-flat:N`, `tower:N`), in the
    scene's order, without building its geometry; ValueError if `spec` is not one."""
    kind, n = parse_builtin(spec)
    if kind == "tower":
        from renderer.scenes.tower import tower_cameras

        return tower_cameras(n)
    from renderer.scenes.office import office_cameras

    return office_cameras(n)


def parse_builtin(spec: str) -> tuple[str, int]:
    """`office:6` -> ("office", 6), checking N against the scene's bounds; ValueError if `spec`
    is not a built-in scene or N is out of range."""
    match = _PROCEDURAL.match(spec.strip()) if isinstance(spec, str) else None
    if not match:
        raise ValueError(f"not a built-in scene: {spec!r}")
    kind, arg = match.group(1), match.group(2)
    limit = {"office": MAX_OFFICE_N, "office-flat": MAX_OFFICE_FLAT_N, "tower": TOWER_STORIES}[kind]
    what = "N of stories" if kind == "tower" else "N"
    if not re.fullmatch(r"\d+", arg.strip()):
        raise ValueError(f"{kind}:N needs an integer {what} (1 <= N <= {limit}), got {arg!r}")
    n = int(arg)
    if not 1 <= n <= limit:
        hint = " (office:N instances, for bigger blocks)" if kind == "office-flat" else ""
        raise ValueError(f"{kind}:N needs 1 <= N <= {limit}{' stories' if kind == 'tower' else ''}, "
                         f"got {n}{hint}")
    return kind, n


def _builtin(spec: str) -> Scene:
    kind, n = parse_builtin(spec)
    if kind == "tower":
        from renderer.scenes.tower import tower_scene

        return tower_scene(n)
    from renderer.scenes.office import office_flat_scene, office_scene

    return office_scene(n) if kind == "office" else office_flat_scene(n)


def load_npz_scene(path: str | Path) -> Scene:
    """A one-mesh scene from a `.npz` of arrays (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such scene file: {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable .npz of arrays ({exc})") from None
    missing = [name for name in ("positions", "indices") if name not in arrays]
    if missing:
        raise ValueError(f"{path}: missing array(s) {', '.join(missing)} "
                         f"(has {', '.join(sorted(arrays)) or 'none'})")
    positions, indices = arrays["positions"], arrays["indices"]
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"{path}: positions must be (V, 3), got {positions.shape}")
    if indices.size % 3 or (indices.ndim == 2 and indices.shape[1] != 3) or indices.ndim > 2:
        raise ValueError(f"{path}: indices must be (T, 3), got {indices.shape}")
    if not np.issubdtype(indices.dtype, np.integer):
        raise ValueError(f"{path}: indices must be integers, got {indices.dtype}")
    material_ids = arrays.get("material_ids")
    colors = arrays.get("colors")
    double_sided = bool(np.asarray(arrays["double_sided"]).any()) if "double_sided" in arrays \
        else False
    try:
        return single_mesh_scene(positions, indices, material_ids, colors, double_sided,
                                 name=path.stem)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def save_npz_scene(path: str | Path, scene: Scene) -> None:
    """Write a one-prototype, identity-instance scene as the `.npz` that `load_npz_scene` reads."""
    if len(scene.prototypes) != 1 or scene.instance_count != 1 or not np.allclose(
            scene.instance_transforms[0], np.eye(3, 4)):
        raise ValueError("only a single mesh placed once (e.g. office-flat:N) can be a .npz")
    proto = scene.prototypes[0]
    np.savez(path, positions=proto.positions, indices=proto.indices,
             material_ids=proto.material_ids, colors=scene.material_colors,
             double_sided=np.asarray(bool(scene.material_double_sided.any())))
