// The core's entry point: render one window of one frame of a scene.
//
// Algorithms (DESIGN.md "The core"):
// - zbuffer: every primitive in the window's frustum scan converted; the baseline and reference.
// - hzb: octree front to back, frustum and z-pyramid tests of cubes and primitives, scan
//   conversion into the pyramid's finest level (seed "Hierarchical Z-Buffer Visibility" 2.1, 2.2).
//   Given the visible set of the previous frame it runs the temporal-coherence procedure (2.3).
// All give the same image: a sample keeps the nearest fragment, ties broken by the smaller
// (instance, primitive) id, which makes the result independent of drawing order; every culling
// test is conservative for that rule.
//
// Work images are per-pixel sums over the pixel's samples (seed 4.3): "pyramid" counts z-pyramid
// cells consulted, each amortized over the samples it covers; "polygon" counts samples traversed
// while scan converting primitives (in zbuffer mode: the naive depth complexity); "cube" counts
// samples traversed while scan converting cube faces (hzb without the pyramid).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "camera.h"
#include "scene.h"

namespace hiviz {

enum class Algorithm { ZBuffer, HZB, Tiling };

// tiling: how 8 x 8 oversampled masks become pixels (tiling.h); box is the A-buffer filter.
enum class Filter { Box, Cosine };

struct RenderOptions {
    Algorithm algorithm = Algorithm::HZB;
    int samples_per_side = 1;   // 1, 2, 4 or 8 (1, 4, 16, 64 samples per pixel)
    bool cull_backfaces = true; // never for double-sided materials
    bool use_pyramid = true;    // hzb: false tiles cube faces instead (seed 4.3, Figure 8 middle row)
    float ambient = 0.2f;
    float background[4] = {0, 0, 0, 0};  // linear, premultiplied by its alpha when composited
    Filter filter = Filter::Box;  // tiling with 64 samples
    bool exact_masks = true;      // tiling: settle samples near edges exactly (false: table only)
};

// The octree nodes found visible in a frame: (instance << 32 | node) keys, sorted (seed 2.3).
struct VisibleSet {
    uint64_t scene_id = 0;
    std::vector<uint64_t> keys;
};

struct Stats {
    uint64_t nodes_visited = 0, nodes_culled_frustum = 0, nodes_culled_occlusion = 0;
    uint64_t instances_visited = 0;
    uint64_t prims_considered = 0;   // primitives of visited nodes (after the mailbox)
    // prims_tested: hzb, tested against the z-pyramid; tiling, fragments whose bounding-box test
    // looked into a cell (not those their start cells' ancestors settled: covered, or vacant).
    uint64_t prims_in_frustum = 0, prims_front_facing = 0, prims_tested = 0, prims_tiled = 0;
    uint64_t pyramid_cells_visited = 0;
    uint64_t samples_traversed = 0;  // samples inside scan-converted primitives
    uint64_t pixels_written = 0;     // sample writes to the z-buffer (pixels when point sampled)
    uint64_t cube_samples_traversed = 0;
    uint64_t temporal_nodes_reused = 0;  // nodes of the previous visible set rendered in pass 1
    // tiling (seed, second paper, 9): coverage-pyramid cells visited tiling cube silhouettes and
    // polygons, conflict groups of instances resolved by lazy z-buffering and their level-0 cells.
    uint64_t cells_visited_cube = 0, cells_visited_polygon = 0;
    uint64_t cells_visited_path = 0;  // ancestors read on the way to the cells a polygon starts at
    uint64_t lazy_z_groups = 0, lazy_z_cells = 0;
    uint64_t faces_split = 0;  // fragments of faces drawn as their triangles (faces.h, tiling.cpp)
    // Tiling: fragments of faces seen clearly from behind, culled before the frustum test (so
    // counted in prims_considered, not in prims_in_frustum; tiling.cpp clearly_back_facing).
    uint64_t faces_culled_early = 0;
    uint64_t coverage_pyramid_bytes = 0, samples = 0;
    double time_clear_ms = 0, time_pass1_ms = 0, time_traverse_ms = 0, time_resolve_ms = 0, time_total_ms = 0;
};

// Arrays of the caller's (a frame's) that a window's images are written into instead of the
// result's own: the window's top-left pixel first, rows `stride` pixels apart. render_frame passes
// its frame's, so no window is copied into the frame afterwards.
struct ImageTarget {
    float* rgba = nullptr;  // 4 floats a pixel
    float* z = nullptr;
    uint32_t* prim_id = nullptr;
    uint32_t* instance_id = nullptr;
    float* work_pyramid = nullptr;
    float* work_polygon = nullptr;
    float* work_cube = nullptr;
    size_t stride = 0;
};

struct RenderResult {
    int width = 0, height = 0;
    std::unique_ptr<float[]> rgba, z, work_pyramid, work_polygon, work_cube;
    std::unique_ptr<uint32_t[]> prim_id, instance_id;
    Stats stats;
    std::shared_ptr<VisibleSet> visible;
    bool delivered = false;  // the images went to an ImageTarget; the buffers above are empty

    // Sizes every output buffer for a w x h window (contents left for the algorithm to fill).
    void allocate(int w, int h) {
        allocate_ids(w, h);
        const size_t pixels = size_t(w) * h;
        rgba.reset(new float[pixels * 4]);
        work_polygon.reset(new float[pixels]);
        work_cube.reset(new float[pixels]);
        work_pyramid.reset(new float[pixels]);
    }
    // Depth and ids only (tiling's per-window scratch when it writes into an ImageTarget).
    void allocate_ids(int w, int h) {
        width = w;
        height = h;
        const size_t pixels = size_t(w) * h;
        z.reset(new float[pixels]);
        prim_id.reset(new uint32_t[pixels]);
        instance_id.reset(new uint32_t[pixels]);
    }
    // The result's own buffers as a target.
    ImageTarget own() {
        return {rgba.get(), z.get(), prim_id.get(), instance_id.get(), work_pyramid.get(), work_polygon.get(),
                work_cube.get(), size_t(width)};
    }
    // Copies the images into `t` and lets the buffers go.
    void deliver(const ImageTarget& t);
    void release() {
        rgba.reset(); z.reset(); prim_id.reset(); instance_id.reset();
        work_pyramid.reset(); work_polygon.reset(); work_cube.reset();
        delivered = true;
    }
};

// The checks of every render's arguments (window inside the frame, 1, 4, 16 or 64 samples);
// prepares the camera. Throws std::invalid_argument.
void check_render_args(Camera& camera, const Window& window, const RenderOptions& options);

// Throws std::invalid_argument on bad input. Thread-safe for concurrent calls on one scene.
// With `into`, the images are written there and the result's buffers are empty (`delivered`).
RenderResult render(const Scene& scene, Camera camera, const Window& window, const RenderOptions& options,
                    const VisibleSet* previous, const ImageTarget* into = nullptr);

}  // namespace hiviz
