// render(): checks, an early return for the empty case, then the chosen algorithm and the resolve.
#include "render.h"

#include <algorithm>
#include <chrono>
#include <string>

#include "algorithms.h"
#include "tiling.h"
#include "util/check.h"
#include "util/clock.h"

namespace hiviz {

void check_render_args(Camera& camera, const Window& window, const RenderOptions& options) {
    camera.prepare();
    HIVIZ_CHECK(window.w > 0 && window.h > 0, "window is empty (" + std::to_string(window.w) + "x" +
                                                  std::to_string(window.h) + ")");
    HIVIZ_CHECK(window.x0 >= 0 && window.y0 >= 0 && window.x0 + window.w <= camera.width &&
                    window.y0 + window.h <= camera.height,
                "window (" + std::to_string(window.x0) + ", " + std::to_string(window.y0) + ", " +
                    std::to_string(window.w) + ", " + std::to_string(window.h) + ") is not inside the " +
                    std::to_string(camera.width) + "x" + std::to_string(camera.height) + " frame");
    const int s = options.samples_per_side;
    HIVIZ_CHECK(s == 1 || s == 2 || s == 4 || s == 8, "samples per pixel must be 1, 4, 16 or 64");
}

void RenderResult::deliver(const ImageTarget& t) {
    const size_t W = size_t(width);
    for (int y = 0; y < height; ++y) {
        const size_t from = size_t(y) * W, to = size_t(y) * t.stride;
        std::copy_n(rgba.get() + 4 * from, 4 * W, t.rgba + 4 * to);
        std::copy_n(z.get() + from, W, t.z + to);
        std::copy_n(prim_id.get() + from, W, t.prim_id + to);
        std::copy_n(instance_id.get() + from, W, t.instance_id + to);
        std::copy_n(work_pyramid.get() + from, W, t.work_pyramid + to);
        std::copy_n(work_polygon.get() + from, W, t.work_polygon + to);
        std::copy_n(work_cube.get() + from, W, t.work_cube + to);
    }
    release();
}

RenderResult render(const Scene& scene, Camera camera, const Window& window, const RenderOptions& options,
                    const VisibleSet* previous, const ImageTarget* into) {
    const auto t_start = std::chrono::steady_clock::now();
    check_render_args(camera, window, options);
    if (previous) HIVIZ_CHECK(previous->scene_id == scene.scene_id, "the previous visible set belongs to another scene");

    RenderResult out;
    out.visible = std::make_shared<VisibleSet>();
    out.visible->scene_id = scene.scene_id;

    // Tiling keeps its own per-window state (a coverage pyramid, no z-buffer): see tiling.h.
    if (options.algorithm == Algorithm::Tiling) {
        render_tiling(scene, camera, window, options, out, into);  // written into `into` as it resolves
        out.stats.time_total_ms = ms_since(t_start);
        return out;
    }

    auto t_clear = std::chrono::steady_clock::now();
    Pipeline pipe(scene, camera, window, options);
    pipe.stats.time_clear_ms = ms_since(t_clear);

    // The empty scene renders background.
    if (scene.n_instances > 0) {
        if (options.algorithm == Algorithm::ZBuffer) {
            auto t = std::chrono::steady_clock::now();
            render_zbuffer(pipe);
            pipe.stats.time_traverse_ms = ms_since(t);
        } else {
            render_hzb(pipe, previous, *out.visible);
        }
    }
    auto t_resolve = std::chrono::steady_clock::now();
    pipe.resolve(out);
    if (into) out.deliver(*into);
    pipe.stats.time_resolve_ms = ms_since(t_resolve);
    pipe.stats.time_total_ms = ms_since(t_start);
    out.stats = pipe.stats;
    return out;
}

}  // namespace hiviz
