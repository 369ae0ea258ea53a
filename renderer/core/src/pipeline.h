// The per-render state and the steps every algorithm shares: per-instance setup, the
// primitive pipeline (frustum, facing, clipping, z-pyramid test, scan conversion), the cube
// visibility test (IsCubeVisible, seed 2.1.1 with the fast pyramid test of 2.2 and 4.2), and
// the resolve of samples into pixels.
#pragma once

#include <cmath>
#include <cstdint>
#include <vector>

#include "camera.h"
#include "raster.h"
#include "render.h"
#include "sampling.h"
#include "scene.h"
#include "zpyramid.h"

namespace hiviz {

enum class Visibility { Visible, Occluded, OutsideFrustum };

// An instance as seen from the camera: camera-from-local map and the eye in local space.
struct InstanceView {
    uint32_t instance = 0;
    const Prototype* proto = nullptr;
    Affine cam_from_local;
    Vec3 eye_local;
    bool mirrored = false;  // negative determinant: front faces wind clockwise (as glTF says)
    bool similar = false;   // camera from local keeps angles (AffineD::is_similarity); set by tiling only
    // No inverse (a flattened instance, determinant 0): no eye in local space, so its boxes are
    // taken as visible rather than tested face by face from a wrong eye.
    bool singular = false;
    // The window's frustum planes in local space (normal, offset): boxes are tested by their
    // center and half extent against these instead of transforming eight corners.
    float plane_n[6][3];
    float plane_d[6];
};

// The box-filtered resolve of an s x s supersampled window (sample rows `sw` apart) into
// out's color, depth and ids: a pixel's color is the mean of its samples, the background where
// nothing covers one, and its depth and ids those of its nearest covered sample (the smaller
// key, instance << 32 | primitive, on ties). `sample(si, rgb, key, w)` gives a sample's color,
// key and 1 / depth, and whether anything covers it. The z-buffers and the painter share it, so
// equal samples give equal pixels.
template <class Sample>
void resolve_box(int W, int H, int s, size_t sw, const float* bg, RenderResult& out, Sample&& sample) {
    const int n = s * s;
    Vec3 rgb;
    uint64_t key;
    float w;
    for (int py = 0; py < H; ++py) {
        for (int px = 0; px < W; ++px) {
            double r = 0, g = 0, b = 0;
            int hits = 0;
            float best_w = -1;
            uint64_t best_key = ~uint64_t(0);
            for (int j = 0; j < s; ++j) {
                for (int i = 0; i < s; ++i) {
                    if (!sample(size_t(py * s + j) * sw + (px * s + i), rgb, key, w)) continue;
                    r += rgb.x; g += rgb.y; b += rgb.z;
                    ++hits;
                    if (w > best_w || (w == best_w && key < best_key)) { best_w = w; best_key = key; }
                }
            }
            const size_t o = size_t(py) * W + px;
            const double miss = double(n - hits) * bg[3];
            out.rgba[4 * o + 0] = float((r + miss * bg[0]) / n);
            out.rgba[4 * o + 1] = float((g + miss * bg[1]) / n);
            out.rgba[4 * o + 2] = float((b + miss * bg[2]) / n);
            out.rgba[4 * o + 3] = float((hits + miss) / n);
            out.z[o] = hits ? float(1.0 / double(best_w)) : INFINITY;
            out.instance_id[o] = hits ? uint32_t(best_key >> 32) : kNone;
            out.prim_id[o] = hits ? uint32_t(best_key) : kNone;
        }
    }
}

// The view's eye in local space, handedness and singularity, from camera-from-local `m` (hzb's
// and tiling's views alike).
inline void set_eye_and_handedness(InstanceView& v, const AffineD& m) {
    const AffineD inv = m.inverse();
    v.eye_local = {float(inv.m[3]), float(inv.m[7]), float(inv.m[11])};
    const double det = m.det();
    v.mirrored = det < 0;
    v.singular = !(det != 0) || !(std::isfinite(v.eye_local.x) && std::isfinite(v.eye_local.y) &&
                                  std::isfinite(v.eye_local.z));
}

class Pipeline {
public:
    Pipeline(const Scene& scene, const Camera& camera, const Window& window, const RenderOptions& options);

    InstanceView instance_view(uint32_t instance);
    // The camera-space view of world space itself (for the instance octree).
    InstanceView world_view();
    // Where a local box lies against the window frustum: -1 outside a plane, 1 inside all, 0 across.
    int box_frustum_side(const Box3& box, const InstanceView& view) const;

    // Frustum, near plane and (when `occlusion`) the z-pyramid or cube-face test of a box in
    // the view's local space. `inside` says everything the box stands for is known to lie inside
    // the window's frustum (skip those tests); it is set when `reach` (the bounds of all that is
    // drawn from the box, a superset of it) turns out to be wholly inside.
    Visibility box_visibility(const Box3& local_box, const Box3& reach, const InstanceView& view, bool occlusion,
                              bool& inside);

    // One primitive through the pipeline. `test` applies the z-pyramid test before scan
    // conversion, `propagate` keeps the pyramid up to date after writes; `inside` (the primitive
    // lies in a box wholly inside the window's frustum) skips frustum tests and clipping.
    void draw_triangle(const InstanceView& view, uint32_t prim, const Vec3 cam[3], bool test, bool propagate,
                       bool inside = false);

    // Mailbox of the seed's 2.1.3 ("frame-number mailboxes"), stamped per instance visit: true
    // the first time `prim` is seen in this visit. The scene is shared read-only between
    // threads, so the mailboxes live with the thread and are never cleared: stamps only grow.
    void open_mailbox() { m_stamp = m_mail.next_stamp(); }
    bool first_visit(uint32_t prim) {
        uint32_t& box = m_mail.boxes[prim];
        if (box == m_stamp) return false;
        box = m_stamp;
        return true;
    }
    // The same for instances (an instance may sit in several nodes of the instance octree).
    bool first_instance_visit(uint32_t instance) {
        uint32_t& box = m_mail.instance_boxes[instance];
        if (box == m_frame_stamp) return false;
        box = m_frame_stamp;
        return true;
    }

    void rebuild_pyramid() { m_pyramid.rebuild(); }
    void resolve(RenderResult& out);

    Stats stats;
    const Scene& scene;
    const Camera& camera;
    const RenderOptions& options;
    bool use_pyramid() const { return options.algorithm == Algorithm::HZB && options.use_pyramid; }

private:
    bool clip_and_project(const Vec3 cam[3], ScreenVertex* out, int& n);
    void project(const double p[3], ScreenVertex& v) const;
    bool face_tiling_visible(const Vec3 corners[8], int axis, int side);
    void set_local_planes(InstanceView& v, const AffineD& cam_from_local) const;
    Vec3 shade(uint32_t instance, uint32_t prim);

    Window m_window;
    int m_s;                // samples per side
    int m_shift;            // log2(m_s)
    int m_sw, m_sh;         // window sample grid
    int m_gx0, m_gy0;       // global sample coordinates of the window's first sample
    SampleRect m_clip;      // the window's samples
    SamplePattern m_pattern;
    Plane m_window_planes[6];  // the window's frustum, widened by a pixel (culling only)
    Plane m_clip_planes[5];    // near plane and the frame's guard band (clipping; frame-wide)
    float m_w_far, m_w_near;   // 1/far, 1/near

    ZPyramid m_pyramid;
    std::vector<uint32_t> m_inst, m_prim;  // per sample: the winning fragment's ids
    std::vector<float> m_work_polygon, m_work_cube;  // per pixel
    struct Mailboxes {
        std::vector<uint32_t> boxes, instance_boxes;
        uint32_t stamp = 0;
        uint32_t next_stamp() {
            if (++stamp == 0) {  // wrapped: start over with clean boxes
                std::fill(boxes.begin(), boxes.end(), 0u);
                std::fill(instance_boxes.begin(), instance_boxes.end(), 0u);
                stamp = 1;
            }
            return stamp;
        }
    };
    static Mailboxes& thread_mailboxes();
    Mailboxes& m_mail;
    uint32_t m_stamp = 0, m_frame_stamp = 0;
    uint32_t m_shade_instance = kNone;
    InstanceView m_shade_view;
};

}  // namespace hiviz
