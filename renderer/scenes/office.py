"""The seed's office benchmark model (Greene-Kass-Miller 1993, section 4) as a procedural module.

One module is one office floor, 16 m x 16 m in plan and 4 m tall, of about 15,000 triangles:
cubicles with low partition walls (1.35 m, so a standing eye at 1.7 m sees over them across the
floor), desks, chairs and monitors, thin tessellated support columns, two large open stairwells
with stairs and railings, and ceiling lights. The module is replicated n x n x n by instancing
(`office_scene`); n = 33 gives the seed's half-billion triangles from one stored prototype.

Module layout (meters, right-handed, +Y up; the module occupies x, z in [0, 16], y in [0, 4]):

- Floor slab y in [0, 0.3]: its top (carpet) is this floor, its underside (ceiling material) is
  the ceiling of the module below. It spans the whole plan, so slabs of neighbouring modules meet
  edge to edge; the faces on the module boundary are not emitted (they would be coplanar with the
  neighbour's and are hidden inside the joined slab), and the slab is tessellated on one grid so
  both sides of a boundary have the same vertices (no T-junctions, no cracks).
- Corridors that run across module boundaries, so sight lines go deep into the block: the main
  corridor z in [7, 9] along x, a cross corridor x in [7.2, 8.8] along z, and 0.8 m walkways along
  the four module edges (1.6 m corridors once tiled).
- Four quadrants: two cubicle pods (3 x 2 cubicles of 2.1 m x 2.6 m) and, diagonally, two
  stairwells: holes of 5.2 m x 5.0 m in the slab (so one sees onto the floors above and below),
  each with a straight flight of 19 steps (0.2 m risers; the upper slab's edge is the 20th) that
  rises from this floor to the one above, and guard rails around the hole.
- Columns: 16 tubes of radius 0.15 m at corridor crossings, running y in [0, 4] with no caps, so
  they continue seamlessly into the modules above and below.
- Ceiling lights hang under the ceiling (their hidden top face is not emitted).

Rules that keep the mesh clean: every part is a convex primitive (box, prism, cylinder,
icosahedron) with outward counter-clockwise triangles; parts that touch overlap by a centimetre
or two instead (a wall's end sits inside a post, a leg's top inside the desk top, feet inside the
slab), so no two faces are coplanar and overlapping (no z-fighting). Parts that stand on a floor
sink into the slab. The head of each flight (top step, stringers, handrail) rises above the
module's top; it is cut there and folded down one pitch into the same module (the module below's
flight arriving), so the block is unchanged and the module's bounds are exactly its grid cell.
Everything is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from renderer.scene import Prototype, Scene

# --- Dimensions ----------------------------------------------------------------------------------

MODULE_SIZE = 16.0  # plan pitch in x and z (m)
MODULE_HEIGHT = 4.0  # vertical pitch (m): floor to floor
SLAB_THICKNESS = 0.3
FLOOR_Y = SLAB_THICKNESS  # top of this module's floor
CEILING_Y = MODULE_HEIGHT  # underside of the slab of the module above
EYE_HEIGHT = 1.7  # above the floor

WALL_HEIGHT = 1.35  # cubicle partitions: below eye height, so one sees over them
WALL_HALF_THICKNESS = 0.03
POST_HALF = 0.04
POST_HEIGHT = 1.40

CUBICLE_WIDTH = 2.1  # along x
CUBICLE_DEPTH = 2.6  # along z, from the open front to the spine wall
RETURN_LENGTH = 0.8  # the short front wall at each cubicle's entrance

COLUMN_RADIUS = 0.15
COLUMN_SEGMENTS = 32

RISER = 0.2
STEPS = 19  # the upper slab's edge is the 20th riser: 20 x 0.2 m = MODULE_HEIGHT
STAIR_WIDTH = 1.5

MAIN_CORRIDOR_Z = (7.0, 9.0)
CROSS_CORRIDOR_X = (7.2, 8.8)
EDGE_WALKWAY = 0.8

# Quadrants between the corridors: (x0, x1, z0, z1).
QUADRANTS = {
    "q00": (EDGE_WALKWAY, CROSS_CORRIDOR_X[0], EDGE_WALKWAY, MAIN_CORRIDOR_Z[0]),
    "q10": (CROSS_CORRIDOR_X[1], MODULE_SIZE - EDGE_WALKWAY, EDGE_WALKWAY, MAIN_CORRIDOR_Z[0]),
    "q01": (EDGE_WALKWAY, CROSS_CORRIDOR_X[0], MAIN_CORRIDOR_Z[1], MODULE_SIZE - EDGE_WALKWAY),
    "q11": (CROSS_CORRIDOR_X[1], MODULE_SIZE - EDGE_WALKWAY, MAIN_CORRIDOR_Z[1],
            MODULE_SIZE - EDGE_WALKWAY),
}
HOLE_MARGIN = 0.6  # walkway between a stairwell hole and the corridors around its quadrant
# Stairwell holes (x0, x1, z0, z1), one in each of two diagonal quadrants.
HOLES = tuple(
    (q[0] + HOLE_MARGIN, q[1] - HOLE_MARGIN, q[2] + HOLE_MARGIN, q[3] - HOLE_MARGIN)
    for q in (QUADRANTS["q10"], QUADRANTS["q01"])
)
POD_QUADRANTS = ("q00", "q11")

COLUMN_SITES = (
    # around the module corner (four modules meet there once tiled)
    (0.3, 0.3), (15.7, 0.3), (0.3, 15.7), (15.7, 15.7),
    # around the centre crossing of the main and cross corridors
    (7.45, 6.75), (8.55, 6.75), (7.45, 9.25), (8.55, 9.25),
    # where the main corridor meets the edge walkways
    (0.3, 6.75), (0.3, 9.25), (15.7, 6.75), (15.7, 9.25),
    # where the cross corridor meets the edge walkways
    (7.45, 0.3), (8.55, 0.3), (7.45, 15.7), (8.55, 15.7),
)

MATERIALS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("carpet", (0.30, 0.33, 0.40)),
    ("ceiling", (0.85, 0.85, 0.82)),
    ("concrete", (0.55, 0.55, 0.53)),
    ("partition", (0.42, 0.52, 0.62)),
    ("aluminium", (0.75, 0.76, 0.78)),
    ("wood", (0.62, 0.45, 0.28)),
    ("plastic", (0.08, 0.08, 0.10)),
    ("screen", (0.15, 0.30, 0.55)),
    ("light", (1.00, 1.00, 0.95)),
    ("foliage", (0.15, 0.42, 0.15)),
    ("terracotta", (0.60, 0.30, 0.20)),
    ("paper", (0.88, 0.88, 0.84)),
    ("column", (0.80, 0.79, 0.76)),
    ("upholstery", (0.55, 0.12, 0.10)),
    ("steel", (0.40, 0.42, 0.45)),
)
MATERIAL_INDEX = {name: i for i, (name, _) in enumerate(MATERIALS)}

RNG_SEED = 1993  # the seed paper's year: chair turns and book heights come from this


# --- Transforms (4x4, affine) ---------------------------------------------------------------------

def translate(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def rotate_y(angle: float) -> np.ndarray:
    """Rotation about +Y by `angle` radians (right-handed: +X turns towards -Z)."""
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[0, 0], m[0, 2], m[2, 0], m[2, 2] = c, s, -s, c
    return m


def _box_matrix(lo, hi) -> np.ndarray:
    """The affine map of the unit cube [-1, 1]^3 onto the axis-aligned box [lo, hi]."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    m = np.diag([*((hi - lo) / 2), 1.0])
    m[:3, 3] = (hi + lo) / 2
    return m


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross is slow for many small calls)."""
    return np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])


def _clip_polygon(poly: np.ndarray, side: float) -> np.ndarray:
    """The part of a convex polygon with side * (MODULE_HEIGHT - y) >= 0 (Sutherland-Hodgman)."""
    eps = 1e-9
    dist = side * (MODULE_HEIGHT - poly[:, 1])
    out = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        da, db = dist[k], dist[(k + 1) % len(poly)]
        if da >= -eps:
            out.append(a)
        if (da > eps and db < -eps) or (da < -eps and db > eps):
            cut = a + (b - a) * (da / (da - db))
            cut[1] = MODULE_HEIGHT  # exactly on the cut, so both pieces share the vertex
            out.append(cut)
    kept = [p for i, p in enumerate(out) if i == 0 or np.abs(p - out[i - 1]).max() > eps]
    if len(kept) > 1 and np.abs(kept[0] - kept[-1]).max() <= eps:
        kept.pop()
    return np.asarray(kept).reshape(-1, 3)


# --- Mesh builder --------------------------------------------------------------------------------

# Unit cube faces: (axis, sign) -> 4 corners in counter-clockwise order seen from outside.
_CUBE_FACES: dict[str, list[tuple[int, int, int]]] = {}
for _axis, _name in enumerate("xyz"):
    _b, _c = (_axis + 1) % 3, (_axis + 2) % 3
    for _sign, _label in ((1, "+"), (-1, "-")):
        quad = []
        for bc in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            corner = [0, 0, 0]
            corner[_axis], corner[_b], corner[_c] = _sign, bc[0], bc[1]
            quad.append(tuple(corner))
        _CUBE_FACES[_label + _name] = quad if _sign > 0 else quad[::-1]


@dataclass
class Part:
    """One convex primitive of the module: its triangles and the planes of its full solid.

    `planes` (F, 4) are (normal, offset) with outward normals of the complete convex solid, also
    for faces that were not emitted, so "is this point inside the part" is `planes @ [p, 1] < 0`.
    """

    kind: str
    tri_start: int
    tri_end: int
    planes: np.ndarray
    center: np.ndarray  # a point strictly inside the solid (mean of its face corners)
    closed: bool  # every face emitted: the triangles bound a solid


@dataclass
class MeshBuilder:
    positions: list[np.ndarray] = field(default_factory=list)
    indices: list[np.ndarray] = field(default_factory=list)
    materials: list[np.ndarray] = field(default_factory=list)
    parts: list[Part] = field(default_factory=list)
    vertex_count: int = 0
    triangle_count: int = 0

    def _emit(self, kind: str, verts: np.ndarray, faces: list[list[int]], face_emitted: list[bool],
              material: str, transform: np.ndarray) -> None:
        """Add a convex solid given in local coordinates by its vertices and polygon faces.

        What reaches above the module top (the head of a flight of stairs, its handrail) is cut
        off there and folded down by one pitch: the module above holds the same part at that
        place, so the block is unchanged and the module fits its grid cell exactly.
        """
        world = verts @ transform[:3, :3].T + transform[:3, 3]
        flip = np.linalg.det(transform[:3, :3]) < 0  # a mirror turns faces inside out
        polys = [world[face[::-1] if flip else face] for face in faces]
        first3 = np.array([poly[:3] for poly in polys])
        normals = _cross(first3[:, 1] - first3[:, 0], first3[:, 2] - first3[:, 0])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        planes = np.column_stack([normals, -np.einsum("ij,ij->i", normals, first3[:, 0])])
        if world[:, 1].max() <= MODULE_HEIGHT + 1e-9:
            self._add_part(kind, polys, face_emitted, planes, material, all(face_emitted))
            return
        # Below the cut; then above it, moved down one pitch. Cut faces are interior: not emitted.
        below = [_clip_polygon(p, 1.0) for p in polys]
        self._add_part(kind, below, face_emitted, np.vstack([planes, [0, 1, 0, -MODULE_HEIGHT]]),
                       material, False)
        above = [_clip_polygon(p, -1.0) - (0.0, MODULE_HEIGHT, 0.0) for p in polys]
        moved = planes.copy()
        moved[:, 3] += planes[:, 1] * MODULE_HEIGHT
        self._add_part(kind, above, face_emitted, np.vstack([moved, [0, -1, 0, 0]]), material,
                       False)

    def _add_part(self, kind: str, polys: list[np.ndarray], face_emitted: list[bool],
                  planes: np.ndarray, material: str, closed: bool) -> None:
        center = np.concatenate([p for p in polys if len(p)]).mean(axis=0)
        corners, tris = [], []
        base = 0
        for poly, emitted in zip(polys, face_emitted):
            if not emitted or len(poly) < 3:
                continue
            corners.append(poly)
            tris.extend((base, base + k, base + k + 1) for k in range(1, len(poly) - 1))
            base += len(poly)
        if tris:
            points = np.concatenate(corners)
            tri_array = np.asarray(tris, dtype=np.int64)
            a, b, c = points[tri_array[:, 0]], points[tri_array[:, 1]], points[tri_array[:, 2]]
            # clipping can leave slivers of zero area
            tris = tri_array[np.linalg.norm(_cross(b - a, c - a), axis=1) > 1e-10]
        if len(tris) == 0:
            return
        points, inverse = np.unique(points, axis=0, return_inverse=True)
        tri_array = inverse.reshape(-1)[tris]
        self.positions.append(points)
        self.indices.append(tri_array + self.vertex_count)
        self.materials.append(np.full(len(tri_array), MATERIAL_INDEX[material], dtype=np.uint32))
        self.parts.append(Part(kind, self.triangle_count, self.triangle_count + len(tri_array),
                               planes, center, closed))
        self.vertex_count += len(points)
        self.triangle_count += len(tri_array)

    def box(self, kind: str, lo, hi, material: str, place: np.ndarray | None = None,
            skip: tuple[str, ...] = ()) -> None:
        """An axis-aligned box [lo, hi] in `place`'s frame; `skip` names hidden faces ("+y")."""
        transform = (np.eye(4) if place is None else place) @ _box_matrix(lo, hi)
        self.cube(kind, transform, material, skip)

    def cube(self, kind: str, transform: np.ndarray, material: str,
             skip: tuple[str, ...] = ()) -> None:
        """The unit cube [-1, 1]^3 mapped by an affine `transform` (any shear or rotation)."""
        corners = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
        lookup = {c: i for i, c in enumerate(corners)}
        names = list(_CUBE_FACES)
        faces = [[lookup[c] for c in _CUBE_FACES[n]] for n in names]
        self._emit(kind, np.asarray(corners, dtype=np.float64), faces,
                   [n not in skip for n in names], material, transform)

    def prism(self, kind: str, profile, z0: float, z1: float, material: str,
              place: np.ndarray | None = None, caps: bool = True) -> None:
        """A convex polygon (counter-clockwise in x-y) extruded along z from z0 to z1."""
        profile = np.asarray(profile, dtype=np.float64)
        k = len(profile)
        verts = np.concatenate([np.column_stack([profile, np.full(k, z0)]),
                                np.column_stack([profile, np.full(k, z1)])])
        faces = [[i, (i + 1) % k, k + (i + 1) % k, k + i] for i in range(k)]
        faces += [list(range(k, 2 * k)), list(range(k - 1, -1, -1))]
        emitted = [True] * k + [caps, caps]
        self._emit(kind, verts, faces, emitted, material, np.eye(4) if place is None else place)

    def cylinder(self, kind: str, center_x: float, center_z: float, radius: float, y0: float,
                 y1: float, segments: int, material: str, place: np.ndarray | None = None,
                 caps: bool = True) -> None:
        """A vertical cylinder (a regular prism) standing on y0."""
        angles = 2 * np.pi * np.arange(segments) / segments
        profile = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
        # local x -> world x, local y -> world -z, local z (extrusion) -> world y: det = +1
        axes = np.array([[1, 0, 0, center_x], [0, 0, 1, 0], [0, -1, 0, center_z], [0, 0, 0, 1]],
                        dtype=np.float64)
        self.prism(kind, profile, y0, y1, material,
                   (np.eye(4) if place is None else place) @ axes, caps)

    def icosahedron(self, kind: str, center, radius: float, material: str,
                    place: np.ndarray | None = None, squash: float = 1.0) -> None:
        phi = (1 + 5 ** 0.5) / 2
        verts = np.array([(-1, phi, 0), (1, phi, 0), (-1, -phi, 0), (1, -phi, 0),
                          (0, -1, phi), (0, 1, phi), (0, -1, -phi), (0, 1, -phi),
                          (phi, 0, -1), (phi, 0, 1), (-phi, 0, -1), (-phi, 0, 1)], dtype=np.float64)
        verts /= np.linalg.norm(verts[0])
        faces = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                 [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                 [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                 [8, 6, 7], [9, 8, 1]]
        local = np.diag([radius, radius * squash, radius, 1.0])
        local[:3, 3] = center
        self._emit(kind, verts, faces, [True] * len(faces), material,
                   (np.eye(4) if place is None else place) @ local)

    def arrays(self):
        positions = np.concatenate(self.positions).astype(np.float32)
        indices = np.concatenate(self.indices).astype(np.uint32)
        materials = np.concatenate(self.materials)
        return positions, indices, materials


# --- The parts of the floor ----------------------------------------------------------------------

def _slab_cuts() -> tuple[np.ndarray, np.ndarray]:
    """Grid lines of the slab: every metre plus the hole edges (both axes)."""
    xs = set(np.arange(0.0, MODULE_SIZE + 0.5, 1.0).tolist())
    zs = set(xs)
    for x0, x1, z0, z1 in HOLES:
        xs.update((x0, x1))
        zs.update((z0, z1))
    return np.array(sorted(xs)), np.array(sorted(zs))


def _in_hole(x: float, z: float) -> bool:
    return any(x0 < x < x1 and z0 < z < z1 for x0, x1, z0, z1 in HOLES)


def _add_slab(mb: MeshBuilder) -> None:
    """The floor slab as grid cells: top and underside always, side walls only facing a hole."""
    xs, zs = _slab_cuts()
    nx, nz = len(xs) - 1, len(zs) - 1
    solid = np.array([[not _in_hole((xs[i] + xs[i + 1]) / 2, (zs[j] + zs[j + 1]) / 2)
                       for j in range(nz)] for i in range(nx)])
    for i in range(nx):
        for j in range(nz):
            if not solid[i, j]:
                continue
            # A side face is emitted only towards a hole; towards a solid cell or the module
            # boundary it is hidden inside the (tiled) slab.
            skip = []
            for name, (di, dj) in (("-x", (-1, 0)), ("+x", (1, 0)), ("-z", (0, -1)),
                                   ("+z", (0, 1))):
                ni, nj = i + di, j + dj
                if not (0 <= ni < nx and 0 <= nj < nz) or solid[ni, nj]:
                    skip.append(name)
            lo, hi = (xs[i], 0.0, zs[j]), (xs[i + 1], SLAB_THICKNESS, zs[j + 1])
            # Top (carpet) and underside (ceiling) differ in material: three boxes' worth of
            # faces from one cell, split so each face gets its own material.
            mb.box("slab", lo, hi, "carpet", skip=tuple(skip) + ("-y", "+x", "-x", "+z", "-z"))
            mb.box("slab", lo, hi, "ceiling", skip=tuple(skip) + ("+y", "+x", "-x", "+z", "-z"))
            sides = tuple(n for n in ("+x", "-x", "+z", "-z") if n not in skip)
            if sides:
                mb.box("slab", lo, hi, "concrete",
                       skip=("+y", "-y") + tuple(n for n in ("+x", "-x", "+z", "-z")
                                                 if n not in sides))


def _add_columns(mb: MeshBuilder, segments: int = COLUMN_SEGMENTS) -> None:
    for x, z in COLUMN_SITES:
        # Open tubes from slab bottom to ceiling: the module above continues them exactly.
        mb.cylinder("column", x, z, COLUMN_RADIUS, 0.0, MODULE_HEIGHT, segments, "column",
                    caps=False)


def _add_lights(mb: MeshBuilder) -> None:
    """Light panels under the ceiling, only where the slab above is solid."""
    half_x, half_z, depth = 0.3, 0.6, 0.06
    for x in np.arange(1.0, MODULE_SIZE, 2.0):
        for z in (2.0, 5.0, 8.0, 11.0, 14.0):
            footprint = [(x + dx, z + dz) for dx in (-half_x - 0.3, half_x + 0.3)
                         for dz in (-half_z - 0.3, half_z + 0.3)]
            if any(_in_hole(px, pz) for px, pz in footprint):
                continue
            mb.box("light", (x - half_x, CEILING_Y - depth, z - half_z),
                   (x + half_x, CEILING_Y, z + half_z), "light", skip=("+y",))


# --- Cubicles -----------------------------------------------------------------------------------

def _add_pod(mb: MeshBuilder, quadrant: tuple[float, float, float, float],
             rng: np.random.Generator) -> None:
    """3 x 2 cubicles back to back along a spine wall; row 0 opens to -z, row 1 to +z."""
    qx0, qx1, qz0, qz1 = quadrant
    x0 = (qx0 + qx1) / 2 - 1.5 * CUBICLE_WIDTH
    z0 = (qz0 + qz1) / 2 - CUBICLE_DEPTH
    xs = [x0 + i * CUBICLE_WIDTH for i in range(4)]
    zs = [z0, z0 + CUBICLE_DEPTH, z0 + 2 * CUBICLE_DEPTH]

    posts = {(x, z) for x in xs for z in zs}
    walls = []
    for i in range(3):
        walls.append(((xs[i], zs[1]), (xs[i + 1], zs[1])))  # spine
        # entrance returns: row 0 from its left post along +x, row 1 (turned) along -x
        walls.append(((xs[i], zs[0]), (xs[i] + RETURN_LENGTH, zs[0])))
        walls.append(((xs[i + 1], zs[2]), (xs[i + 1] - RETURN_LENGTH, zs[2])))
        posts.add((xs[i] + RETURN_LENGTH, zs[0]))
        posts.add((xs[i + 1] - RETURN_LENGTH, zs[2]))
    for x in xs:
        walls.append(((x, zs[0]), (x, zs[1])))
        walls.append(((x, zs[1]), (x, zs[2])))

    for px, pz in sorted(posts):
        mb.box("partition_post", (px - POST_HALF, FLOOR_Y - 0.02, pz - POST_HALF),
               (px + POST_HALF, FLOOR_Y + POST_HEIGHT, pz + POST_HALF), "aluminium")
    # Wall ends sit inside the posts, past the faces of the walls meeting there (no overlaps).
    inset = POST_HALF - 0.005
    for (ax, az), (bx, bz) in walls:
        if az == bz:
            lo = (min(ax, bx) + inset, FLOOR_Y - 0.01, az - WALL_HALF_THICKNESS)
            hi = (max(ax, bx) - inset, FLOOR_Y + WALL_HEIGHT, az + WALL_HALF_THICKNESS)
        else:
            lo = (ax - WALL_HALF_THICKNESS, FLOOR_Y - 0.01, min(az, bz) + inset)
            hi = (ax + WALL_HALF_THICKNESS, FLOOR_Y + WALL_HEIGHT, max(az, bz) - inset)
        mb.box("partition_wall", lo, hi, "partition")

    for i in range(3):
        # Cubicle frame: x across [0, W], z from the open front (0) to the spine (D), y up from
        # the floor. Row 1 is row 0 turned by 180 degrees about its centre.
        row0 = translate(xs[i], FLOOR_Y, zs[0])
        row1 = translate(xs[i + 1], FLOOR_Y, zs[2]) @ rotate_y(math.pi)
        for place in (row0, row1):
            _add_cubicle(mb, place, rng)


def _add_cubicle(mb: MeshBuilder, place: np.ndarray, rng: np.random.Generator) -> None:
    w, d = CUBICLE_WIDTH, CUBICLE_DEPTH
    back = d - POST_HALF  # inner face region of the spine wall is at d - 0.03
    # Desk along the spine: top, two side panels, a modesty panel.
    desk_z0, desk_z1 = back - 0.02 - 0.75, back - 0.02
    mb.box("desk", (0.10, 0.72, desk_z0), (w - 0.10, 0.75, desk_z1), "wood", place)
    for px in (0.12, w - 0.145):
        mb.box("desk", (px, -0.01, desk_z0 + 0.03), (px + 0.025, 0.735, desk_z1 - 0.03),
               "wood", place)
    mb.box("desk", (0.135, 0.30, desk_z1 - 0.08), (w - 0.135, 0.73, desk_z1 - 0.06), "wood", place)

    # Drawer pedestal under the right end of the desk, drawers facing the chair (-z).
    ped_x0, ped_x1, ped_z0 = w - 0.60, w - 0.16, desk_z0 + 0.06
    mb.box("pedestal", (ped_x0, -0.01, ped_z0), (ped_x1, 0.66, desk_z1 - 0.12), "steel", place)
    for y0, y1 in ((0.03, 0.23), (0.25, 0.44), (0.46, 0.64)):
        mb.box("pedestal", (ped_x0 + 0.01, y0, ped_z0 - 0.015), (ped_x1 - 0.01, y1, ped_z0 + 0.01),
               "steel", place)
        cx = (ped_x0 + ped_x1) / 2
        mb.box("pedestal", (cx - 0.08, y1 - 0.05, ped_z0 - 0.035), (cx + 0.08, y1 - 0.03,
               ped_z0 - 0.01), "aluminium", place)

    # Two monitors, keyboard, mouse, phone, a row of books.
    top = 0.75
    for cx in (w / 2 - 0.30, w / 2 + 0.30):
        mb.box("monitor", (cx - 0.11, top - 0.005, desk_z1 - 0.24), (cx + 0.11, top + 0.015,
               desk_z1 - 0.08), "plastic", place)
        mb.box("monitor", (cx - 0.025, top + 0.01, desk_z1 - 0.18), (cx + 0.025, top + 0.20,
               desk_z1 - 0.14), "plastic", place)
        mb.box("monitor", (cx - 0.28, top + 0.15, desk_z1 - 0.22), (cx + 0.28, top + 0.48,
               desk_z1 - 0.17), "plastic", place)
        mb.box("monitor", (cx - 0.265, top + 0.165, desk_z1 - 0.225), (cx + 0.265, top + 0.465,
               desk_z1 - 0.215), "screen", place)
    mb.box("desk_item", (w / 2 - 0.22, top - 0.005, desk_z0 + 0.16), (w / 2 + 0.22, top + 0.02,
           desk_z0 + 0.31), "plastic", place)
    mb.box("desk_item", (w / 2 + 0.30, top - 0.005, desk_z0 + 0.21), (w / 2 + 0.36, top + 0.025,
           desk_z0 + 0.31), "plastic", place)
    mb.box("desk_item", (0.25, top - 0.005, desk_z0 + 0.31), (0.45, top + 0.06, desk_z0 + 0.51),
           "plastic", place)
    for k in range(5):
        bx = w - 0.45 + k * 0.045
        height = 0.20 + 0.10 * float(rng.random())
        mb.box("desk_item", (bx, top - 0.005, desk_z1 - 0.29), (bx + 0.035, top + height,
               desk_z1 - 0.07), "paper", place)

    # A desk lamp at the left end, its head reaching over the desk.
    lamp_x, lamp_z = 0.25, desk_z1 - 0.12
    mb.cylinder("lamp", lamp_x, lamp_z, 0.07, top - 0.005, top + 0.025, 12, "plastic", place)
    mb.box("lamp", (lamp_x - 0.01, top + 0.01, lamp_z - 0.01), (lamp_x + 0.01, top + 0.45,
           lamp_z + 0.01), "aluminium", place)
    mb.box("lamp", (lamp_x - 0.015, top + 0.43, lamp_z - 0.27), (lamp_x + 0.015, top + 0.46,
           lamp_z + 0.02), "aluminium", place)
    mb.box("lamp", (lamp_x - 0.05, top + 0.38, lamp_z - 0.29), (lamp_x + 0.05, top + 0.44,
           lamp_z - 0.17), "plastic", place)

    # Waste bin under the left of the desk, a plant by the entrance, a filing cabinet.
    mb.cylinder("bin", 0.35, desk_z0 + 0.41, 0.12, -0.01, 0.35, 10, "plastic", place)
    mb.cylinder("plant", 0.30, 0.30, 0.15, -0.01, 0.35, 12, "terracotta", place)
    mb.icosahedron("plant", (0.32, 0.62, 0.32), 0.22, "foliage", place, squash=1.3)
    cab_x0, cab_x1, cab_z0, cab_z1 = w - 0.50, w - 0.08, 0.40, 0.90
    mb.box("cabinet", (cab_x0, -0.01, cab_z0), (cab_x1, 1.00, cab_z1), "steel", place)
    for y0, y1 in ((0.04, 0.33), (0.36, 0.65), (0.68, 0.96)):
        mb.box("cabinet", (cab_x0 - 0.015, y0, cab_z0 + 0.02), (cab_x0 + 0.01, y1, cab_z1 - 0.02),
               "steel", place)
        cz = (cab_z0 + cab_z1) / 2
        mb.box("cabinet", (cab_x0 - 0.035, y1 - 0.06, cz - 0.08), (cab_x0 - 0.01, y1 - 0.04,
               cz + 0.08), "aluminium", place)

    # The chair, pulled out from the desk and turned a little.
    chair_z = desk_z0 - 0.45 + 0.15 * float(rng.random())
    yaw = math.radians(-25 + 50 * float(rng.random()))
    _add_chair(mb, place @ translate(w / 2 - 0.1 + 0.2 * float(rng.random()), 0.0, chair_z)
               @ rotate_y(yaw))


def _add_chair(mb: MeshBuilder, place: np.ndarray) -> None:
    """An office chair facing +z: five-star base with casters, gas lift, seat, back, arms."""
    for k in range(5):
        leg = place @ rotate_y(2 * math.pi * k / 5 + 0.3)
        mb.box("chair", (0.045, 0.06, -0.02), (0.30, 0.10, 0.02), "plastic", leg)
        mb.box("chair", (0.255, -0.01, -0.025), (0.295, 0.065, 0.025), "plastic", leg)
    mb.cylinder("chair", 0.0, 0.0, 0.06, 0.055, 0.115, 8, "plastic", place)
    mb.cylinder("chair", 0.0, 0.0, 0.025, 0.11, 0.42, 8, "steel", place)
    mb.box("chair", (-0.24, 0.40, -0.23), (0.24, 0.48, 0.23), "upholstery", place)
    mb.box("chair", (-0.03, 0.42, -0.27), (0.03, 0.75, -0.21), "plastic", place)
    mb.box("chair", (-0.22, 0.60, -0.30), (0.22, 0.98, -0.25), "upholstery", place)
    for sign in (1.0, -1.0):
        xa, xb = sorted((sign * 0.23, sign * 0.26))
        mb.box("chair", (xa, 0.44, -0.05), (xb, 0.67, -0.01), "plastic", place)
        xa, xb = sorted((sign * 0.225, sign * 0.275))
        mb.box("chair", (xa, 0.65, -0.15), (xb, 0.69, 0.10), "plastic", place)


# --- Stairwells ----------------------------------------------------------------------------------

def _add_stairwell(mb: MeshBuilder, hole: tuple[float, float, float, float]) -> None:
    """A straight flight along +x over the hole, from this floor up to the floor above."""
    x0, x1, z0, _ = hole
    tread = (x1 - x0) / STEPS
    slope = RISER / tread
    sz0, sz1 = z0 + 0.07, z0 + 0.07 + STAIR_WIDTH - 0.14  # steps, ends inside the stringers
    for i in range(STEPS):
        # The top step stops a centimetre short of the upper slab's edge (no coplanar faces).
        xb = x0 + (i + 1) * tread if i < STEPS - 1 else x1 - 0.01
        mb.box("stair", (x0 + i * tread, FLOOR_Y + i * RISER, sz0),
               (xb, FLOOR_Y + (i + 1) * RISER, sz1), "concrete")

    # Stringers: slanted beams whose feet rest in the slabs of this floor and the one above.
    def top_line(x: float) -> float:  # 5 cm above the nosings
        return FLOOR_Y + RISER + 0.05 + slope * (x - x0)

    foot, head = x0 - 0.2, x1 + 0.2
    cap_y = MODULE_HEIGHT + 0.25  # inside the upper slab [4.0, 4.3]
    x_cap = x0 + (cap_y - top_line(x0)) / slope
    profile = [(foot, top_line(foot) - 0.35), (head, top_line(head) - 0.35), (head, cap_y),
               (x_cap, cap_y), (foot, top_line(foot))]
    for za in (z0 + 0.02, z0 + STAIR_WIDTH - 0.08):
        mb.prism("stringer", profile, za, za + 0.06, "concrete")

    # Handrail on the open side: posts on the outer stringer, a rail parallel to the nosings.
    rail_z = z0 + STAIR_WIDTH - 0.05
    for i in range(1, STEPS, 3):
        x = x0 + (i + 0.5) * tread
        mb.box("stair_rail", (x - 0.02, top_line(x) - 0.15, rail_z - 0.02),
               (x + 0.02, top_line(x) - 0.05 + 0.95, rail_z + 0.02), "aluminium")
    xa, xb = x0 + 0.5 * tread, x0 + (STEPS - 1.5) * tread
    ya, yb = top_line(xa) - 0.05 + 0.95, top_line(xb) - 0.05 + 0.95
    rail = np.eye(4)
    rail[:3, 0] = ((xb - xa) / 2 + 0.05, (yb - ya) / 2 + 0.05 * slope, 0.0)
    rail[:3, 1] = (0.0, 0.025, 0.0)
    rail[:3, 2] = (0.0, 0.0, 0.025)
    rail[:3, 3] = ((xa + xb) / 2, (ya + yb) / 2, rail_z)
    mb.cube("stair_rail", rail, "aluminium")

    _add_guard_rails(mb, hole)


def _add_guard_rails(mb: MeshBuilder, hole: tuple[float, float, float, float]) -> None:
    """Rails around the hole, open where the flight starts (-x side) and arrives (+x side)."""
    x0, x1, z0, z1 = hole
    off = 0.10
    gap = z0 + STAIR_WIDTH + 0.1
    runs = [((x0 - off, z0 - off), (x1 + off, z0 - off)),
            ((x0 - off, z1 + off), (x1 + off, z1 + off)),
            ((x0 - off, gap), (x0 - off, z1 + off)),
            ((x1 + off, gap), (x1 + off, z1 + off))]
    posts = set()
    for (ax, az), (bx, bz) in runs:
        length = math.hypot(bx - ax, bz - az)
        count = max(1, math.ceil(length / 1.2))
        posts.update((round(ax + (bx - ax) * k / count, 6), round(az + (bz - az) * k / count, 6))
                     for k in range(count + 1))
    for px, pz in sorted(posts):
        mb.box("guard_rail", (px - 0.03, FLOOR_Y - 0.02, pz - 0.03),
               (px + 0.03, FLOOR_Y + 1.07, pz + 0.03), "aluminium")
    end = 0.027  # rail ends inside the end posts, past the other rail of a corner
    for (ax, az), (bx, bz) in runs:
        for y, half in ((1.05, 0.025), (0.55, 0.015)):
            if az == bz:
                lo = (min(ax, bx) + end, FLOOR_Y + y - half, az - half)
                hi = (max(ax, bx) - end, FLOOR_Y + y + half, az + half)
            else:
                lo = (ax - half, FLOOR_Y + y - half, min(az, bz) + end)
                hi = (ax + half, FLOOR_Y + y + half, max(az, bz) - end)
            mb.box("guard_rail", lo, hi, "aluminium")


# --- Public API ----------------------------------------------------------------------------------

@dataclass
class OfficeModule:
    positions: np.ndarray  # (V, 3) float32
    indices: np.ndarray  # (T, 3) uint32
    material_ids: np.ndarray  # (T,) uint32
    material_colors: np.ndarray  # (M, 3) float32
    material_names: list[str]
    parts: list[Part]

    @property
    def triangle_count(self) -> int:
        return int(self.indices.shape[0])

    def part_breakdown(self) -> dict[str, tuple[int, int]]:
        """kind -> (parts, triangles)."""
        out: dict[str, tuple[int, int]] = {}
        for part in self.parts:
            count, tris = out.get(part.kind, (0, 0))
            out[part.kind] = (count + 1, tris + part.tri_end - part.tri_start)
        return out


_MODULE_CACHE: dict[int, OfficeModule] = {}


def build_office_module(column_segments: int = COLUMN_SEGMENTS) -> OfficeModule:
    """The module with its part list (cached: the build is deterministic). `column_segments`
    other than the default is for bench/tiling.py's modeling part (what the columns cost)."""
    if not isinstance(column_segments, (int, np.integer)) or column_segments < 3:
        raise ValueError(f"columns need at least 3 sides, got {column_segments!r}")
    if column_segments not in _MODULE_CACHE:
        _MODULE_CACHE[column_segments] = _build_module(column_segments)
    return _MODULE_CACHE[column_segments]


def _build_module(column_segments: int = COLUMN_SEGMENTS) -> OfficeModule:
    rng = np.random.default_rng(RNG_SEED)
    mb = MeshBuilder()
    _add_slab(mb)
    _add_columns(mb, column_segments)
    for name in POD_QUADRANTS:
        _add_pod(mb, QUADRANTS[name], rng)
    for hole in HOLES:
        _add_stairwell(mb, hole)
    _add_lights(mb)
    positions, indices, materials = mb.arrays()
    for array in (positions, indices, materials):
        array.setflags(write=False)  # shared by every scene built from the cache
    return OfficeModule(positions, indices, materials,
                        np.array([c for _, c in MATERIALS], dtype=np.float32),
                        [n for n, _ in MATERIALS], mb.parts)


def office_module():
    """One module: (positions (V,3) f32, indices (T,3) u32, material_ids (T,) u32,
    material_colors (M,3) f32, material_names)."""
    m = build_office_module()
    return m.positions, m.indices, m.material_ids, m.material_colors, list(m.material_names)


def grid_offsets(n: int) -> np.ndarray:
    """(n^3, 3) float32 translations of the modules of an n x n x n block."""
    i, j, k = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    steps = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.float64)
    return (steps * (MODULE_SIZE, MODULE_HEIGHT, MODULE_SIZE)).astype(np.float32)


def _check_n(n: int) -> None:
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"office block size must be an integer >= 1, got {n!r}")


def office_scene(n: int, column_segments: int = COLUMN_SEGMENTS) -> Scene:
    """n x n x n modules: one prototype, n^3 translated instances (never flattened)."""
    _check_n(n)
    m = build_office_module(column_segments)
    offsets = grid_offsets(n)
    transforms = np.zeros((len(offsets), 3, 4), dtype=np.float32)
    transforms[:, :, :3] = np.eye(3, dtype=np.float32)
    transforms[:, :, 3] = offsets
    return Scene(
        prototypes=[Prototype(m.positions, m.indices, m.material_ids, name="office_module")],
        instance_prototypes=np.zeros(len(offsets), dtype=np.uint32),
        instance_transforms=transforms,
        material_colors=m.material_colors,
        material_double_sided=np.zeros(len(m.material_colors), dtype=bool),
        material_names=list(m.material_names),
        cameras=office_cameras(n),
        name=f"office:{n}" + ("" if column_segments == COLUMN_SEGMENTS else f" ({column_segments}-sided columns)"),
    )


def office_flat_scene(n: int) -> Scene:
    """The same block as ONE mesh with one identity instance (for renderers without instancing).

    n^3 x ~15K triangles: n = 3 gives ~405K, n = 7 gives ~5.1M (the issue's `office-flat`).
    """
    _check_n(n)
    m = build_office_module()
    offsets = grid_offsets(n)
    positions = (m.positions[None, :, :] + offsets[:, None, :]).reshape(-1, 3)
    if len(offsets) * len(m.positions) >= 2**32:
        raise ValueError(f"office-flat:{n} has too many vertices for uint32 indices")
    vertex_base = np.arange(len(offsets), dtype=np.uint32) * np.uint32(len(m.positions))
    indices = (m.indices[None] + vertex_base[:, None, None]).reshape(-1, 3)
    material_ids = np.tile(m.material_ids, len(offsets))
    return Scene(
        prototypes=[Prototype(np.ascontiguousarray(positions, dtype=np.float32), indices,
                              material_ids, name="office_flat")],
        instance_prototypes=np.zeros(1, dtype=np.uint32),
        instance_transforms=np.eye(3, 4, dtype=np.float32)[None].copy(),
        material_colors=m.material_colors,
        material_double_sided=np.zeros(len(m.material_colors), dtype=bool),
        material_names=list(m.material_names),
        cameras=office_cameras(n),
        name=f"office-flat:{n}",
    )


# --- Cameras -------------------------------------------------------------------------------------

FOV_Y = 60.0
NEAR = 0.1


def _middle(n: int) -> tuple[float, float, float]:
    """Origin of the central module of the block (x and z) and its floor height (y).

    For even n the lower of the two middle modules: a floor that has one above it keeps its
    ceiling (the top floor of a block has none).
    """
    c = (n - 1) // 2
    return c * MODULE_SIZE, c * MODULE_HEIGHT + FLOOR_Y, c * MODULE_SIZE


def _far(n: int) -> float:
    return float(max(100.0, math.ceil(1.05 * math.sqrt(3.0) * MODULE_SIZE * n)))


def _key(time: float, position, look_at, n: int) -> dict:
    return {"time": round(time, 6), "position": [round(float(v), 4) for v in position],
            "look_at": [round(float(v), 4) for v in look_at], "up": [0.0, 1.0, 0.0],
            "fov_y": FOV_Y, "near": NEAR, "far": _far(n)}


def walkthrough_path(n: int, frames: int = 48, fps: int = 24) -> dict:
    """A walk along the main corridor of the middle floor, at eye height, looking down it.

    The walk passes both stairwells of the central module (one on each side of the corridor) and
    pans from looking along the corridor towards one stairwell and back, so frames show cubicles,
    columns, the floors above and below through the holes, and the corridor running deep into the
    block. Positions stay within 0.3 m of the corridor's centre line (the corridor is 2 m wide and
    clear), so Catmull-Rom overshoot cannot reach any geometry.
    """
    _check_n(n)
    if frames < 2 or fps <= 0:
        raise ValueError("a walkthrough needs at least 2 frames and a positive fps")
    ox, floor_y, oz = _middle(n)
    eye_y = floor_y + EYE_HEIGHT
    corridor_z = oz + sum(MAIN_CORRIDOR_Z) / 2
    duration = (frames - 1) / fps
    start_x, end_x = ox + 1.5, ox + 13.5  # stays inside the central module: valid for any n
    ahead = 30.0  # look-at distance ahead of the eye
    # (fraction of the walk, sideways offset of the eye, sideways offset of the gaze, gaze drop)
    plan = [(0.00, 0.0, 0.0, 1.0), (0.25, 0.25, 6.0, 4.0), (0.50, 0.0, -10.0, 5.0),
            (0.75, -0.25, -3.0, 2.0), (1.00, 0.0, 0.0, 0.5)]
    keys = []
    for frac, side, gaze, drop in plan:
        x = start_x + frac * (end_x - start_x)
        z = corridor_z + side
        keys.append(_key(frac * duration, (x, eye_y, z),
                         (x + ahead, eye_y - drop, z + gaze), n))
    return {"version": 1, "fps": fps, "frames": [0, frames - 1], "interpolation": "catmull-rom",
            "keys": keys}


def office_cameras(n: int) -> dict[str, dict]:
    """The cameras of office:N and office-flat:N, in order (the first is the default)."""
    return {"walkthrough": walkthrough_path(n), "corridor": corridor_camera(n)}


def corridor_camera(n: int) -> dict:
    """One frame in the main corridor of the middle floor, looking along it (peer comparisons)."""
    _check_n(n)
    ox, floor_y, oz = _middle(n)
    eye = (ox + 2.0, floor_y + EYE_HEIGHT, oz + sum(MAIN_CORRIDOR_Z) / 2)
    target = (eye[0] + 30.0, eye[1] - 1.0, eye[2])
    return {"version": 1, "fps": 24, "frames": [0, 0], "interpolation": "linear",
            "keys": [_key(0.0, eye, target, n)]}


# --- Checking eye positions against the geometry ------------------------------------------------

def eye_clearance(points: np.ndarray) -> np.ndarray:
    """Clearance (m) from world points (P, 3) in the block to the nearest part; < 0 inside one.

    The block is periodic, so each point is folded into module coordinates and checked against the
    parts of its own module and of those around it. Per convex part the measure is the largest
    signed distance to the planes of its faces: negative exactly inside, and never more than the
    true distance outside (equal off a face, smaller near edges and corners), so a positive
    clearance (up to 4 m) is a safe bound. Open column tubes and slab cells count as the solids
    they bound.
    """
    m = build_office_module()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pitch = np.array([MODULE_SIZE, MODULE_HEIGHT, MODULE_SIZE])
    local = np.mod(pts, pitch)
    planes = np.concatenate([p.planes for p in m.parts])
    starts = np.cumsum([0] + [len(p.planes) for p in m.parts[:-1]])
    best = np.full(len(pts), np.inf)
    reach = 4.0  # a neighbour's part is this close only if the point is this close to its side
    for shift in np.array(np.meshgrid((-1, 0, 1), (-1, 0, 1), (-1, 0, 1))).T.reshape(-1, 3):
        near_side = np.ones(len(pts), dtype=bool)
        for axis in np.flatnonzero(shift):
            near_side &= (local[:, axis] < reach) if shift[axis] < 0 else (
                local[:, axis] > pitch[axis] - reach)
        if not near_side.any():
            continue
        moved = local[near_side] - shift * pitch  # the point as seen from that neighbour
        dist = moved @ planes[:, :3].T + planes[:, 3]
        per_part = np.maximum.reduceat(dist, starts, axis=1)
        best[near_side] = np.minimum(best[near_side], per_part.min(axis=1))
    return best
