// Faces: runs of consecutive triangles of a prototype that lie in one plane, share a material
// and together form a strictly convex polygon (a quad split in two, a small fan).
//
// The seed's models are quads (its color cube, its 167M-quad tower), and tile_poly (LISTING 1)
// tiles convex polygons. A triangulated quad tiled as two triangles walks its diagonal twice, once
// for each triangle, and that costs as much as a visible edge: hierarchical tiling visits the cells
// that edges cross (9). About half of the edge length of the built-in modules is such internal
// edges. Tiling therefore orders and tiles faces (bsp.h, tiling.cpp); every algorithm shades a
// face once, by its first triangle, so a quad shows no seam and all algorithms agree.
//
// Only consecutive triangles are merged: a face is the id range [first, first + count), so faces
// in one plane keep the z-buffer's tie rule (the smaller primitive id wins) and a face's ids are
// found without a table. Vertices are matched by position, bit for bit: shared positions snap to
// the same screen point, so the face covers exactly the samples its triangles cover (tiling checks
// this again after snapping and falls back to the triangles where it does not hold).
#pragma once

#include <cstdint>

namespace hiviz {

struct Prototype;

constexpr int kMaxFaceTriangles = 4;
constexpr int kMaxFaceVertices = kMaxFaceTriangles + 2;

struct FaceLoop {
    int n = 0;                                  // polygon vertices, in the triangles' winding
    uint32_t vertex[kMaxFaceVertices] = {};     // prototype vertex indices
    int triangles = 0;                          // first + 0 .. first + triangles - 1
    uint8_t corner[kMaxFaceTriangles][3] = {};  // each triangle's vertices, as positions in the loop
};

// Fills p.face_offset: for each triangle, how far back its face's first triangle is; and
// p.face_join: for each later triangle of a face, the loop edge it joined (face_loop replays it).
void compute_faces(Prototype& p);

// The first triangle of t's face, and the number of triangles of the face starting at `first`.
uint32_t face_first(const Prototype& p, uint32_t t);
int face_triangles(const Prototype& p, uint32_t first);

// Triangle t as a face of one.
FaceLoop triangle_loop(const Prototype& p, uint32_t t);

// The polygon of the face starting at `first` (a lone triangle: its three vertices), put together
// as compute_faces found it (p.face_join), without reading positions.
FaceLoop face_loop(const Prototype& p, uint32_t first);

}  // namespace hiviz
