// The painter's algorithm on the jittered sample grid (tiling paper, section 9, Figure 5): see
// painter.h for the order and why it is exact for the color cube but not in general.
#include "painter.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>
#include <vector>

#include "geometry.h"
#include "pipeline.h"
#include "util/check.h"
#include "util/clock.h"

namespace hiviz {

namespace {


// A primitive ready to paint: its screen polygon (a clipped triangle has up to 3 + 5 vertices),
// its color (flat shaded once, when it is collected) and its depth range for the sort.
struct Painted {
    ScreenVertex v[8];
    int count = 0;
    double w_far = 0, w_near = 0;
    uint64_t key = 0;  // instance << 32 | primitive
    Vec3 rgb;
};

// Back to front: farthest vertex first, then farthest nearest vertex, then larger id first.
bool paint_before(const Painted& a, const Painted& b) {
    if (a.w_far != b.w_far) return a.w_far < b.w_far;
    if (a.w_near != b.w_near) return a.w_near < b.w_near;
    return a.key > b.key;
}

struct PainterState {
    const Scene& scene;
    const Camera& camera;
    const RenderOptions& options;
    Window window;
    Plane window_planes[6];  // the window's frustum widened by a pixel, as the pipeline culls
    Plane clip[5];           // near plane and the frame's guard band (geometry.h)
    Stats stats;
    std::vector<Painted> prims;
};

bool box_outside(const PainterState& st, const Affine& cam_from_local, const Box3& box) {
    Vec3 c[8];
    for (int i = 0; i < 8; ++i) c[i] = cam_from_local.apply(box.corner(i));
    for (const Plane& pl : st.window_planes) {
        bool all_out = true;
        for (int i = 0; i < 8 && all_out; ++i) all_out = pl.evalf(c[i]) < 0;
        if (all_out) return true;
    }
    return false;
}

// One triangle through the same steps as Pipeline::draw_triangle, minus every depth test:
// frustum rejection, facing, clipping and snapping; kept for the sort if it reaches a sample.
void collect_triangle(PainterState& st, const Prototype& p, const Affine& cam_from_local, bool mirrored, uint32_t inst,
                      uint32_t prim, const Vec3 cam[3], const SampleRect& window_samples) {
    ++st.stats.prims_considered;
    for (const Plane& pl : st.window_planes)
        if (pl.evalf(cam[0]) < 0 && pl.evalf(cam[1]) < 0 && pl.evalf(cam[2]) < 0) return;
    ++st.stats.prims_in_frustum;
    const Vec3 n = cross(cam[1] - cam[0], cam[2] - cam[0]);
    const float facing = dot(n, cam[0]);
    const bool front = mirrored ? facing > 0 : facing < 0;
    if (!front && st.options.cull_backfaces && !st.scene.material_double_sided[p.materials[prim]]) return;
    ++st.stats.prims_front_facing;

    ClipVertex poly[3 + 5];
    for (int k = 0; k < 3; ++k) poly[k] = {{double(cam[k].x), double(cam[k].y), double(cam[k].z)}};
    const int count = clip_polygon(poly, 3, st.clip, 5, 3);
    if (count == 0) return;
    Painted d;
    d.count = count;
    d.w_far = INFINITY;
    int64_t minX = INT64_MAX, minY = INT64_MAX, maxX = INT64_MIN, maxY = INT64_MIN;
    for (int k = 0; k < count; ++k) {
        d.v[k] = snap_vertex(st.camera, poly[k].p);
        minX = std::min(minX, d.v[k].X); maxX = std::max(maxX, d.v[k].X);
        minY = std::min(minY, d.v[k].Y); maxY = std::max(maxY, d.v[k].Y);
        d.w_far = std::min(d.w_far, d.v[k].w);
        d.w_near = std::max(d.w_near, d.v[k].w);
    }
    if (intersect(sample_rect_of(minX, minY, maxX, maxY, st.options.samples_per_side), window_samples).empty()) return;
    d.key = (uint64_t(inst) << 32) | prim;
    d.rgb = shade_face(st.scene, st.options, p, cam_from_local, mirrored, prim);
    st.prims.push_back(d);
}

// Every instance's triangles in camera space (vertices transformed once per instance, in the
// same float arithmetic as zbuffer.cpp, so both see identical vertices).
void collect(PainterState& st, const SampleRect& window_samples) {
    const Scene& scene = st.scene;
    std::vector<Vec3> cam;
    for (uint32_t inst = 0; inst < scene.n_instances; ++inst) {
        const Prototype& p = scene.prototypes[scene.instance_prototype[inst]];
        if (p.n_triangles == 0) continue;
        ++st.stats.instances_visited;
        const AffineD m = st.camera.view * scene.instance_affine(inst);
        const Affine cam_from_local = m.to_float();
        if (box_outside(st, cam_from_local, p.bounds)) continue;
        const bool mirrored = m.det() < 0;
        cam.resize(p.n_vertices);
        for (uint32_t v = 0; v < p.n_vertices; ++v) cam[v] = cam_from_local.apply(p.vertex(v));
        for (uint32_t t = 0; t < p.n_triangles; ++t) {
            const uint32_t* idx = p.indices + 3 * size_t(t);
            const Vec3 tri[3] = {cam[idx[0]], cam[idx[1]], cam[idx[2]]};
            collect_triangle(st, p, cam_from_local, mirrored, inst, t, tri, window_samples);
        }
    }
}

}  // namespace

RenderResult render_painter(const Scene& scene, Camera camera, const Window& window, const RenderOptions& options) {
    const auto t_start = std::chrono::steady_clock::now();
    check_render_args(camera, window, options);
    const int s = options.samples_per_side;

    PainterState st{scene, camera, options, window, {}, {}, {}, {}};
    camera.frustum(window.x0 - 1.0, window.y0 - 1.0, window.x0 + window.w + 1.0, window.y0 + window.h + 1.0,
                   st.window_planes);
    clip_planes(camera, st.clip);
    const int sw = window.w * s, sh = window.h * s, gx0 = window.x0 * s, gy0 = window.y0 * s;
    const int shift = __builtin_ctz(unsigned(s));
    const SampleRect window_samples{gx0, gy0, gx0 + sw - 1, gy0 + sh - 1};
    const SamplePattern pattern(s);
    const float w_far_plane = float(1.0 / camera.far_plane);

    // Per sample: the last primitive painted there (an index into st.prims) and its w, kept
    // only to report the pixel's depth and ids; nothing reads it while painting.
    auto t = std::chrono::steady_clock::now();
    std::vector<uint32_t> painted(size_t(sw) * sh, kNone);
    std::vector<float> sample_w(size_t(sw) * sh, 0.f);
    std::vector<float> work(size_t(window.w) * window.h, 0.f);
    st.stats.time_clear_ms = ms_since(t);

    // Collect, sort back to front, paint.
    t = std::chrono::steady_clock::now();
    collect(st, window_samples);
    std::sort(st.prims.begin(), st.prims.end(), paint_before);
    for (uint32_t i = 0; i < uint32_t(st.prims.size()); ++i) {
        const Painted& d = st.prims[i];
        ++st.stats.prims_tiled;
        auto visit = [&](int gx, int gy, float w) {
            if (w < w_far_plane) return false;  // beyond the far plane, as the z-buffer clips it
            const int x = gx - gx0, y = gy - gy0;
            const size_t si = size_t(y) * sw + x;
            painted[si] = i;
            sample_w[si] = w;
            work[size_t(y >> shift) * window.w + (x >> shift)] += 1.f;
            ++st.stats.samples_traversed;
            ++st.stats.pixels_written;
            return false;
        };
        for (int k = 1; k + 1 < d.count; ++k)
            raster_triangle(d.v[0], d.v[k], d.v[k + 1], pattern, window_samples, false, visit);
    }
    st.stats.time_traverse_ms = ms_since(t);

    // Box filter: the mean of the pixel's samples, background where nothing was painted
    // (the same sums in the same order as Pipeline::resolve, so equal samples give equal pixels).
    t = std::chrono::steady_clock::now();
    RenderResult out;
    out.allocate(window.w, window.h);
    const size_t pixels = size_t(window.w) * window.h;
    std::copy(work.begin(), work.end(), out.work_polygon.get());
    std::fill(out.work_cube.get(), out.work_cube.get() + pixels, 0.f);
    std::fill(out.work_pyramid.get(), out.work_pyramid.get() + pixels, 0.f);
    const float* bg = options.background;
    resolve_box(window.w, window.h, s, sw, bg, out, [&](size_t si, Vec3& rgb, uint64_t& key, float& w) {
        if (painted[si] == kNone) return false;
        const Painted& d = st.prims[painted[si]];
        rgb = d.rgb;
        key = d.key;
        w = sample_w[si];
        return true;
    });
    st.stats.time_resolve_ms = ms_since(t);
    st.stats.samples = uint64_t(sw) * sh;
    st.stats.time_total_ms = ms_since(t_start);
    out.stats = st.stats;
    out.visible = std::make_shared<VisibleSet>();
    out.visible->scene_id = scene.scene_id;
    return out;
}

}  // namespace hiviz
