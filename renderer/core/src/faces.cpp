// Merging consecutive coplanar triangles into convex faces (faces.h).
#include "faces.h"

#include <cmath>

#include "scene.h"

namespace hiviz {

namespace {

D3 position(const Prototype& p, uint32_t v) {
    const Vec3 f = p.vertex(v);
    return {f.x, f.y, f.z};
}

// Same position, bit for bit (positions are finite: Scene::validate).
bool same_point(const Prototype& p, uint32_t a, uint32_t b) {
    if (a == b) return true;
    const float* pa = p.positions + 3 * size_t(a);
    const float* pb = p.positions + 3 * size_t(b);
    return pa[0] == pb[0] && pa[1] == pb[1] && pa[2] == pb[2];
}

constexpr int kNext[3] = {1, 2, 0}, kThird[3] = {2, 0, 1};  // (k + 1) % 3, (k + 2) % 3

// Inserts triangle t (vertices c) into loop edge i, which it runs the other way starting at its
// vertex k: t's third vertex goes in after position i.
void insert(FaceLoop& loop, const uint32_t* c, int i, int k) {
    for (int j = loop.n; j > i + 1; --j) loop.vertex[j] = loop.vertex[j - 1];
    loop.vertex[i + 1] = c[kThird[k]];
    ++loop.n;
    for (int s = 0; s < loop.triangles; ++s)
        for (uint8_t& q : loop.corner[s])
            if (q > i) ++q;
    uint8_t* corner = loop.corner[loop.triangles++];
    const int bpos = (i + 2) % loop.n;  // b moved one on (it may have wrapped to 0)
    corner[k] = uint8_t(bpos);
    corner[kNext[k]] = uint8_t(i);
    corner[kThird[k]] = uint8_t(i + 1);
}

// Attaches triangle t to `loop` across a loop edge that t runs the other way. Returns where (the
// edge i and t's vertex k on it, as 3 i + k), or -1 if t shares no such edge.
int attach(const Prototype& p, FaceLoop& loop, uint32_t t) {
    if (loop.n >= kMaxFaceVertices || loop.triangles >= kMaxFaceTriangles) return -1;
    const uint32_t* c = p.indices + 3 * size_t(t);
    for (int i = 0; i < loop.n; ++i) {
        const uint32_t a = loop.vertex[i], b = loop.vertex[i + 1 == loop.n ? 0 : i + 1];
        for (int k = 0; k < 3; ++k) {
            if (!same_point(p, c[k], b) || !same_point(p, c[kNext[k]], a)) continue;
            insert(loop, c, i, k);
            return 3 * i + k;
        }
    }
    return -1;
}

// Is the loop a strictly convex polygon in the plane with normal n (every turn at least about
// 0.06 degrees, so snapping rarely undoes it) with every vertex within 1e-6 of its size of the plane?
bool convex_and_planar(const Prototype& p, const FaceLoop& loop, D3 n, D3 origin) {
    double size = 0;
    D3 v[kMaxFaceVertices];
    for (int j = 0; j < loop.n; ++j) v[j] = position(p, loop.vertex[j]);
    for (int j = 0; j < loop.n; ++j) {
        const D3 e = v[(j + 1) % loop.n] - v[j];
        size = std::max(size, std::sqrt(dot(e, e)));
    }
    for (int j = 0; j < loop.n; ++j) {
        if (std::fabs(dot(n, v[j] - origin)) > 1e-6 * size) return false;
        const D3 e1 = v[j] - v[(j + loop.n - 1) % loop.n], e2 = v[(j + 1) % loop.n] - v[j];
        const double turn = dot(cross(e1, e2), n);
        if (!(turn > 1e-3 * std::sqrt(dot(e1, e1) * dot(e2, e2)))) return false;
    }
    return true;
}

}  // namespace

FaceLoop triangle_loop(const Prototype& p, uint32_t t) {
    FaceLoop loop;
    loop.n = 3;
    loop.triangles = 1;
    for (int k = 0; k < 3; ++k) {
        loop.vertex[k] = p.indices[3 * size_t(t) + k];
        loop.corner[0][k] = uint8_t(k);
    }
    return loop;
}

void compute_faces(Prototype& p) {
    p.face_offset.assign(p.n_triangles, 0);
    p.face_join.assign(p.n_triangles, 0);
    for (uint32_t first = 0; first < p.n_triangles;) {
        FaceLoop loop = triangle_loop(p, first);
        const D3 a = position(p, loop.vertex[0]);
        D3 n = cross(position(p, loop.vertex[1]) - a, position(p, loop.vertex[2]) - a);
        const double len = std::sqrt(dot(n, n));
        uint32_t count = 1;
        if (len > 0) {
            n = {n.x / len, n.y / len, n.z / len};
            while (first + count < p.n_triangles && count < uint32_t(kMaxFaceTriangles)) {
                const uint32_t t = first + count;
                if (p.materials[t] != p.materials[first]) break;
                FaceLoop grown = loop;
                const int join = attach(p, grown, t);
                if (join < 0 || !convex_and_planar(p, grown, n, a)) break;
                loop = grown;
                p.face_join[t] = uint8_t(join);
                p.face_offset[t] = uint8_t(count++);
            }
        }
        first += count;
    }
}

uint32_t face_first(const Prototype& p, uint32_t t) { return p.face_offset.empty() ? t : t - p.face_offset[t]; }

int face_triangles(const Prototype& p, uint32_t first) {
    if (p.face_offset.empty()) return 1;
    int count = 1;
    while (first + count < p.n_triangles && p.face_offset[first + count] == count) ++count;
    return count;
}

FaceLoop face_loop(const Prototype& p, uint32_t first) {
    FaceLoop loop = triangle_loop(p, first);
    const int count = face_triangles(p, first);
    // The joins compute_faces found, replayed: no search, no positions read.
    for (int i = 1; i < count; ++i) {
        const uint32_t t = first + uint32_t(i);
        insert(loop, p.indices + 3 * size_t(t), p.face_join[t] / 3, p.face_join[t] % 3);
    }
    return loop;
}

}  // namespace hiviz
