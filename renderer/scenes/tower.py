"""A tower like the tiling paper's "Empire State" model (seed, second paper, section 9).

The paper replicated an octree of BSP trees of about 16,000 quadrilaterals "within the shell of a
408-story building resembling the Empire State Building", about 167 million replicated quads, and
rendered it with no outer shell "making it possible to see deep inside" (Figures 4, 6, 7). Here:

- One module is one story of a 16 m x 16 m bay, 4 m floor to floor (the office module's grid,
  built with renderer.scenes.office's MeshBuilder, parts and materials): a floor slab with no
  stairwell holes (its edges closed, since at the building's face they are seen), the office's 16
  columns, four cubicle pods of 3 x 2 cubicles (desks, chairs, monitors, cabinets, plants: the
  office's own cubicles) with a bookcase of books in each cubicle, and ceiling lights. About
  32,000 triangles, i.e. about 16,000 quads (every part is made of quads but for column tubes'
  and plants' facets, so quads are counted as triangles / 2).
- The building is `TIERS`: setbacks in the manner of the Empire State Building (a wide base, a
  long square shaft, a narrow crown, a one-bay mast), each tier a rectangle of bays centred on the
  base, so every bay sits on the module grid of the tier below (stair-free floors line up). 408
  stories, 10,344 module instances of 32,352 triangles: 167.3M quads (334.7M triangles).
- `tower:N` is the lowest N stories of that building (1 <= N <= 408): a building under
  construction, whose top floor has no ceiling.

Deterministic: the office's fixed seed for its cubicles, `RNG_SEED` for the books.
"""

from __future__ import annotations

import math

import numpy as np

from renderer.scene import Prototype, Scene
from renderer.scenes.office import (
    CEILING_Y,
    COLUMN_SEGMENTS,
    CUBICLE_DEPTH,
    CUBICLE_WIDTH,
    EYE_HEIGHT,
    FLOOR_Y,
    MAIN_CORRIDOR_Z,
    MATERIALS,
    MODULE_HEIGHT,
    MODULE_SIZE,
    QUADRANTS,
    SLAB_THICKNESS,
    MeshBuilder,
    _add_columns,
    _add_pod,
    rotate_y,
    translate,
)
from renderer.scenes.office import RNG_SEED as OFFICE_RNG_SEED

STORIES = 408
RNG_SEED = 1996  # "Naked Empire", the paper's animation of this model

# (first story, last story, bays along x, bays along z), stories counted from 1 at the ground.
TIERS: tuple[tuple[int, int, int, int], ...] = (
    (1, 20, 11, 7),     # the base, five stories in the real building
    (21, 36, 9, 7),     # the first setback
    (37, 336, 5, 5),    # the shaft, to the 86th floor in the real building
    (337, 352, 5, 3),   # the crown
    (353, 408, 1, 1),   # the mast
)
FOV_Y = 60.0
NEAR = 0.5


# --- The module ------------------------------------------------------------------------------

def _add_closed_slab(mb: MeshBuilder, cell: float = 2.0) -> None:
    """The floor slab on a `cell` grid: carpet on top, ceiling underneath, concrete edges.

    The edges are emitted on the module boundary (the office hides them there): at the
    building's face they are what one sees of a floor. Between two bays the edge faces of
    neighbours are back to back inside the joined slab, never both in front of an eye.
    """
    n = round(MODULE_SIZE / cell)
    for i in range(n):
        for j in range(n):
            lo, hi = (i * cell, 0.0, j * cell), ((i + 1) * cell, SLAB_THICKNESS, (j + 1) * cell)
            mb.box("slab", lo, hi, "carpet", skip=("-y", "+x", "-x", "+z", "-z"))
            mb.box("slab", lo, hi, "ceiling", skip=("+y", "+x", "-x", "+z", "-z"))
            edges = {"-x": i == 0, "+x": i == n - 1, "-z": j == 0, "+z": j == n - 1}
            if any(edges.values()):
                mb.box("slab", lo, hi, "concrete",
                       skip=("+y", "-y") + tuple(k for k, on in edges.items() if not on))


def _add_lights(mb: MeshBuilder) -> None:
    """Light panels under the ceiling over the whole plan (no stairwells in a tower story)."""
    half_x, half_z, depth = 0.3, 0.6, 0.06
    for x in np.arange(1.0, MODULE_SIZE, 2.0):
        for z in (2.0, 5.0, 8.0, 11.0, 14.0):
            mb.box("light", (x - half_x, CEILING_Y - depth, z - half_z),
                   (x + half_x, CEILING_Y, z + half_z), "light", skip=("+y",))


def _cubicle_frames(quadrant: tuple[float, float, float, float]) -> list[np.ndarray]:
    """The cubicle frames of `_add_pod`'s pod in `quadrant` (the same arithmetic)."""
    qx0, qx1, qz0, qz1 = quadrant
    x0 = (qx0 + qx1) / 2 - 1.5 * CUBICLE_WIDTH
    z0 = (qz0 + qz1) / 2 - CUBICLE_DEPTH
    xs = [x0 + i * CUBICLE_WIDTH for i in range(4)]
    zs = [z0, z0 + CUBICLE_DEPTH, z0 + 2 * CUBICLE_DEPTH]
    frames = []
    for i in range(3):
        frames.append(translate(xs[i], FLOOR_Y, zs[0]))
        frames.append(translate(xs[i + 1], FLOOR_Y, zs[2]) @ rotate_y(math.pi))
    return frames


def _add_bookcase(mb: MeshBuilder, place: np.ndarray, rng: np.random.Generator) -> None:
    """A bookcase against the cubicle's left partition, between the plant and the chair.

    Cubicle frame (office._add_cubicle): x across [0, 2.1], z from the open front; the plant
    reaches z = 0.54, the chair stays at x > 0.5, the partition's inner face is at x = 0.03.
    """
    x0, x1, z0, z1, top = 0.045, 0.39, 0.62, 1.52, 1.20
    mb.box("bookcase", (x0, -0.01, z0), (x1, top, z0 + 0.02), "wood", place)  # sides
    mb.box("bookcase", (x0, -0.01, z1 - 0.02), (x1, top, z1), "wood", place)
    mb.box("bookcase", (x0, -0.01, z0 + 0.01), (x0 + 0.015, top - 0.01, z1 - 0.01), "wood", place)
    shelves = (0.08, 0.45, 0.82)
    for y in shelves + (top - 0.02,):
        mb.box("bookcase", (x0 + 0.01, y - 0.02, z0 + 0.01), (x1 - 0.005, y, z1 - 0.01), "wood", place)
    for y in shelves:
        z = z0 + 0.035
        while True:
            thick = 0.035 + 0.07 * float(rng.random())
            if z + thick > z1 - 0.035:
                break
            height = 0.18 + 0.12 * float(rng.random())
            depth = 0.18 + 0.08 * float(rng.random())
            # The bottom sinks into the shelf board: not emitted.
            mb.box("book", (x0 + 0.03, y - 0.005, z), (x0 + 0.03 + depth, y + height, z + thick),
                   "paper" if rng.random() < 0.5 else "upholstery", place, skip=("-y",))
            z += thick + 0.02


def _build_module(column_segments: int = COLUMN_SEGMENTS, parts_on_floor: bool = False):
    mb = MeshBuilder()
    _add_closed_slab(mb)
    _add_columns(mb, column_segments)
    office_rng = np.random.default_rng(OFFICE_RNG_SEED)
    book_rng = np.random.default_rng(RNG_SEED)
    for name in ("q00", "q10", "q01", "q11"):
        _add_pod(mb, QUADRANTS[name], office_rng)
        for place in _cubicle_frames(QUADRANTS[name]):
            _add_bookcase(mb, place, book_rng)
    _add_lights(mb)
    positions, indices, materials = mb.arrays()
    if parts_on_floor:
        positions = _stand_on_floor(positions, indices, mb)
    for array in (positions, indices, materials):
        array.setflags(write=False)
    return positions, indices, materials, mb


def _stand_on_floor(positions: np.ndarray, indices: np.ndarray, mb: MeshBuilder) -> np.ndarray:
    """The module with its parts standing on the floor instead of sinking into the slab.

    Every vertex of a part other than the slab that lies below the floor's top is raised to it
    (parts share no vertices, so nothing else moves). A part's bottom then lies in the floor's
    plane, facing down: back-facing from above and hidden by the slab from below. The columns
    then run from the floor up. For benchmarks only (bench/tiling.py, part "modeling"): the BSP
    tree's splits of a module depend on it (ARCHITECTURE.md, departures).
    """
    raised = positions.copy()
    above = np.zeros(len(positions), dtype=bool)
    for part in mb.parts:
        if part.kind != "slab":
            above[indices[part.tri_start:part.tri_end].ravel()] = True
    below = above & (raised[:, 1] < FLOOR_Y)
    raised[below, 1] = FLOOR_Y
    return raised


_MODULE_CACHE: dict[tuple[int, bool], tuple] = {}


def tower_module(column_segments: int = COLUMN_SEGMENTS,
                 parts_on_floor: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One story of one bay: (positions (V,3) f32, indices (T,3) u32, material_ids (T,) u32).

    The defaults are the benchmark's module; the other arguments give its variants for the
    modeling benchmark (columns of fewer sides, parts standing on the floor).
    """
    if not isinstance(column_segments, (int, np.integer)) or column_segments < 3:
        raise ValueError(f"columns need at least 3 sides, got {column_segments!r}")
    key = (column_segments, parts_on_floor)
    if key not in _MODULE_CACHE:
        _MODULE_CACHE[key] = _build_module(column_segments, parts_on_floor)
    positions, indices, materials, _ = _MODULE_CACHE[key]
    return positions, indices, materials


# --- The building ----------------------------------------------------------------------------

def _check_stories(n: int) -> None:
    if not isinstance(n, (int, np.integer)) or not 1 <= n <= STORIES:
        raise ValueError(f"a tower has 1 to {STORIES} stories, got {n!r}")


def bays(story: int) -> tuple[int, int]:
    """(bays along x, bays along z) of `story` (1-based)."""
    for first, last, nx, nz in TIERS:
        if first <= story <= last:
            return nx, nz
    raise ValueError(f"story {story} is not in 1..{STORIES}")


def base_size() -> tuple[float, float]:
    """The base's extent in x and z (m): the building is centred on x = z = 0."""
    _, _, nx, nz = TIERS[0]
    return nx * MODULE_SIZE, nz * MODULE_SIZE


def module_offsets(n: int) -> np.ndarray:
    """(instances, 3) float32 world positions of the bays of the lowest n stories, story by story."""
    _check_stories(n)
    out = []
    for story in range(1, n + 1):
        nx, nz = bays(story)
        i, k = np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij")
        x = (i.ravel() - nx / 2) * MODULE_SIZE
        z = (k.ravel() - nz / 2) * MODULE_SIZE
        y = np.full(x.shape, (story - 1) * MODULE_HEIGHT)
        out.append(np.column_stack([x, y, z]))
    return np.concatenate(out).astype(np.float32)


def tower_scene(n: int = STORIES, column_segments: int = COLUMN_SEGMENTS,
                parts_on_floor: bool = False) -> Scene:
    """The lowest n stories of the tower: one prototype, one translated instance per bay.

    `column_segments` and `parts_on_floor` make the modeling benchmark's variants (tower_module).
    """
    _check_stories(n)
    positions, indices, materials = tower_module(column_segments, parts_on_floor)
    offsets = module_offsets(n)
    transforms = np.zeros((len(offsets), 3, 4), dtype=np.float32)
    transforms[:, :, :3] = np.eye(3, dtype=np.float32)
    transforms[:, :, 3] = offsets
    colors = np.array([c for _, c in MATERIALS], dtype=np.float32)
    return Scene(
        prototypes=[Prototype(positions, indices, materials, name="tower_story")],
        instance_prototypes=np.zeros(len(offsets), dtype=np.uint32),
        instance_transforms=transforms,
        material_colors=colors,
        material_double_sided=np.zeros(len(colors), dtype=bool),
        material_names=[name for name, _ in MATERIALS],
        cameras=tower_cameras(n),
        name=f"tower:{n}" + _variant_suffix(column_segments, parts_on_floor),
    )


def _variant_suffix(column_segments: int, parts_on_floor: bool) -> str:
    """How a variant's name tells it from the benchmark's tower (tower_module)."""
    parts = ([f"{column_segments}-sided columns"] if column_segments != COLUMN_SEGMENTS else []) + \
            (["parts on the floor"] if parts_on_floor else [])
    return f" ({', '.join(parts)})" if parts else ""


# --- Cameras ---------------------------------------------------------------------------------

def _far(n: int) -> float:
    bx, bz = base_size()
    return float(math.ceil(2.0 * math.hypot(n * MODULE_HEIGHT, bx, bz) + 200.0))


def _path(eye, target, n: int) -> dict:
    key = {"time": 0.0, "position": [round(float(v), 4) for v in eye],
           "look_at": [round(float(v), 4) for v in target], "up": [0.0, 1.0, 0.0],
           "fov_y": FOV_Y, "near": NEAR, "far": _far(n)}
    return {"version": 1, "fps": 24, "frames": [0, 0], "interpolation": "linear", "keys": [key]}


def tower_cameras(n: int) -> dict[str, dict]:
    """The cameras of tower:N, in order (the first is the default)."""
    return {"exterior": exterior_camera(n), "interior": interior_camera(n)}


def exterior_camera(n: int) -> dict:
    """Outside, at eye height off a corner of the base, looking up along the building's face.

    With no shell, the view runs into every story it passes: floors edge-on near the horizon,
    ceilings and the underside of setbacks above, and the shaft rising out of the frame.
    """
    _check_stories(n)
    bx, bz = base_size()
    height = n * MODULE_HEIGHT
    up_to = min(height, 240.0)  # the point looked at: up to 60 stories over the corner
    near = max(up_to / 240.0, 0.2)  # a short tower is looked at from closer
    eye = (0.5 * bx + 40.0 * near, EYE_HEIGHT, 0.5 * bz + 60.0 * near)
    target = (0.15 * bx, 0.6 * up_to, 0.1 * bz)
    return _path(eye, target, n)


def interior_camera(n: int) -> dict:
    """Inside, in the main corridor of the middle story, looking along it (seed Figure 4)."""
    _check_stories(n)
    story = (n + 1) // 2
    nx, nz = bays(story)
    floor_y = (story - 1) * MODULE_HEIGHT + FLOOR_Y
    x0 = (-nx / 2) * MODULE_SIZE
    z = (nz // 2 - nz / 2) * MODULE_SIZE + sum(MAIN_CORRIDOR_Z) / 2
    eye = (x0 + 2.0, floor_y + EYE_HEIGHT, z)
    return _path(eye, (eye[0] + 30.0, eye[1] - 1.0, eye[2]), n)
