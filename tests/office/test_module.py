"""One office module: size, mesh validity, outward winding, no z-fighting, seamless tiling."""

import itertools

import numpy as np

from renderer.scenes import office
from renderer.scenes.office import MODULE_HEIGHT, MODULE_SIZE, office_module


def _triangles(module):
    p = module.positions.astype(np.float64)
    return p[module.indices[:, 0]], p[module.indices[:, 1]], p[module.indices[:, 2]]


def test_module_is_about_15000_triangles(module):
    assert 14_000 <= module.triangle_count <= 16_000
    positions, indices, material_ids, colors, names = office_module()
    assert positions.dtype == np.float32 and positions.shape[1] == 3
    assert indices.dtype == np.uint32 and indices.shape == (module.triangle_count, 3)
    assert material_ids.dtype == np.uint32 and material_ids.shape == (module.triangle_count,)
    assert colors.dtype == np.float32 and colors.shape == (len(names), 3)
    # The seed's ingredients are all there.
    kinds = module.part_breakdown()
    for kind in ("slab", "column", "partition_wall", "desk", "chair", "monitor", "stair",
                 "guard_rail"):
        assert kinds[kind][1] > 0, kind


def test_module_is_deterministic(module):
    again = office._build_module()
    assert np.array_equal(again.positions, module.positions)
    assert np.array_equal(again.indices, module.indices)
    assert np.array_equal(again.material_ids, module.material_ids)


def test_mesh_is_valid(module):
    assert np.isfinite(module.positions).all()
    assert module.indices.max() < len(module.positions)
    assert module.material_ids.max() < len(module.material_colors)
    a, b, c = _triangles(module)
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    assert area.min() > 1e-6, "degenerate triangle"
    # Parts cover every triangle exactly once, in order.
    spans = [(p.tri_start, p.tri_end) for p in module.parts]
    assert spans[0][0] == 0 and spans[-1][1] == module.triangle_count
    assert all(e == s for (_, e), (s, _) in itertools.pairwise(spans))


def test_every_face_points_out_of_its_part(module):
    a, b, c = _triangles(module)
    normals = np.cross(b - a, c - a)
    centroids = (a + b + c) / 3
    for part in module.parts:
        inside = part.planes[:, :3] @ part.center + part.planes[:, 3]
        assert (inside < 0).all(), f"{part.kind}: centre not inside its solid"
        s = slice(part.tri_start, part.tri_end)
        outward = np.einsum("ij,ij->i", normals[s], centroids[s] - part.center)
        assert (outward > 0).all(), f"{part.kind}: a triangle faces inwards"


def test_closed_parts_are_watertight_with_positive_volume(module):
    closed = [p for p in module.parts if p.closed]
    # Open by design: slab cells (faces inside the slab or on the module boundary are not
    # emitted), column tubes (continued by the modules above and below), lights (the face
    # against the ceiling), and the pieces of stair heads cut at the module top.
    open_kinds = {p.kind for p in module.parts if not p.closed}
    assert open_kinds <= {"slab", "column", "light", "stair", "stringer", "stair_rail"}
    assert len(closed) > 800
    for part in closed:
        tris = module.indices[part.tri_start:part.tri_end].astype(np.int64)
        edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
        directed = {tuple(e) for e in edges}
        assert len(directed) == len(edges), f"{part.kind}: an edge is used twice the same way"
        assert all((e[1], e[0]) in directed for e in directed), f"{part.kind}: a hole"
        p = module.positions.astype(np.float64)
        volume = np.einsum("ij,ij->i", p[tris[:, 0]], np.cross(p[tris[:, 1]], p[tris[:, 2]]))
        assert volume.sum() / 6 > 0, part.kind


def _coplanar_overlaps(module, tol=1e-6):
    """Pairs of triangles in one plane (either facing) whose interiors overlap: z-fighting."""
    a, b, c = _triangles(module)
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    axis = np.abs(n).argmax(axis=1)
    n *= np.sign(n[np.arange(len(n)), axis])[:, None]
    d = np.einsum("ij,ij->i", n, a)
    keys = np.column_stack([np.round(n * 1e4), np.round(d * 1e4)]).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.ravel()
    found = []
    for g in np.flatnonzero(np.bincount(group) > 1):
        members = np.flatnonzero(group == g)
        drop = axis[members[0]]
        keep = [k for k in range(3) if k != drop]
        tri2 = np.stack([a[members][:, keep], b[members][:, keep], c[members][:, keep]], axis=1)
        i, j = np.triu_indices(len(members), 1)
        lo, hi = tri2.min(axis=1), tri2.max(axis=1)  # bounding rectangles first: cheap
        touching = ((np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j])) > tol).all(axis=1)
        i, j = i[touching], j[touching]
        separated = np.zeros(len(i), dtype=bool)
        for tri in (tri2[i], tri2[j]):
            for e in range(3):
                edge = tri[:, (e + 1) % 3] - tri[:, e]
                axis2 = np.column_stack([-edge[:, 1], edge[:, 0]])
                axis2 /= np.linalg.norm(axis2, axis=1, keepdims=True)
                pi = np.einsum("pvk,pk->pv", tri2[i], axis2)
                pj = np.einsum("pvk,pk->pv", tri2[j], axis2)
                separated |= (pi.max(1) <= pj.min(1) + tol) | (pj.max(1) <= pi.min(1) + tol)
        found += [(members[x], members[y]) for x, y in zip(i[~separated], j[~separated])]
    return found


def test_no_coplanar_overlapping_faces(module):
    overlaps = _coplanar_overlaps(module)
    kinds = {}
    for t in [t for pair in overlaps for t in pair]:
        kind = next(p.kind for p in module.parts if p.tri_start <= t < p.tri_end)
        kinds[kind] = kinds.get(kind, 0) + 1
    assert not overlaps, f"{len(overlaps)} coplanar overlapping pairs, by part: {kinds}"


def test_overlap_check_can_fail():
    mb = office.MeshBuilder()
    mb.box("a", (0, 0, 0), (1, 1, 1), "wood")
    mb.box("b", (0.5, 0.2, 0.2), (2, 1, 0.8), "wood")  # shares the plane y = 1 with "a"
    positions, indices, materials = mb.arrays()
    fake = office.OfficeModule(positions, indices, materials, np.zeros((15, 3), np.float32), [],
                               mb.parts)
    assert _coplanar_overlaps(fake)


def test_bounds_are_exactly_one_grid_cell(module):
    assert np.array_equal(module.positions.min(axis=0), [0, 0, 0])
    assert np.array_equal(module.positions.max(axis=0), [MODULE_SIZE, MODULE_HEIGHT, MODULE_SIZE])


def _vertex_set(module, kinds, axis, value, material=None):
    out = set()
    for part in module.parts:
        if part.kind not in kinds:
            continue
        tris = slice(part.tri_start, part.tri_end)
        if material is not None and (
                module.material_ids[tris] != office.MATERIAL_INDEX[material]).all():
            continue
        p = module.positions[np.unique(module.indices[tris])]
        on = p[p[:, axis] == np.float32(value)]
        out |= {tuple(np.delete(v, axis).tolist()) for v in on}
    return out


def test_slab_edges_match_across_module_boundaries(module):
    """Opposite boundary edges carry the same vertices: neighbours' floors meet without cracks."""
    for material in ("carpet", "ceiling"):
        for axis in (0, 2):
            low = _vertex_set(module, {"slab"}, axis, 0.0, material)
            high = _vertex_set(module, {"slab"}, axis, MODULE_SIZE, material)
            assert len(low) > 10 and low == high, (material, axis)


def test_vertical_continuations_match(module):
    """Columns and the stair heads folded into the module meet their continuation exactly."""
    for kinds in ({"column"}, {"stair", "stringer", "stair_rail"}):
        bottom = _vertex_set(module, kinds, 1, 0.0)
        top = _vertex_set(module, kinds, 1, MODULE_HEIGHT)
        assert len(bottom) >= 8 and bottom == top, kinds


def test_stairwells_are_large_open_holes(module):
    plan_area = MODULE_SIZE ** 2
    hole_area = sum((x1 - x0) * (z1 - z0) for x0, x1, z0, z1 in office.HOLES)
    assert hole_area > 0.15 * plan_area
    # No carpet inside a hole: one really sees through.
    a, b, c = _triangles(module)
    carpet = module.material_ids == office.MATERIAL_INDEX["carpet"]
    centres = ((a + b + c) / 3)[carpet]
    assert not any(office._in_hole(x, z) for x, _, z in centres)


def test_partitions_are_below_eye_height(module):
    floor_eye = office.FLOOR_Y + office.EYE_HEIGHT
    for part in module.parts:
        if part.kind.startswith("partition"):
            top = module.positions[module.indices[part.tri_start:part.tri_end]][..., 1].max()
            assert 1.2 <= top - office.FLOOR_Y <= 1.5 and top < floor_eye - 0.2
