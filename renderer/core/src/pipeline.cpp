// Shared rendering steps: see pipeline.h.
#include "pipeline.h"

#include "geometry.h"

#include <algorithm>
#include <cmath>

#include "util/check.h"

namespace hiviz {


Pipeline::Pipeline(const Scene& scene_, const Camera& camera_, const Window& window, const RenderOptions& options_)
    : scene(scene_), camera(camera_), options(options_), m_window(window), m_s(options_.samples_per_side),
      m_pattern(options_.samples_per_side), m_mail(thread_mailboxes()) {
    m_shift = __builtin_ctz(unsigned(m_s));
    m_sw = window.w * m_s;
    m_sh = window.h * m_s;
    m_gx0 = window.x0 * m_s;
    m_gy0 = window.y0 * m_s;
    m_clip = {m_gx0, m_gy0, m_gx0 + m_sw - 1, m_gy0 + m_sh - 1};
    camera.frustum(window.x0 - 1.0, window.y0 - 1.0, window.x0 + window.w + 1.0, window.y0 + window.h + 1.0,
                   m_window_planes);
    clip_planes(camera, m_clip_planes);
    m_w_far = float(1.0 / camera.far_plane);
    m_w_near = float(1.0 / camera.near_plane);

    m_pyramid.reset(m_sw, m_sh, m_w_far);
    m_inst.assign(size_t(m_sw) * m_sh, kNone);
    m_prim.assign(size_t(m_sw) * m_sh, kNone);
    m_work_polygon.assign(size_t(window.w) * window.h, 0.f);
    m_work_cube.assign(size_t(window.w) * window.h, 0.f);
    if (m_mail.boxes.size() < scene.max_prototype_triangles) m_mail.boxes.resize(scene.max_prototype_triangles, 0u);
    if (m_mail.instance_boxes.size() < scene.n_instances) m_mail.instance_boxes.resize(scene.n_instances, 0u);
    m_frame_stamp = m_mail.next_stamp();
}

Pipeline::Mailboxes& Pipeline::thread_mailboxes() {
    thread_local Mailboxes mail;
    return mail;
}

InstanceView Pipeline::instance_view(uint32_t instance) {
    InstanceView v;
    v.instance = instance;
    v.proto = &scene.prototypes[scene.instance_prototype[instance]];
    AffineD m = camera.view * scene.instance_affine(instance);
    v.cam_from_local = m.to_float();
    set_eye_and_handedness(v, m);
    set_local_planes(v, m);
    return v;
}

InstanceView Pipeline::world_view() {
    InstanceView v;
    v.cam_from_local = camera.view.to_float();
    v.eye_local = {float(camera.position[0]), float(camera.position[1]), float(camera.position[2])};
    set_local_planes(v, camera.view);
    return v;
}

void Pipeline::set_local_planes(InstanceView& v, const AffineD& m) const {
    // n . (A p + t) + d = (A^T n) . p + (n . t + d)
    for (int k = 0; k < 6; ++k) {
        const Plane& pl = m_window_planes[k];
        const double n[3] = {pl.a, pl.b, pl.c};
        for (int j = 0; j < 3; ++j) v.plane_n[k][j] = float(n[0] * m.m[j] + n[1] * m.m[4 + j] + n[2] * m.m[8 + j]);
        v.plane_d[k] = float(n[0] * m.m[3] + n[1] * m.m[7] + n[2] * m.m[11] + pl.d);
    }
}

int Pipeline::box_frustum_side(const Box3& box, const InstanceView& view) const {
    const Vec3 c = (box.lo + box.hi) * 0.5f, h = (box.hi - box.lo) * 0.5f;
    bool all_in = true;
    for (int k = 0; k < 6; ++k) {
        const float* n = view.plane_n[k];
        const float dist = n[0] * c.x + n[1] * c.y + n[2] * c.z + view.plane_d[k];
        const float r = std::fabs(n[0]) * h.x + std::fabs(n[1]) * h.y + std::fabs(n[2]) * h.z;
        if (dist + r < 0) return -1;  // every corner outside this (widened) plane
        // Inside with a margin for float noise between this and transformed vertices.
        all_in &= dist - r > 1e-5f * (std::fabs(dist) + r);
    }
    return all_in ? 1 : 0;
}

void Pipeline::project(const double p[3], ScreenVertex& v) const { v = snap_vertex(camera, p); }

// --- cubes -----------------------------------------------------------------------------------

Visibility Pipeline::box_visibility(const Box3& box, const Box3& reach, const InstanceView& view, bool occlusion,
                                    bool& inside) {
    ++stats.nodes_visited;
    if (!inside) {
        const int side = box_frustum_side(box, view);
        if (side < 0) { ++stats.nodes_culled_frustum; return Visibility::OutsideFrustum; }
        // The box inside is necessary for what it stands for (its reach) to be inside.
        inside = side > 0 && box_frustum_side(reach, view) > 0;
    }
    if (!occlusion || view.singular) return Visibility::Visible;
    Vec3 c[8];
    for (int i = 0; i < 8; ++i) c[i] = view.cam_from_local.apply(box.corner(i));
    // The viewpoint inside the cube, or the cube meeting the near plane: visible (seed 2.1.1).
    if (!inside)
        for (int i = 0; i < 8; ++i)
            if (-c[i].z <= camera.near_plane) return Visibility::Visible;
    // Each corner's screen position, once (a corner belongs to up to three front faces).
    ScreenVertex sv[8];
    if (use_pyramid())
        for (int i = 0; i < 8; ++i) {
            const double p[3] = {c[i].x, c[i].y, c[i].z};
            project(p, sv[i]);
        }

    bool any_face_in_window = false;
    for (int axis = 0; axis < 3; ++axis) {
        for (int side = 0; side < 2; ++side) {
            // Front faces only: the eye on the outer side of the face's plane.
            bool front = side == 0 ? view.eye_local[axis] < box.lo[axis] : view.eye_local[axis] > box.hi[axis];
            if (!front) continue;
            if (!use_pyramid()) {
                any_face_in_window = true;
                if (face_tiling_visible(c, axis, side)) return Visibility::Visible;
                continue;
            }
            // The fast test: the face's screen bounding rectangle at its nearest vertex's depth.
            int64_t minX = INT64_MAX, minY = INT64_MAX, maxX = INT64_MIN, maxY = INT64_MIN;
            double wmax = 0;
            for (int i = 0; i < 8; ++i) {
                if (((i >> axis) & 1) != side) continue;
                minX = std::min(minX, sv[i].X); maxX = std::max(maxX, sv[i].X);
                minY = std::min(minY, sv[i].Y); maxY = std::max(maxY, sv[i].Y);
                wmax = std::max(wmax, sv[i].w);
            }
            SampleRect r = sample_rect_of(minX, minY, maxX, maxY, m_s);
            r = intersect({r.x0 - 1, r.y0 - 1, r.x1 + 1, r.y1 + 1}, m_clip);  // a sample of slack
            if (r.empty()) continue;
            any_face_in_window = true;
            float w_nearest = float(wmax * (1 + kDepthSlack));
            if (m_pyramid.rect_visible(r.x0 - m_gx0, r.y0 - m_gy0, r.x1 - m_gx0, r.y1 - m_gy0, w_nearest,
                                       stats.pyramid_cells_visited))
                return Visibility::Visible;
        }
    }
    if (!any_face_in_window) {
        // Inside the eye's slabs on every axis means the eye is in the box: visible.
        bool inside = true;
        for (int a = 0; a < 3; ++a) inside &= view.eye_local[a] >= box.lo[a] && view.eye_local[a] <= box.hi[a];
        if (inside) return Visibility::Visible;
        ++stats.nodes_culled_frustum;
        return Visibility::OutsideFrustum;
    }
    ++stats.nodes_culled_occlusion;
    return Visibility::Occluded;
}

// Without a pyramid, a face's visibility is found by scan converting it against the z-buffer,
// stopping at the first sample where it is not hidden (seed 2.1.1 and 4.3).
bool Pipeline::face_tiling_visible(const Vec3 c[8], int axis, int side) {
    // The face's corners in cyclic order around it.
    const int a1 = (axis + 1) % 3, a2 = (axis + 2) % 3;
    int idx[4];
    const int bits[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
    for (int k = 0; k < 4; ++k) idx[k] = (side << axis) | (bits[k][0] << a1) | (bits[k][1] << a2);
    ScreenVertex v[4];
    for (int k = 0; k < 4; ++k) {
        double p[3] = {c[idx[k]].x, c[idx[k]].y, c[idx[k]].z};
        project(p, v[k]);
        v[k].w *= 1 + kDepthSlack;
    }
    const float* zb = m_pyramid.zbuffer();
    auto visit = [&](int gx, int gy, float w) {
        const int x = gx - m_gx0, y = gy - m_gy0;
        ++stats.cube_samples_traversed;
        m_work_cube[size_t((y >> m_shift)) * m_window.w + (x >> m_shift)] += 1.f;
        return w >= zb[size_t(y) * m_sw + x];
    };
    return raster_triangle(v[0], v[1], v[2], m_pattern, m_clip, true, visit) ||
           raster_triangle(v[0], v[2], v[3], m_pattern, m_clip, true, visit);
}

// --- primitives ------------------------------------------------------------------------------

bool Pipeline::clip_and_project(const Vec3 cam[3], ScreenVertex* out, int& n) {
    ClipVertex poly[3 + 5];
    for (int k = 0; k < 3; ++k) poly[k] = {{double(cam[k].x), double(cam[k].y), double(cam[k].z)}};
    const int count = clip_polygon(poly, 3, m_clip_planes, 5, 3);
    if (count == 0) return false;
    for (int k = 0; k < count; ++k) project(poly[k].p, out[k]);
    n = count;
    return true;
}

void Pipeline::draw_triangle(const InstanceView& view, uint32_t prim, const Vec3 cam[3], bool test, bool propagate,
                             bool inside) {
    ++stats.prims_considered;
    if (!inside)
        for (const Plane& pl : m_window_planes)
            if (pl.evalf(cam[0]) < 0 && pl.evalf(cam[1]) < 0 && pl.evalf(cam[2]) < 0) return;
    ++stats.prims_in_frustum;

    // Facing, in camera space where the eye is the origin.
    const Vec3 n = cross(cam[1] - cam[0], cam[2] - cam[0]);
    const float facing = dot(n, cam[0]);
    const bool front = view.mirrored ? facing > 0 : facing < 0;
    const uint32_t material = view.proto->materials[prim];
    if (!front && options.cull_backfaces && !scene.material_double_sided[material]) return;
    ++stats.prims_front_facing;

    ScreenVertex v[9];
    int count = 3;
    if (inside) {  // in front of the near plane and within the guard band: nothing to clip
        for (int k = 0; k < 3; ++k) {
            const double p[3] = {cam[k].x, cam[k].y, cam[k].z};
            project(p, v[k]);
        }
    } else if (!clip_and_project(cam, v, count)) {
        return;
    }
    int64_t minX = INT64_MAX, minY = INT64_MAX, maxX = INT64_MIN, maxY = INT64_MIN;
    double wmax = 0;
    for (int k = 0; k < count; ++k) {
        minX = std::min(minX, v[k].X); maxX = std::max(maxX, v[k].X);
        minY = std::min(minY, v[k].Y); maxY = std::max(maxY, v[k].Y);
        wmax = std::max(wmax, v[k].w);
    }
    SampleRect r = intersect(sample_rect_of(minX, minY, maxX, maxY, m_s), m_clip);
    if (r.empty()) return;

    if (test) {
        // The fast z-pyramid test of the primitive's bounding rectangle at its nearest depth.
        ++stats.prims_tested;
        float w_nearest = float(wmax * (1 + kDepthSlack));
        if (!m_pyramid.rect_visible(r.x0 - m_gx0, r.y0 - m_gy0, r.x1 - m_gx0, r.y1 - m_gy0, w_nearest,
                                    stats.pyramid_cells_visited))
            return;
    }
    ++stats.prims_tiled;

    float* zb = m_pyramid.zbuffer();
    const uint32_t inst = view.instance;
    const uint64_t key = (uint64_t(inst) << 32) | prim;
    auto visit = [&](int gx, int gy, float w) {
        if (w < m_w_far) return false;  // beyond the far plane
        const int x = gx - m_gx0, y = gy - m_gy0;
        ++stats.samples_traversed;
        m_work_polygon[size_t(y >> m_shift) * m_window.w + (x >> m_shift)] += 1.f;
        const size_t i = size_t(y) * m_sw + x;
        const float old = zb[i];
        // Nearest wins; equal depth goes to the smaller (instance, primitive): order independent.
        if (w > old || (w == old && key < ((uint64_t(m_inst[i]) << 32) | m_prim[i]))) {
            zb[i] = w;
            m_inst[i] = inst;
            m_prim[i] = prim;
            ++stats.pixels_written;
            if (propagate) m_pyramid.propagate(x, y);
        }
        return false;
    };
    for (int k = 1; k + 1 < count; ++k) raster_triangle(v[0], v[k], v[k + 1], m_pattern, m_clip, false, visit);
}

// --- resolve ---------------------------------------------------------------------------------

Vec3 Pipeline::shade(uint32_t instance, uint32_t prim) {
    if (instance != m_shade_instance) {  // resolve meets instances in runs: keep the last one's map
        m_shade_instance = instance;
        m_shade_view.instance = instance;
        m_shade_view.proto = &scene.prototypes[scene.instance_prototype[instance]];
        AffineD m = camera.view * scene.instance_affine(instance);
        m_shade_view.cam_from_local = m.to_float();
        m_shade_view.mirrored = m.det() < 0;
    }
    const InstanceView& view = m_shade_view;
    return shade_face(scene, options, *view.proto, view.cam_from_local, view.mirrored, prim);
}

void Pipeline::resolve(RenderResult& out) {
    const int W = m_window.w, H = m_window.h, s = m_s;
    const size_t pixels = size_t(W) * H;
    out.allocate(W, H);
    std::copy(m_work_polygon.begin(), m_work_polygon.end(), out.work_polygon.get());
    std::copy(m_work_cube.begin(), m_work_cube.end(), out.work_cube.get());

    // A small cache: neighbouring samples mostly show the same primitive.
    constexpr int kCache = 4096;
    std::vector<uint64_t> cache_key(kCache, ~uint64_t(0));
    std::vector<Vec3> cache_rgb(kCache);
    const float* zb = m_pyramid.zbuffer();
    const float* bg = options.background;
    resolve_box(W, H, s, m_sw, bg, out, [&](size_t si, Vec3& rgb, uint64_t& key, float& w) {
        if (m_inst[si] == kNone) return false;
        key = (uint64_t(m_inst[si]) << 32) | m_prim[si];
        const int slot = int(splitmix64(key) & (kCache - 1));
        if (cache_key[slot] != key) { cache_key[slot] = key; cache_rgb[slot] = shade(m_inst[si], m_prim[si]); }
        rgb = cache_rgb[slot];
        w = zb[si];
        return true;
    });
    // Pyramid work: each cell consulted adds 1 / (its area in samples) to every sample it
    // covers (seed 4.3); cells on the right and bottom edges cover fewer samples. Pushed down
    // level by level: total(cell) = own share + total(parent), so the cost is the pyramid's size.
    const int levels = m_pyramid.level_count();
    std::vector<float> below, here;
    for (int l = levels - 1; l >= 0; --l) {
        const std::vector<uint32_t>& v = m_pyramid.visits(l);
        const int lw = m_pyramid.level_width(l), lh = int(v.size()) / lw;
        here.assign(v.size(), 0.f);
        const int pw = l + 1 < levels ? m_pyramid.level_width(l + 1) : 1;
        for (int cy = 0; cy < lh; ++cy) {
            for (int cx = 0; cx < lw; ++cx) {
                float t = below.empty() ? 0.f : below[size_t(cy >> 1) * pw + (cx >> 1)];
                if (const uint32_t c = v[size_t(cy) * lw + cx]) {
                    const int cw = std::min((cx + 1) << l, m_sw) - (cx << l);
                    const int chh = std::min((cy + 1) << l, m_sh) - (cy << l);
                    t += float(c) / float(cw * chh);
                }
                here[size_t(cy) * lw + cx] = t;
            }
        }
        std::swap(below, here);
    }
    // `below` is now per sample: sum each pixel's samples.
    std::fill(out.work_pyramid.get(), out.work_pyramid.get() + pixels, 0.f);
    for (int y = 0; y < m_sh; ++y) {
        const float* row = below.data() + size_t(y) * m_sw;
        float* dst = out.work_pyramid.get() + size_t(y >> m_shift) * W;
        for (int x = 0; x < m_sw; ++x) dst[x >> m_shift] += row[x];
    }
}

}  // namespace hiviz
