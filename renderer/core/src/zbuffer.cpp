// The naive z-buffer: the baseline every other algorithm must match pixel for pixel.
// Instances wholly outside the window's frustum are skipped by their bounds (that is frustum
// culling, not occlusion culling); every primitive of the others goes through the pipeline.
#include <vector>

#include "algorithms.h"

namespace hiviz {

void render_zbuffer(Pipeline& pipe) {
    const Scene& scene = pipe.scene;
    std::vector<Vec3> cam;
    for (uint32_t inst = 0; inst < scene.n_instances; ++inst) {
        InstanceView view = pipe.instance_view(inst);
        const Prototype& p = *view.proto;
        if (p.n_triangles == 0) continue;
        ++pipe.stats.instances_visited;
        bool inside = false;
        if (pipe.box_visibility(p.bounds, p.bounds, view, false, inside) == Visibility::OutsideFrustum) continue;
        // Transform each vertex once per instance, then run the triangles.
        cam.resize(p.n_vertices);
        for (uint32_t v = 0; v < p.n_vertices; ++v) cam[v] = view.cam_from_local.apply(p.vertex(v));
        for (uint32_t t = 0; t < p.n_triangles; ++t) {
            const uint32_t* idx = p.indices + 3 * size_t(t);
            const Vec3 tri[3] = {cam[idx[0]], cam[idx[1]], cam[idx[2]]};
            pipe.draw_triangle(view, t, tri, false, false, inside);
        }
    }
}

}  // namespace hiviz
