// Geometry every visibility algorithm must compute identically, so that all of them see the very
// same vertices, depths and colors: near-plane and guard-band clipping with canonical
// intersections, projection and snapping to the fixed-point grid, and flat Lambert shading.
#pragma once

#include <algorithm>
#include <cmath>
#include <utility>

#include "camera.h"
#include "faces.h"
#include "raster.h"
#include "render.h"
#include "scene.h"

namespace hiviz {

// Guard band: primitives are clipped this many pixels beyond the frame, which keeps fixed-point
// coordinates (2^19 px * 2^8) and edge-function products (< 2^60) in 64 bits.
constexpr double kGuardBandPixels = 1 << 18;
// Relative slack between a bound computed from box corners or vertices and the depth the
// rasterizer computes for a sample (float rounding along different paths).
constexpr double kDepthSlack = 1e-5;

struct ClipVertex {
    double p[3];
};

inline bool lex_less(const ClipVertex& a, const ClipVertex& b) {
    if (a.p[0] != b.p[0]) return a.p[0] < b.p[0];
    if (a.p[1] != b.p[1]) return a.p[1] < b.p[1];
    return a.p[2] < b.p[2];
}

// The point where segment ab meets the plane, computed from the endpoints in a canonical order
// so that the two triangles sharing an edge get the very same vertex (no cracks after clipping).
inline ClipVertex plane_intersection(ClipVertex a, ClipVertex b, const Plane& pl) {
    if (lex_less(b, a)) std::swap(a, b);
    const double da = pl.eval(a.p[0], a.p[1], a.p[2]), db = pl.eval(b.p[0], b.p[1], b.p[2]);
    const double t = da / (da - db);
    ClipVertex r;
    for (int k = 0; k < 3; ++k) r.p[k] = a.p[k] + (b.p[k] - a.p[k]) * t;
    return r;
}

// Sutherland-Hodgman: clips the convex polygon (or segment) `poly` of `count` vertices to the
// inside of each plane in turn. `poly` must hold count + n_planes vertices. Returns the new
// vertex count, or 0 once fewer than `min_count` remain.
inline int clip_polygon(ClipVertex* poly, int count, const Plane* planes, int n_planes, int min_count) {
    constexpr int kMax = 32;
    ClipVertex next[kMax];
    for (int p = 0; p < n_planes; ++p) {
        const Plane& pl = planes[p];
        bool all_in = true;
        for (int k = 0; k < count; ++k) all_in &= pl.eval(poly[k].p[0], poly[k].p[1], poly[k].p[2]) >= 0;
        if (all_in) continue;
        int m = 0;
        for (int k = 0; k < count && m + 2 <= kMax; ++k) {
            const ClipVertex& a = poly[k];
            const ClipVertex& b = poly[(k + 1) % count];
            const bool ain = pl.eval(a.p[0], a.p[1], a.p[2]) >= 0, bin = pl.eval(b.p[0], b.p[1], b.p[2]) >= 0;
            if (ain) next[m++] = a;
            if (ain != bin) next[m++] = plane_intersection(a, b, pl);
        }
        count = m;
        if (count < min_count) return 0;
        std::copy(next, next + count, poly);
    }
    return count;
}

// The clipping planes: the near plane, then the frame's guard band (frame-wide, never per window).
inline void clip_planes(const Camera& camera, Plane out[5]) {
    Plane guard[6];
    camera.frustum(-kGuardBandPixels, -kGuardBandPixels, camera.width + kGuardBandPixels,
                   camera.height + kGuardBandPixels, guard);
    out[0] = guard[4];
    for (int i = 0; i < 4; ++i) out[1 + i] = guard[i];
}

// A camera-space point on the fixed-point raster grid, with its w = 1/d.
inline ScreenVertex snap_vertex(const Camera& camera, const double p[3]) {
    double rx, ry;
    camera.project(p[0], p[1], p[2], rx, ry);
    return {int64_t(std::nearbyint(rx * double(kSubpixel))), int64_t(std::nearbyint(ry * double(kSubpixel))),
            1.0 / -p[2]};
}

// Flat Lambert with a headlight (the light sits at the eye), from camera-space vertices.
inline Vec3 flat_shade(const Scene& scene, const RenderOptions& options, const Prototype& proto, bool mirrored,
                       const Vec3 c[3], uint32_t prim) {
    // In double: in float, the squared lengths overflow for edges past about 4e9 (the face
    // then looked edge-on, ambient only) and the normal itself past about 2e19 (NaN colors).
    auto d3 = [](Vec3 v) { return D3{v.x, v.y, v.z}; };
    D3 n = cross(d3(c[1]) - d3(c[0]), d3(c[2]) - d3(c[0]));
    if (mirrored) n = n * -1.0;
    const D3 centroid = (d3(c[0]) + d3(c[1]) + d3(c[2])) * (1.0 / 3.0);
    const double nl = std::sqrt(dot(n, n)), cl = std::sqrt(dot(centroid, centroid));
    const double q = -dot(n, centroid) / (nl * cl);
    // A degenerate triangle, or one past float's range in camera space: lit as facing the eye.
    float cosine = (nl > 0 && cl > 0 && std::isfinite(q)) ? float(q) : 1.f;
    const uint32_t m = proto.materials[prim];
    if (scene.material_double_sided[m] || !options.cull_backfaces) cosine = std::fabs(cosine);
    const float intensity = options.ambient + (1 - options.ambient) * std::max(cosine, 0.f);
    const float* rgb = scene.material_color + 3 * size_t(m);
    return {rgb[0] * intensity, rgb[1] * intensity, rgb[2] * intensity};
}

// A face is shaded once, by its first triangle (faces.h), so a quad shows no seam and every
// algorithm gives its triangles the very same color.
inline Vec3 shade_face(const Scene& scene, const RenderOptions& options, const Prototype& proto,
                       const Affine& cam_from_local, bool mirrored, uint32_t prim) {
    const uint32_t first = face_first(proto, prim);
    const uint32_t* idx = proto.indices + 3 * size_t(first);
    const Vec3 c[3] = {cam_from_local.apply(proto.vertex(idx[0])), cam_from_local.apply(proto.vertex(idx[1])),
                       cam_from_local.apply(proto.vertex(idx[2]))};
    return flat_shade(scene, options, proto, mirrored, c, first);
}

}  // namespace hiviz
