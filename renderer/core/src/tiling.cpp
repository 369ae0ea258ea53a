// Hierarchical polygon tiling (seed, second paper): see tiling.h.
//
// The recipe of a window: set up the coverage pyramid for the window (plus a one-pixel apron for
// the cosine kernel); traverse the instance order tree front to back, culling nodes whose box
// silhouette covers no vacant sample (5.2); inside each instance, its octree of BSP trees front
// to back, cubes culled the same way, each leaf's BSP tree front to back; tile every front-facing
// fragment from the (at most 2 x 2) pyramid cells as large as its bounds after its bounding box
// passed the visibility test (4.3, 9) with tile_poly (LISTING 1); instances whose bounds overlap (a conflict group)
// are tiled in z mode into a lazy z-buffer of the vacant samples they reach (6.1) and committed
// as a whole; finally the background is tiled through the root mask (4.5) and pixels resolved.
#include "tiling.h"

#include "geometry.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "bsp.h"
#include "cell_masks.h"
#include "coverage_masks.h"
#include "coverage_pyramid.h"
#include "faces.h"
#include "filter.h"
#include "pipeline.h"
#include "raster.h"
#include "sampling.h"
#include "util/check.h"
#include "util/clock.h"

namespace hiviz {

namespace {

constexpr int kMaxEdges = 32;
// 8^-l, the side of a level-l cell in level-0 cells, inverted (exact powers of two).
constexpr double kLevelScale[] = {1.0, 1.0 / 8, 1.0 / 64, 1.0 / 512, 1.0 / 4096, 1.0 / 32768, 1.0 / 262144, 1.0 / 2097152};
// Relative widening of a cube before its silhouette is tiled: fragments clipped to the cube sit
// on its faces up to float rounding.
constexpr float kCubeSlack = 1e-4f;

// E(X, Y) = dx (Y - py) - dy (X - px) + off; a sample is inside when E >= 0 (raster.h).
struct TileEdge {
    int64_t px, py, dx, dy, off;
    int64_t at(int64_t X, int64_t Y) const { return dx * (Y - py) - dy * (X - px) + off; }
};

// The edge p -> q with raster.h's fill rule (edge_owns).
TileEdge fill_rule_edge(const ScreenVertex& p, const ScreenVertex& q) {
    TileEdge e{p.X, p.Y, q.X - p.X, q.Y - p.Y, 0};
    e.off = edge_owns(e.dx, e.dy) ? 0 : -1;
    return e;
}

enum class Mode { Tile, Probe, ZCollect };

// The 8 x 8 jittered sample offsets of every pattern (sampling.h), made once.
const SamplePattern& jittered_samples() {
    static const SamplePattern sp(kCellSide);
    return sp;
}

// The 64 samples of a level-0 cell as cell_masks.h takes them: each jitter pattern's (a pixel's),
// then point sampling's pixel centers of an 8 x 8 block (4.5), made once.
const CellSamples* cell_samples() {
    static const std::array<CellSamples, kJitterPatterns + 1> table = [] {
        std::array<CellSamples, kJitterPatterns + 1> t;
        const SamplePattern& sp = jittered_samples();
        for (int p = 0; p < kJitterPatterns; ++p)
            for (int k = 0; k < 64; ++k) {
                t[p].x[k] = double(sp.ox[p][k]);
                t[p].y[k] = double(sp.oy[p][k]);
            }
        for (int k = 0; k < 64; ++k) {
            t[kJitterPatterns].x[k] = double((k & 7) * kSubpixel + kSubpixel / 2);
            t[kJitterPatterns].y[k] = double((k >> 3) * kSubpixel + kSubpixel / 2);
        }
        return t;
    }();
    return table.data();
}

// A face clips to at most its vertices + 5 (the near plane and the guard band's four sides). A
// clipped face is drawn as its triangles, so only a lone triangle is drawn clipped: as a fan of
// at most 3 + 5 - 2 triangles; an unclipped face has at most kMaxFaceTriangles.
constexpr int kMaxClippedVertices = kMaxFaceVertices + 5;
constexpr int kMaxHitTriangles = std::max(kMaxFaceTriangles, 3 + 5 - 2);

// A polygon tiled whole that the z-buffer draws as several triangles: a face (faces.h), or a
// triangle clipped into a fan (v0, vk, vk+1). It says which triangle a sample shows, for its id
// and depth (each has its own depth plane in the z-buffer). Coverage needs nothing of it: a
// convex polygon's edges own exactly the samples its triangles own, on diagonals and vertices
// too. (The fill rule's owning directions form a half-plane, and at a vertex every diagonal
// points between the two edges, so it is owned when both edges are, and not when neither is.)
struct FaceHit {
    int triangles = 0, sigma = 1;
    bool fan = false;                 // a clipped triangle's fan: one primitive
    const ScreenVertex* v = nullptr;  // the snapped polygon (its setup's)
    uint8_t corner[kMaxFaceTriangles][3] = {};  // a face's triangles, as positions in v
    // Per triangle, its edges (bit k: corner k -> k + 1) that are not the polygon's own edges
    // a -> a + 1: its diagonals. The polygon's edges, in the same direction, are the tiled ones.
    uint8_t inner_edges[kMaxHitTriangles] = {};

    int corner_of(int i, int k) const { return fan ? (k == 0 ? 0 : i + k) : corner[i][k]; }
    void find_inner_edges(int n) {
        for (int i = 0; i < triangles; ++i) {
            inner_edges[i] = 0;
            for (int k = 0; k < 3; ++k) {
                const int a = corner_of(i, k), b = corner_of(i, k == 2 ? 0 : k + 1);
                if (b != (a + 1 == n ? 0 : a + 1)) inner_edges[i] |= uint8_t(1u << k);
            }
        }
    }
    // The triangle (0, 1, ...) that owns the sample, by raster.h's predicate; -1 if none does.
    // `in_polygon`: the sample is known to be the polygon's (its exact edges own it), and so
    // owned by each triangle's outer edges: only the diagonals are tested, and the last triangle
    // is not, since the triangles split the polygon and the fill rule gives each sample on a
    // diagonal to one side, so exactly one owns it.
    int triangle_at(int64_t SX, int64_t SY, bool in_polygon) const {
        const int tested = in_polygon ? triangles - 1 : triangles;
        for (int i = 0; i < tested; ++i) {
            bool in = true;
            for (unsigned rest = in_polygon ? inner_edges[i] : 7u; rest && in; rest &= rest - 1) {
                const int k = __builtin_ctz(rest);
                const ScreenVertex& a = v[corner_of(i, k)];
                const ScreenVertex& b = v[corner_of(i, k == 2 ? 0 : k + 1)];
                in = (sigma > 0 ? fill_rule_edge(a, b) : fill_rule_edge(b, a)).at(SX, SY) >= 0;
            }
            if (in) return i;
        }
        return in_polygon ? triangles - 1 : -1;
    }
    DepthPlane plane(int i) const { return DepthPlane::of(v[corner_of(i, 0)], v[corner_of(i, 1)], v[corner_of(i, 2)]); }
    // plane(i), made on the first sample that needs it and kept with the face's setup.
    const DepthPlane& plane_of(int i) const {
        if (!(planes_made >> i & 1)) {
            planes[i] = plane(i);
            planes_made |= 1u << i;
        }
        return planes[i];
    }
    mutable uint32_t planes_made = 0;
    DepthPlane* planes = nullptr;  // kMaxHitTriangles of them, the slot's (SetupSlots::hit_planes)
};

struct TilePoly {
    int n = 0;
    TileEdge e[kMaxEdges];
    double inv_right[kMaxEdges], inv_down[kMaxEdges];  // 1 / (-dy S0), 1 / (dx S0): a fine cell's side steps
    int64_t right0[kMaxEdges], down0[kMaxEdges];       // -dy S0, dx S0: the same steps
    double x_slope[kMaxEdges], y_slope[kMaxEdges];     // -dy, dx: how E grows with X and Y (cell_masks.h)
    uint32_t vector_edges = 0;  // edges whose level-0 masks are computed whole (cell_masks.h)
    int64_t minX = 0, minY = 0, maxX = 0, maxY = 0;  // fixed-point bounds of the region
    // The rectangle the bounding-box test (4.3) looks at: the bounds, or for a BSP piece the part
    // of its face's bounds inside its leaf's silhouette. Tiling keeps to the face's bounds: a
    // piece is its face cut by snapped lines, which can meet a little outside the leaf.
    int64_t testX0 = 0, testY0 = 0, testX1 = 0, testY1 = 0;
    bool tight_test = false;  // the test rectangle is set and smaller than the bounds
    QuantColor color{};
    float rgb[3] = {0, 0, 0};
    uint32_t inst = kNone, prim = kNone;  // kNone: the background; a face: its first triangle
    DepthPlane plane;
    const FaceHit* face = nullptr;  // a face of several triangles
    bool far_test = false;  // some samples may lie beyond the far plane
    uint32_t exact_edges = ~0u;  // edges whose unsure samples are settled exactly (else: table)

    float w_at(int64_t SX, int64_t SY) const { return plane.w_at(SX, SY); }
    // The depth the z-buffer gives the sample (its own triangle's plane).
    float depth_at(int64_t SX, int64_t SY) const {
        float w;
        prim_at(SX, SY, w);
        return w;
    }
    // The primitive and depth a sample of the polygon shows.
    // Only for samples the polygon covers: with exact edges, they are inside it.
    uint32_t prim_at(int64_t SX, int64_t SY, float& w) const {
        if (!face) { w = w_at(SX, SY); return prim; }
        const int i = std::max(face->triangle_at(SX, SY, exact_edges == ~0u), 0);
        w = i == 0 ? w_at(SX, SY) : face->plane_of(i).w_at(SX, SY);
        return face->fan ? prim : prim + uint32_t(i);
    }
};

// Per level-0 cell of a conflict group: the nearest fragment at each sample (6.1).
struct ZBlock {
    float w[64];
    uint32_t inst[64], prim[64];
};

class Tiler {
public:
    // Z and ids are written straight into `out`'s buffers (allocated here); resolve() adds color
    // and the work images.
    Tiler(const Scene& scene, const Camera& camera, const Window& window, const RenderOptions& options, RenderResult& out,
          bool into_target)
        : m_scene(scene), m_tiling(scene.tiling()), m_camera(camera), m_options(options), m_window(window), m_order(center_order()),
          m_samples(jittered_samples()) {
        m_point = options.samples_per_side == 1;
        m_exact = options.exact_masks;
        // The mask tables, looked up once here: each lookup goes through a call_once (a lock
        // and a thread-local), too dear per pyramid cell.
        for (int p = 0; p < kJitterPatterns; ++p) m_fine_tables[p] = m_point ? &pixel_block_table() : &jittered_pixel_table(p);
        m_cell_mask = cell_mask_function();
        m_cell_samples = cell_samples();
        const bool cosine = !m_point && options.filter == Filter::Cosine;
        // The region tiled: the window, plus the cosine kernel's one-pixel apron (4.4).
        const int apron = cosine ? 1 : 0;
        m_rx0 = window.x0 - apron;
        m_ry0 = window.y0 - apron;
        m_rw = window.w + 2 * apron;
        m_rh = window.h + 2 * apron;
        // Level-0 cells: pixels, or 8 x 8 blocks of pixels aligned on the global grid (4.5), so
        // a block's table quantization does not depend on where a window starts.
        m_cell_px = m_point ? kCellSide : 1;
        m_S0_bits = kSubpixelBits + (m_point ? 3 : 0);
        m_S0 = int64_t(1) << m_S0_bits;
        static_assert(kCellSide == 8 && kSubpixel == int64_t(1) << kSubpixelBits);
        m_fx0 = int(floor_div(m_rx0, m_cell_px));
        m_fy0 = int(floor_div(m_ry0, m_cell_px));
        const int fx1 = int(floor_div(m_rx0 + m_rw - 1, m_cell_px)), fy1 = int(floor_div(m_ry0 + m_rh - 1, m_cell_px));
        m_OX = int64_t(m_fx0) * m_S0;
        m_OY = int64_t(m_fy0) * m_S0;
        auto initial = [this](int fx, int fy) -> Mask64 {
            if (!m_point) return 0;
            Mask64 m = 0;  // pixels of the block outside the window start covered
            for (int j = 0; j < kCellSide; ++j)
                for (int i = 0; i < kCellSide; ++i) {
                    const int px = (m_fx0 + fx) * kCellSide + i, py = (m_fy0 + fy) * kCellSide + j;
                    if (px < m_rx0 || px >= m_rx0 + m_rw || py < m_ry0 || py >= m_ry0 + m_rh) m |= Mask64(1) << (j * 8 + i);
                }
            return m;
        };
        // Cells start vacant but where point sampling's blocks reach past the window.
        m_pyr.reset(fx1 - m_fx0 + 1, fy1 - m_fy0 + 1, m_point ? std::function<Mask64(int, int)>(initial) : nullptr);
        HIVIZ_CHECK_LE(m_pyr.levels(), int(std::size(kLevelScale)), "coverage pyramid levels (a window of at most 8^7 level-0 cells a side)");
        m_visits_cube.resize(m_pyr.levels());
        m_visits_poly.resize(m_pyr.levels());
        for (int l = 0; l < m_pyr.levels(); ++l) {
            m_visits_cube[l].assign(size_t(m_pyr.nx(l)) * m_pyr.ny(l), 0);
            m_visits_poly[l].assign(size_t(m_pyr.nx(l)) * m_pyr.ny(l), 0);
        }
        if (!m_point) m_filter.reset(cosine ? FilterKind::Cosine : FilterKind::Box, m_rx0, m_ry0, m_rw, m_rh);
        const size_t pixels = size_t(window.w) * window.h;
        // Into a target, color and work images go straight there at resolve; depth and ids are
        // kept here while tiling (m_rank shares their indexing) and copied there.
        if (into_target) out.allocate_ids(window.w, window.h); else out.allocate(window.w, window.h);
        m_inst = out.instance_id.get();
        m_prim = out.prim_id.get();
        m_z = out.z.get();
        std::fill(m_inst, m_inst + pixels, kNone);
        std::fill(m_prim, m_prim + pixels, kNone);
        std::fill(m_z, m_z + pixels, 0.f);  // 1 / depth until resolve(): none, an infinite depth
        m_rank.assign(pixels, 64);
        if (m_point) m_rgba.assign(pixels * 4, 0.f);

        // Culling planes: the region widened by two pixels; clipping planes as the pipeline's.
        camera.frustum(m_rx0 - 2.0, m_ry0 - 2.0, m_rx0 + m_rw + 2.0, m_ry0 + m_rh + 2.0, m_cull_planes);
        clip_planes(camera, m_clip_planes);
        m_w_far = float(1.0 / camera.far_plane);
        stats.coverage_pyramid_bytes = m_pyr.bytes();
        stats.samples = uint64_t(m_rw) * m_rh * (m_point ? 1 : 64);
    }

    void render() {
        const ArrayView<InstanceKdNode> kd = m_tiling.kd_nodes();
        if (kd.size) visit_kd(0);
        // The background through the root mask (4.5): an edgeless polygon tiles every vacant sample.
        TilePoly bg;
        const float* b = m_options.background;
        bg.color = filter_color(b[0] * b[3], b[1] * b[3], b[2] * b[3], b[3], "the background");
        for (int k = 0; k < 3; ++k) bg.rgb[k] = b[k];
        m_count_visits = false;
        tile_into_pyramid(bg, Mode::Tile, m_visits_poly);
    }

    // The images, into `into` (rows of into->stride pixels) or the result's own buffers.
    void resolve(RenderResult& out, const ImageTarget* into) {
        const int W = m_window.w, H = m_window.h;
        const ImageTarget t = into ? *into : out.own();
        const size_t S = t.stride;
        if (m_point) {
            for (int y = 0; y < H; ++y) std::copy_n(m_rgba.data() + 4 * size_t(y) * W, 4 * size_t(W), t.rgba + 4 * size_t(y) * S);
        } else {
            m_filter.resolve(m_window.x0, m_window.y0, W, H, t.rgba, S);
        }
        // Depth from 1 / depth, once per pixel rather than at every nearer sample (set_hit).
        for (int y = 0; y < H; ++y)
            for (int x = 0; x < W; ++x) t.z[size_t(y) * S + x] = float(1.0 / double(m_z[size_t(y) * W + x]));
        if (into) {
            for (int y = 0; y < H; ++y) {
                std::copy_n(m_prim + size_t(y) * W, W, t.prim_id + size_t(y) * S);
                std::copy_n(m_inst + size_t(y) * W, W, t.instance_id + size_t(y) * S);
            }
        }
        amortize(m_visits_cube, t.work_cube, S);
        amortize(m_visits_poly, t.work_polygon, S);
        // No z-pyramid here: the coverage pyramid's cells are the cube and polygon images, whose
        // sum is the total of seed 9, Figure 3 (work images add up, as for the z-buffers).
        for (int y = 0; y < H; ++y) std::fill_n(t.work_pyramid + size_t(y) * S, W, 0.f);
        stats.pyramid_cells_visited = stats.cells_visited_cube + stats.cells_visited_polygon;
        if (into) {
            m_z = nullptr;
            m_prim = m_inst = nullptr;
            out.release();
        }
    }

    Stats stats;

private:
    // --- work images (seed 9, Figure 3) ---------------------------------------------------------

    // A visit to a cell adds 1 / (its pixels in the window) to each of them; img's rows are S
    // pixels apart.
    void amortize(const std::vector<std::vector<uint32_t>>& visits, float* img, size_t S) const {
        const int W = m_window.w, H = m_window.h;
        if (m_cell_px != 1)  // else level 0 sets every pixel
            for (int y = 0; y < H; ++y) std::fill_n(img + size_t(y) * S, W, 0.f);
        for (int l = 0; l < m_pyr.levels(); ++l) {
            if (l == 0 && m_cell_px == 1) {  // a level-0 cell is a pixel: its visits are its own
                const int dx = m_window.x0 - m_fx0, dy = m_window.y0 - m_fy0;  // the apron
                for (int y = 0; y < H; ++y) {
                    const uint32_t* v = &visits[0][size_t(y + dy) * m_pyr.nx(0) + dx];
                    float* row = img + size_t(y) * S;
                    for (int x = 0; x < W; ++x) row[x] = float(v[x]);
                }
                continue;
            }
            const int64_t side = int64_t(m_cell_px) << (3 * l);  // pixels per cell side
            for (int cy = 0; cy < m_pyr.ny(l); ++cy)
                for (int cx = 0; cx < m_pyr.nx(l); ++cx) {
                    const uint32_t v = visits[l][size_t(cy) * m_pyr.nx(l) + cx];
                    if (!v) continue;
                    const int64_t gx0 = int64_t(m_fx0) * m_cell_px + cx * side, gy0 = int64_t(m_fy0) * m_cell_px + cy * side;
                    const int x0 = int(std::max<int64_t>(gx0, m_window.x0)), x1 = int(std::min<int64_t>(gx0 + side, m_window.x0 + W));
                    const int y0 = int(std::max<int64_t>(gy0, m_window.y0)), y1 = int(std::min<int64_t>(gy0 + side, m_window.y0 + H));
                    if (x0 >= x1 || y0 >= y1) continue;
                    const float add = float(v) / float(int64_t(x1 - x0) * (y1 - y0));
                    for (int y = y0; y < y1; ++y)
                        for (int x = x0; x < x1; ++x) img[size_t(y - m_window.y0) * S + (x - m_window.x0)] += add;
                }
        }
    }

    // --- traversal ------------------------------------------------------------------------------

    InstanceView world_view() const {
        InstanceView v;
        v.cam_from_local = m_camera.view.to_float();
        v.eye_local = {float(m_camera.position[0]), float(m_camera.position[1]), float(m_camera.position[2])};
        return v;
    }

    InstanceView instance_view(uint32_t instance) const {
        InstanceView v;
        v.instance = instance;
        v.proto = &m_scene.prototypes[m_scene.instance_prototype[instance]];
        const AffineD m = m_camera.view * m_scene.instance_affine(instance);
        v.cam_from_local = m.to_float();
        set_eye_and_handedness(v, m);
        v.similar = m.is_similarity();
        return v;
    }

    void visit_kd(uint32_t index) {
        const InstanceKdNode& n = m_tiling.kd_nodes()[index];
        Box3 box;
        box.lo = {n.lo[0], n.lo[1], n.lo[2]};
        box.hi = {n.hi[0], n.hi[1], n.hi[2]};
        if (box_visibility(box, world_view()) != Visibility::Visible) return;
        if (n.axis == kKdLeaf) {
            const uint32_t* items = m_tiling.kd_items().data + n.item_begin;
            if (n.item_count == 1) {
                const InstanceView view = instance_view(items[0]);
                if (!view.singular) return visit_instance(view, Mode::Tile);
            }
            // A conflict group: no clean plane orders these instances (lazy z-buffer, 6.1); or a
            // flattened instance, which no eye orders: its faces lie in one plane, every sample
            // a tie, which the lazy z-buffer settles by the z-buffer's rule (smaller primitive).
            ++stats.lazy_z_groups;
            for (uint32_t k = 0; k < n.item_count; ++k) visit_instance(instance_view(items[k]), Mode::ZCollect);
            commit_lazy();
            return;
        }
        const float eye = float(m_camera.position[n.axis]);
        const bool below_first = eye < n.split;
        visit_kd(below_first ? n.below : n.above);
        visit_kd(below_first ? n.above : n.below);
    }

    void visit_instance(const InstanceView& view, Mode mode) {
        const BspOctree& tree = m_tiling.prototype(m_scene.instance_prototype[view.instance]);
        if (tree.empty()) return;
        ++stats.instances_visited;
        m_view = &view;
        m_tree = &tree;
        visit_cube(0, mode);
    }

    static int near_octant(const OctreeNode& n, const Vec3& eye) {
        const Vec3 c = n.center();
        return (eye.x > c.x ? 1 : 0) | (eye.y > c.y ? 2 : 0) | (eye.z > c.z ? 4 : 0);
    }

    void visit_cube(uint32_t index, Mode mode) {
        const OctreeNode& n = m_tree->nodes[index];
        const Visibility vis = box_visibility(n.box(), *m_view);
        if (vis != Visibility::Visible) return;
        if (n.first_child == kNone) {
            if (n.item_begin != kNone) {
                m_leaf_bounds_valid = m_last_silhouette_valid;
                m_leaf_bounds = m_last_silhouette;
                visit_bsp(n.item_begin, mode);
            }
            return;
        }
        int order[8];
        front_to_back_octants(near_octant(n, m_view->eye_local), order);
        for (int o : order)
            if (uint32_t c = n.child(o); c != kNone) visit_cube(c, mode);
    }

    // BSP front to back (5.1): the eye's side of the node's plane first. A subtree of at least
    // kCulledSubtree fragments below the leaf's root is culled by its bounding box like an octree
    // cube (5.2), and a visible one's silhouette bounds its fragments tighter than the leaf's.
    static constexpr uint32_t kCulledSubtree = 32;
    void visit_bsp(uint32_t index, Mode mode, bool leaf_root = true) {
        const BspNode& b = m_tree->bsp[index];
        if (leaf_root || b.subtree_fragments < kCulledSubtree) return visit_bsp_node(b, mode);
        Box3 box;
        box.lo = {b.lo[0], b.lo[1], b.lo[2]};
        box.hi = {b.hi[0], b.hi[1], b.hi[2]};
        if (box_visibility(box, *m_view) != Visibility::Visible) return;
        if (!m_last_silhouette_valid) return visit_bsp_node(b, mode);
        const Bounds2 saved_bounds = m_leaf_bounds;
        const bool saved_valid = m_leaf_bounds_valid;
        const Bounds2& s = m_last_silhouette;
        m_leaf_bounds = !saved_valid ? s
                                     : Bounds2{std::max(saved_bounds.minX, s.minX), std::max(saved_bounds.minY, s.minY),
                                               std::min(saved_bounds.maxX, s.maxX), std::min(saved_bounds.maxY, s.maxY)};
        m_leaf_bounds_valid = true;
        visit_bsp_node(b, mode);
        m_leaf_bounds = saved_bounds;
        m_leaf_bounds_valid = saved_valid;
    }

    void visit_bsp_node(const BspNode& b, Mode mode) {
        const Prototype& p = *m_view->proto;
        const uint32_t* idx = p.indices + 3 * size_t(b.plane_prim);
        const Vec3 v0 = p.vertex(idx[0]), v1 = p.vertex(idx[1]), v2 = p.vertex(idx[2]);
        const Vec3 normal = cross(v1 - v0, v2 - v0);
        const bool eye_in_front = dot(normal, m_view->eye_local - v0) >= 0;
        const uint32_t first = eye_in_front ? b.front : b.back, second = eye_in_front ? b.back : b.front;
        if (first != kNone) visit_bsp(first, mode, false);
        for (uint32_t k = 0; k < b.frag_count; ++k) draw_fragment(m_tree->fragments[b.frag_begin + k], mode);
        if (second != kNone) visit_bsp(second, mode, false);
    }

    // --- cubes (5.2) ----------------------------------------------------------------------------

    struct Bounds2 {
        int64_t minX, minY, maxX, maxY;
    };

    // Frustum test, then the silhouette of the box tiled in probe mode: visible as soon as it
    // covers a vacant sample. Boxes reaching the near plane (or far beyond the frame) are visible.
    Visibility box_visibility(const Box3& box_in, const InstanceView& view) {
        ++stats.nodes_visited;
        m_last_silhouette_valid = false;
        Box3 box = box_in;
        const Vec3 e = (box.hi - box.lo) * kCubeSlack;
        box.lo = box.lo - e;
        box.hi = box.hi + e;
        Vec3 c[8];
        for (int i = 0; i < 8; ++i) c[i] = view.cam_from_local.apply(box.corner(i));
        for (const Plane& pl : m_cull_planes) {
            int outside = 0;
            for (int i = 0; i < 8; ++i) outside += pl.evalf(c[i]) < 0;
            if (outside == 8) { ++stats.nodes_culled_frustum; return Visibility::OutsideFrustum; }
        }
        ScreenVertex s[8];
        for (int i = 0; i < 8; ++i) {
            if (-double(c[i].z) <= m_camera.near_plane) return Visibility::Visible;
            double rx, ry;
            m_camera.project(c[i].x, c[i].y, c[i].z, rx, ry);
            if (std::fabs(rx) > kGuardBandPixels || std::fabs(ry) > kGuardBandPixels) return Visibility::Visible;
            s[i] = {int64_t(std::nearbyint(rx * double(kSubpixel))), int64_t(std::nearbyint(ry * double(kSubpixel))), 0};
        }
        // The silhouette: the convex hull of the projected corners (monotone chain).
        std::sort(s, s + 8, [](const ScreenVertex& a, const ScreenVertex& b) { return a.X < b.X || (a.X == b.X && a.Y < b.Y); });
        ScreenVertex h[16];
        int k = 0;
        auto turn = [](const ScreenVertex& o, const ScreenVertex& a, const ScreenVertex& b) {
            return (a.X - o.X) * (b.Y - o.Y) - (a.Y - o.Y) * (b.X - o.X);
        };
        for (int i = 0; i < 8; ++i) {
            while (k >= 2 && turn(h[k - 2], h[k - 1], s[i]) <= 0) --k;
            h[k++] = s[i];
        }
        for (int i = 6, t = k + 1; i >= 0; --i) {
            while (k >= t && turn(h[k - 2], h[k - 1], s[i]) <= 0) --k;
            h[k++] = s[i];
        }
        const int n = k - 1;
        if (n < 3) return Visibility::Visible;
        TilePoly poly;
        poly.n = n;
        poly.minX = poly.maxX = h[0].X;
        poly.minY = poly.maxY = h[0].Y;
        for (int i = 0; i < n; ++i) {
            TileEdge& e2 = poly.e[i];
            e2 = {h[i].X, h[i].Y, h[i + 1].X - h[i].X, h[i + 1].Y - h[i].Y, 0};
            // Inclusive and dilated by two fixed-point units: conservative against snapping.
            e2.off = 2 * (std::llabs(e2.dx) + std::llabs(e2.dy));
            poly.minX = std::min(poly.minX, h[i].X); poly.maxX = std::max(poly.maxX, h[i].X);
            poly.minY = std::min(poly.minY, h[i].Y); poly.maxY = std::max(poly.maxY, h[i].Y);
        }
        poly.minX -= 3; poly.minY -= 3; poly.maxX += 3; poly.maxY += 3;
        m_last_silhouette = {poly.minX, poly.minY, poly.maxX, poly.maxY};
        m_last_silhouette_valid = true;
        if (!overlaps_region(poly)) { ++stats.nodes_culled_frustum; return Visibility::OutsideFrustum; }
        if (tile_into_pyramid(poly, Mode::Probe, m_visits_cube)) return Visibility::Visible;
        ++stats.nodes_culled_occlusion;
        return Visibility::Occluded;
    }

    // --- fragments ------------------------------------------------------------------------------

    // Clips a camera-space polygon to the near plane and the guard band (as the pipeline does).
    int clip(ClipVertex* poly, int count) const { return clip_polygon(poly, count, m_clip_planes, 5, 2); }

    void project(const double p[3], ScreenVertex& v) const { v = snap_vertex(m_camera, p); }

    // A color quantized for the filter. The box filter sums a pixel's 64 samples in 32 bits
    // (filter.h), so there a color's channels must lie within +-kMaxFilteredColor.
    QuantColor filter_color(float r, float g, float b, float a, const char* what) const {
        for (const float v : {r, g, b, a}) {
            HIVIZ_CHECK(std::isfinite(v), std::string("tiling: ") + what + " is not finite");
            if (!m_point && m_filter.kind() == FilterKind::Box)
                HIVIZ_CHECK(std::fabs(v) <= kMaxFilteredColor,
                            std::string("tiling's box filter takes colors of at most 256; ") + what + " is " + std::to_string(v));
        }
        return quantize_color(r, g, b, a);
    }

    Vec3 shade(uint32_t prim) const {
        return shade_face(m_scene, m_options, *m_view->proto, m_view->cam_from_local, m_view->mirrored, prim);
    }

    // What a fragment needs of its whole face (faces.h; a lone triangle is a face of one): where
    // it got to (the culling stage that stopped it, or kReady), its clipped and projected polygon,
    // bounds, depth plane and color. Fragments of one face share it; a window keeps the last
    // kSetupSlots of them (about two thirds of the fragments drawn repeat a face drawn shortly
    // before). A face of several triangles is drawn whole only where that covers exactly the
    // samples its triangles cover (kSplitFace: else as its triangles, each with its own setup).
    static constexpr int kSetupSlots = 1024, kCachedVertices = kMaxClippedVertices;
    // kFan: a lone triangle, clipped, whose snapped polygon is not convex (or has an edge of
    // no length): drawn as the fan triangles (v0, vk, vk+1) the z-buffer draws.
    enum Stage : uint8_t { kOutsideFrustum, kBackFacing, kNothingDrawn, kSplitFace, kFan, kReady };
    struct FaceSetup {
        Stage stage = kOutsideFrustum;
        bool far_test = false, shaded = false;
        int count = 0, sigma = 1;
        ScreenVertex v[kCachedVertices];
        int64_t minX = 0, minY = 0, maxX = 0, maxY = 0;
        Vec3 normal{};                // of the first triangle, camera space (float, as culling takes it)
        double inner[3] = {0, 0, 0};  // a point of the face's visible part (camera space)
        DepthPlane plane;             // the first triangle's
        FaceHit hit;                  // several triangles (a face, a clipped fan): which one a sample shows
        float rgb[3] = {0, 0, 0};
        QuantColor color{};
    };

    // The face starting at triangle `prim` (or, `lone`, the triangle `prim` alone) in the current
    // instance, set up (or found set up) for this window. The stages match the order of the
    // checks, so the stats count each fragment at the stage that stopped it (a face's as one,
    // a split face's once per triangle).
    FaceSetup& face_setup(uint32_t prim, bool lone) {
        const uint64_t key = ((uint64_t(m_view->instance) << 32) | prim) + 1;
        const size_t slot = ((key * 2 + lone) * 0x9E3779B97F4A7C15ull) >> (64 - 10);
        FaceSetup& t = m_setups[slot];
        static_assert(kSetupSlots == 1 << 10);
        SetupTag& tag = m_setup_tags[slot];
        if (tag.key == key && tag.window == m_window_number * 2 + lone) return t;
        tag = {key, m_window_number * 2 + lone};
        t.shaded = false;
        t.hit.triangles = 0;
        const Prototype& p = *m_view->proto;
        const FaceLoop loop = lone ? triangle_loop(p, prim) : face_loop(p, prim);
        const int n = loop.n;
        t.stage = kSplitFace;
        if (n == 0) return t;  // (never: the face's triangles fit together)
        Vec3 cam[kMaxFaceVertices];
        for (int k = 0; k < n; ++k) cam[k] = m_view->cam_from_local.apply(p.vertex(loop.vertex[k]));
        t.stage = kOutsideFrustum;
        for (const Plane& pl : m_cull_planes) {
            bool all_out = true;
            for (int k = 0; k < n && all_out; ++k) all_out = pl.evalf(cam[k]) < 0;
            if (all_out) return t;
        }
        t.stage = kBackFacing;
        const uint8_t* c0 = loop.corner[0];
        t.normal = cross(cam[c0[1]] - cam[c0[0]], cam[c0[2]] - cam[c0[0]]);
        const float facing = dot(t.normal, cam[c0[0]]);
        const bool front = m_view->mirrored ? facing > 0 : facing < 0;
        const uint32_t material = p.materials[prim];
        const bool culls = m_options.cull_backfaces && !m_scene.material_double_sided[material];
        // The z-buffer culls each triangle by its own facing: seen edge on, rounding may turn one
        // triangle of a face away and not another. Then the face is drawn as its triangles.
        for (int i = 1; i < loop.triangles && culls; ++i) {
            const uint8_t* c = loop.corner[i];
            const float f = dot(cross(cam[c[1]] - cam[c[0]], cam[c[2]] - cam[c[0]]), cam[c[0]]);
            if ((m_view->mirrored ? f > 0 : f < 0) != front) { t.stage = kSplitFace; return t; }
        }
        if (!front && culls) return t;
        t.stage = kNothingDrawn;

        // The face clipped and projected exactly as the pipeline does its triangles.
        ClipVertex poly[32];  // as many as clip_polygon may write
        for (int k = 0; k < n; ++k) poly[k] = {{double(cam[k].x), double(cam[k].y), double(cam[k].z)}};
        const int count = clip(poly, n);
        if (count < 3 || count > kCachedVertices) return t;  // a face clips to at most n + 5 vertices
        bool clipped = count != n;
        for (int k = 0; k < n && !clipped; ++k)
            clipped = poly[k].p[0] != cam[k].x || poly[k].p[1] != cam[k].y || poly[k].p[2] != cam[k].z;
        // The pipeline clips each triangle on its own: a clipped face would meet the clip planes
        // at other snapped points than its triangles do.
        if (clipped && loop.triangles > 1) { t.stage = kSplitFace; return t; }
        ScreenVertex* v = t.v;
        for (int k = 0; k < count; ++k) project(poly[k].p, v[k]);
        // Orientation on screen (twice the signed area); zero covers no sample.
        int64_t area = 0;
        for (int k = 0; k < count; ++k) {
            const ScreenVertex& a = v[k];
            const ScreenVertex& b = v[(k + 1) % count];
            area += a.X * b.Y - a.Y * b.X;
        }
        if (loop.triangles > 1) {
            // Whole only if the snapped polygon is still convex and each triangle keeps the
            // face's orientation: then the face's samples are exactly its triangles' (FaceHit).
            if (area == 0 || !snapped_face_ok(loop, v, area > 0 ? 1 : -1)) { t.stage = kSplitFace; return t; }
        } else {
            const int64_t tri_area = (v[1].X - v[0].X) * (v[2].Y - v[0].Y) - (v[1].Y - v[0].Y) * (v[2].X - v[0].X);
            if (area == 0 || (!clipped && tri_area == 0)) return t;
        }
        t.count = count;
        t.sigma = area > 0 ? 1 : -1;
        if (!bound(t)) return t;
        for (int a = 0; a < 3; ++a) t.inner[a] = 0;
        for (int k = 0; k < count; ++k)
            for (int a = 0; a < 3; ++a) t.inner[a] += poly[k].p[a] / count;
        // A clipped triangle is tiled whole as the intersection of its snapped edges' half-planes:
        // that is the z-buffer's fan only if the snapped polygon is convex with every fan
        // triangle turning its way (a snapped clip point can dent it, or two can coincide).
        if (clipped && !snapped_polygon_ok(v, count, t.sigma, count - 2, [](int i, int k) { return k == 0 ? 0 : i + k; })) {
            t.stage = kFan;
            return t;
        }
        FaceHit& h = t.hit;
        h.planes_made = 0;
        h.planes = m_hit_planes[slot];
        h.sigma = t.sigma;
        h.v = t.v;
        if (loop.triangles > 1) {  // a face, unclipped: v is its loop
            h.triangles = loop.triangles;
            h.fan = false;
            for (int i = 0; i < loop.triangles; ++i)
                for (int k = 0; k < 3; ++k) h.corner[i][k] = loop.corner[i][k];
        } else {  // a triangle; clipped, the z-buffer draws its fan
            if (count - 2 > kMaxHitTriangles) return t;  // (never: a triangle clips to 8 vertices)
            h.triangles = count - 2;
            h.fan = true;
        }
        h.find_inner_edges(count);
        t.plane = h.plane(0);
        t.stage = kReady;
        return t;
    }

    // A face's snapped polygon is convex (no turn against its orientation `sigma`) and each of its
    // triangles has the face's orientation.
    static bool snapped_face_ok(const FaceLoop& loop, const ScreenVertex* v, int sigma) {
        return snapped_polygon_ok(v, loop.n, sigma, loop.triangles, [&](int i, int k) { return int(loop.corner[i][k]); });
    }

    static int64_t turn(const ScreenVertex& a, const ScreenVertex& b, const ScreenVertex& c) {
        return (b.X - a.X) * (c.Y - a.Y) - (b.Y - a.Y) * (c.X - a.X);
    }

    // The snapped polygon v[0 .. n) is convex (no turn against `sigma`) and each of its
    // `triangles` (corner(i, k): the position in v of triangle i's corner k) turns its way.
    template <class Corner>
    static bool snapped_polygon_ok(const ScreenVertex* v, int n, int sigma, int triangles, Corner corner) {
        for (int k = 0; k < n; ++k) {
            const ScreenVertex &a = v[k], &b = v[(k + 1) % n], &c = v[(k + 2) % n];
            const int64_t tn = turn(a, b, c) * sigma;
            // A straight on (zero turn) is convex; a zero turn that doubles back is not.
            if (tn < 0 || (tn == 0 && (b.X - a.X) * (c.X - b.X) + (b.Y - a.Y) * (c.Y - b.Y) < 0)) return false;
        }
        for (int i = 0; i < triangles; ++i)
            if (turn(v[corner(i, 0)], v[corner(i, 1)], v[corner(i, 2)]) * sigma <= 0) return false;
        return true;
    }

    // The setup's screen bounds, and whether some of it may lie past the far plane; false if all
    // of it does: beyond the far plane the z-buffer draws nothing (per sample), nor does tiling.
    bool bound(FaceSetup& t) const {
        double wmin = INFINITY, wmax = 0;
        t.minX = t.maxX = t.v[0].X;
        t.minY = t.maxY = t.v[0].Y;
        for (int k = 0; k < t.count; ++k) {
            t.minX = std::min(t.minX, t.v[k].X); t.maxX = std::max(t.maxX, t.v[k].X);
            t.minY = std::min(t.minY, t.v[k].Y); t.maxY = std::max(t.maxY, t.v[k].Y);
            wmin = std::min(wmin, t.v[k].w); wmax = std::max(wmax, t.v[k].w);
        }
        if (wmax < double(m_w_far) * (1 - kDepthSlack)) return false;
        t.far_test = wmin < double(m_w_far) * (1 + kDepthSlack);
        return true;
    }

    // Fan triangle k (v0, vk, vk+1) of a kFan setup, set up as a triangle of its own with the
    // depth plane the z-buffer gives it; false if it covers no sample (no area, past the far plane).
    bool fan_triangle(const FaceSetup& fan, int k, FaceSetup& t) const {
        t = FaceSetup{};
        t.v[0] = fan.v[0]; t.v[1] = fan.v[k]; t.v[2] = fan.v[k + 1];
        const int64_t area = turn(t.v[0], t.v[1], t.v[2]);
        if (area == 0) return false;
        t.count = 3;
        t.sigma = area > 0 ? 1 : -1;
        t.normal = fan.normal;
        for (int a = 0; a < 3; ++a) t.inner[a] = fan.inner[a];
        if (!bound(t)) return false;
        t.plane = DepthPlane::of(t.v[0], t.v[1], t.v[2]);
        t.hit.triangles = 1;
        t.stage = kReady;
        return true;
    }

    // Whether the face starting at triangle `prim` is seen from behind by a margin that no
    // rounding of face_setup's own test can undo: that test (the pipeline's, in float camera
    // space) culls a face by its first triangle. Those faces, about half of what the
    // traversal reaches, are then culled before their vertices are transformed and clipped.
    // Here in double, in the instance's space (only where camera space is a similar copy of
    // it: angles kept), from float positions. The margin covers the camera-space test's
    // rounding: the angle to edge-on (a cosine of 0.01 at least), and float steps (~1e-7 of the
    // coordinates' size) against the triangle's smallest altitude (perimeter / twice the area:
    // what tilts its float normal) and against the eye's distance.
    bool clearly_back_facing(uint32_t prim) const {
        if (!m_options.cull_backfaces || !m_view->similar) return false;
        const Prototype& p = *m_view->proto;
        if (m_scene.material_double_sided[p.materials[prim]]) return false;
        const uint32_t* idx = p.indices + 3 * size_t(prim);
        auto d3 = [](Vec3 v) { return D3{v.x, v.y, v.z}; };
        const D3 v0 = d3(p.vertex(idx[0])), e1 = d3(p.vertex(idx[1])) - v0, e2 = d3(p.vertex(idx[2])) - v0;
        const D3 eye = d3(m_view->eye_local), d = eye - v0;
        const D3 n = cross(e1, e2);
        const double s = dot(n, d);  // > 0: seen from the front (counter-clockwise)
        if (!(s < 0)) return false;
        auto len = [](D3 v) { return std::sqrt(dot(v, v)); };
        auto size = [](D3 v) { return std::max({std::fabs(v.x), std::fabs(v.y), std::fabs(v.z)}); };
        const double cosine = -s / (len(n) * len(d));
        const double perimeter = len(e1) + len(e2) + len(e2 - e1);
        const double margin = 0.01 + 1e-5 * (size(v0) + size(eye)) * (perimeter / len(n) + 1 / len(d));
        return cosine > margin;  // false for degenerate triangles: NaN or an infinite margin
    }

    // A fragment: its face drawn whole, or (kSplitFace) as the face's triangles, each bounded by
    // the same cuts.
    void draw_fragment(const BspFragment& f, Mode mode) {
        if (clearly_back_facing(f.prim)) {
            ++stats.prims_considered;  // (not counted in the frustum: that test is skipped too)
            ++stats.faces_culled_early;
            return;
        }
        FaceSetup& t = face_setup(f.prim, false);
        if (t.stage == kSplitFace) {
            const int n = face_triangles(*m_view->proto, f.prim);
            ++stats.faces_split;
            for (int i = 0; i < n; ++i) draw_piece(f, face_setup(f.prim + uint32_t(i), true), f.prim + uint32_t(i), mode);
            return;
        }
        draw_piece(f, t, f.prim, mode);
    }

    void draw_piece(const BspFragment& f, FaceSetup& t, uint32_t prim, Mode mode) {
        if (t.stage == kFan) {
            ++stats.faces_split;
            const FaceSetup fan = t;  // (the fan triangles' setups are not kept: this is rare)
            FaceSetup tri;
            for (int k = 1; k + 1 < fan.count; ++k)
                if (fan_triangle(fan, k, tri)) draw_piece(f, tri, prim, mode);
            return;
        }
        ++stats.prims_considered;
        if (t.stage == kOutsideFrustum) return;
        ++stats.prims_in_frustum;
        if (t.stage == kBackFacing) return;
        ++stats.prims_front_facing;
        if (t.stage != kReady) return;

        TilePoly tp;
        tp.inst = m_view->instance;
        tp.prim = prim;
        tp.minX = tp.testX0 = t.minX; tp.maxX = tp.testX1 = t.maxX;
        tp.minY = tp.testY0 = t.minY; tp.maxY = tp.testY1 = t.maxY;
        tp.far_test = t.far_test;
        const bool whole = f.facet_begin == kNone;
        if (!whole && m_leaf_bounds_valid) {  // a piece lies in its leaf cube
            tp.testX0 = std::max(tp.testX0, m_leaf_bounds.minX); tp.testX1 = std::min(tp.testX1, m_leaf_bounds.maxX);
            tp.testY0 = std::max(tp.testY0, m_leaf_bounds.minY); tp.testY1 = std::min(tp.testY1, m_leaf_bounds.maxY);
            if (tp.testX0 > tp.testX1 || tp.testY0 > tp.testY1) return;
            tp.tight_test = true;
        }
        if (!overlaps_region(tp)) return;
        ++stats.prims_tiled;
        // The bounding-box test (4.3) before anything else is set up: most fragments that reach
        // here are hidden, and their edges and cuts would be computed for nothing. The setup
        // runs when the test finds the polygon showing, and tiling goes on from there (reveal).
        // (Bounding a piece by its face clipped to its cuts, and testing that, visited 7 % fewer
        // cells but took 6 % longer: the cuts were set up for pieces the face's box culls.)
        Placement at = place(tp, mode, m_visits_poly);
        if (at.verdict == Placement::Hidden) return;
        // Once the polygon shows: its edges, cuts and color (false: the piece has nothing to draw).
        auto setup = [&] {
            add_face_edges(t, tp);
            if (!whole && !add_cuts(f, t, tp)) return false;
            tp.plane = t.plane;
            if (t.hit.triangles > 1) tp.face = &t.hit;
            if (!t.shaded) {
                const Vec3 rgb = shade(prim);
                t.rgb[0] = rgb.x; t.rgb[1] = rgb.y; t.rgb[2] = rgb.z;
                t.color = filter_color(rgb.x, rgb.y, rgb.z, 1.f, "a material color times its lighting");
                t.shaded = true;
            }
            for (int k = 0; k < 3; ++k) tp.rgb[k] = t.rgb[k];
            tp.color = t.color;
            prepare_edges(tp);
            return true;
        };
        if (at.test ? !reveal(at, setup) : !setup()) return;
        tile_placed(tp, at, mode, m_visits_poly);
    }

    static void add_edge(TilePoly& tp, const ScreenVertex& a, const ScreenVertex& b) {
        if (tp.n < kMaxEdges) tp.e[tp.n++] = fill_rule_edge(a, b);
    }

    // The region: all of the face's edges (the clipped polygon's when clipped), oriented so the
    // inside is E >= 0, with raster.h's fill rule. Every piece keeps them: a piece's snapped
    // cuts alone could reach past a sliver's far edge.
    void add_face_edges(const FaceSetup& t, TilePoly& tp) const {
        for (int k = 0; k < t.count; ++k) {
            const ScreenVertex& a = t.v[k];
            const ScreenVertex& b = t.v[(k + 1) % t.count];
            if (t.sigma > 0) add_edge(tp, a, b); else add_edge(tp, b, a);
        }
        // In table mode only real edges are quantized: cuts inside a face are settled
        // exactly, or the two pieces' quantizations could leave a crack between them.
        tp.exact_edges = m_exact ? ~0u : ~((1u << tp.n) - 1);
    }

    // The cuts that bound a piece: the shared snapped segment, oriented for this side, so the
    // pieces of a face partition its samples exactly (bsp.h). False: the piece shows nothing.
    bool add_cuts(const BspFragment& f, const FaceSetup& t, TilePoly& tp) const {
        const uint32_t* facets = m_tree->facets.data + f.facet_begin + 1;
        const uint32_t n_facets = m_tree->facets[f.facet_begin];
        const double* inner = t.inner;  // for cuts that are not seen
        for (uint32_t q = 0; q < n_facets; ++q) {
            if (!facet_is_cut(facets[q])) continue;
            const BspCut& cut = m_tree->cuts[facet_cut(facets[q])];
            const int side = facet_side(facets[q]);
            const Vec3 P = m_view->cam_from_local.apply({cut.p[0], cut.p[1], cut.p[2]});
            const Vec3 Q = m_view->cam_from_local.apply({cut.q[0], cut.q[1], cut.q[2]});
            ClipVertex seg[16] = {{{P.x, P.y, P.z}}, {{Q.x, Q.y, Q.z}}};
            const int sn = clip_segment(seg);
            // The cut's line on screen: through the point of the projected segment nearest the
            // frame's center, snapped, along the segment's direction in double precision, drawn
            // a fixed length so that a short (or end-on) cut still has a well-defined line. Both
            // pieces compute it from the same record, and no window enters it. Anchored at a
            // clipped end instead (near the guard band, 2^18 pixels out when the near plane is
            // close to the eye), the direction's rounding moved the line by up to 2 pixels
            // across the frame.
            ScreenVertex sp{}, sq{};
            bool seen = sn == 2;
            if (seen) {
                double px, py, qx, qy;
                m_camera.project(seg[0].p[0], seg[0].p[1], seg[0].p[2], px, py);
                m_camera.project(seg[1].p[0], seg[1].p[1], seg[1].p[2], qx, qy);
                const double dx = qx - px, dy = qy - py, len2 = dx * dx + dy * dy;
                seen = len2 > 0;
                if (seen) {
                    const double cx = 0.5 * m_camera.width - px, cy = 0.5 * m_camera.height - py;
                    const double u = std::clamp((cx * dx + cy * dy) / len2, 0.0, 1.0);
                    sp = {int64_t(std::nearbyint((px + u * dx) * double(kSubpixel))),
                          int64_t(std::nearbyint((py + u * dy) * double(kSubpixel))), 0};
                    // 2^24 fixed-point units (2^16 pixels): the direction good to 2^-25 radian.
                    constexpr double kCutLength = 1 << 24;
                    const double len = std::sqrt(len2);
                    sq = sp;
                    sq.X += int64_t(std::nearbyint(dx / len * kCutLength));
                    sq.Y += int64_t(std::nearbyint(dy / len * kCutLength));
                }
            }
            if (!seen) {
                // The cut is not seen at all (behind the near plane, or projecting to a
                // point): the visible part lies on one side; that piece keeps it, the other
                // gets nothing.
                const D3 p{P.x, P.y, P.z}, q{Q.x, Q.y, Q.z}, in{inner[0], inner[1], inner[2]};
                const double s = dot(cross(q - p, in - p), D3{t.normal.x, t.normal.y, t.normal.z});
                if ((s > 0) != (side == 1)) return false;
                continue;
            }
            // Left of P -> Q in the face's winding is side `sigma` on screen.
            if ((side == 1) == (t.sigma > 0)) add_edge(tp, sp, sq); else add_edge(tp, sq, sp);
        }
        return true;
    }

    // Clips the segment seg[0] seg[1] to the near plane and guard band; returns 2 if some is left.
    int clip_segment(ClipVertex* seg) const {
        for (const Plane& pl : m_clip_planes) {
            const bool ain = pl.eval(seg[0].p[0], seg[0].p[1], seg[0].p[2]) >= 0;
            const bool bin = pl.eval(seg[1].p[0], seg[1].p[1], seg[1].p[2]) >= 0;
            if (ain && bin) continue;
            if (!ain && !bin) return 0;
            const ClipVertex x = plane_intersection(seg[0], seg[1], pl);
            if (ain) seg[1] = x; else seg[0] = x;
        }
        return 2;
    }

    bool overlaps_region(const TilePoly& tp) const {
        const int64_t rx0 = int64_t(m_rx0) * kSubpixel, ry0 = int64_t(m_ry0) * kSubpixel;
        const int64_t rx1 = int64_t(m_rx0 + m_rw) * kSubpixel, ry1 = int64_t(m_ry0 + m_rh) * kSubpixel;
        if (tp.tight_test) return tp.testX1 >= rx0 && tp.testX0 < rx1 && tp.testY1 >= ry0 && tp.testY0 < ry1;
        return tp.maxX >= rx0 && tp.minX < rx1 && tp.maxY >= ry0 && tp.minY < ry1;
    }

    // --- into the pyramid (4.3, 9) --------------------------------------------------------------

    struct CellRect {
        int x0, y0, x1, y1;
    };

    // The level-0 cell (clamped to 0..last) holding fixed-point offset d from the region's
    // corner: floor(d / S0) by a shift, S0 being a power of two.
    int level0_cell(int64_t d, int last) const { return int(std::clamp<int64_t>(d >> m_S0_bits, 0, last)); }

    // Where `tp` goes in the pyramid: the (at most 2 x 2) cells of the finest level whose cells
    // are as large as its bounds, and what their ancestors said of them on the way there.
    struct Placement {
        int l = 0, n = 0;     // the level and number of the cells to tile
        int cx[4], cy[4];     // the cells, of which `tile` (bit k) are tiled
        unsigned tile = 0;
        // Cells the bounding-box test must look into, in order, before the polygon is set up
        // (test_and_tile); `deferred` are tiled only if the polygon shows elsewhere. Both are
        // empty once a cell's vacant ancestor shows the polygon (`tile` then holds them all).
        unsigned test = 0, deferred = 0;
        enum Verdict { Hidden, ShowsVacant, Tile } verdict = Tile;
        CellRect bounds{};  // the level-0 cells under the polygon's bounds
    };

    // The cells to tile `tp` into, and the bounding-box test's first step: a covered ancestor
    // hides a cell; a vacant ancestor means the cell is vacant (its masks pristine) and shows the
    // polygon; the other cells are left to test_and_tile. Needs only the bounds, so a fragment is
    // placed before its edges are set up, and a hidden one never is. The seed tiles into the
    // smallest enclosing cell (4.3); a small polygon that straddles a coarse cell's border would
    // then start at that coarse cell (the root for one on the window's middle line) and visit
    // every level down to its size (ARCHITECTURE.md, "Tiling").
    Placement place(TilePoly& tp, Mode mode, std::vector<std::vector<uint32_t>>& visits) {
        m_visits = &visits;
        m_poly = &tp;
        m_mode = mode;
        Placement at;
        int fxa = 0, fya = 0, fxb = m_pyr.nx(0) - 1, fyb = m_pyr.ny(0) - 1;
        if (tp.inst != kNone || mode == Mode::Probe) {
            fxa = level0_cell(tp.minX - m_OX, fxb);
            fya = level0_cell(tp.minY - m_OY, fyb);
            fxb = level0_cell(tp.maxX - m_OX, fxb);
            fyb = level0_cell(tp.maxY - m_OY, fyb);
        }
        if (!m_exact && tp.inst != kNone) {
            // The paper's table masks may give a polygon a sample just past a vertex, in the next
            // cell; no neighbour takes it (their masks are the complement), so the box keeps it.
            fxa = std::max(fxa - 1, 0); fya = std::max(fya - 1, 0);
            fxb = std::min(fxb + 1, m_pyr.nx(0) - 1); fyb = std::min(fyb + 1, m_pyr.ny(0) - 1);
        }
        at.bounds = {fxa, fya, fxb, fyb};
        CellRect test = at.bounds;  // the bounding-box test's rectangle, in level-0 cells
        if (tp.tight_test) {
            const int nx = m_pyr.nx(0) - 1, ny = m_pyr.ny(0) - 1;
            test = {level0_cell(tp.testX0 - m_OX, nx), level0_cell(tp.testY0 - m_OY, ny),
                    level0_cell(tp.testX1 - m_OX, nx), level0_cell(tp.testY1 - m_OY, ny)};
        }
        int l = 0;
        while (l < m_pyr.root() && ((fxb >> (3 * l)) - (fxa >> (3 * l)) > 1 || (fyb >> (3 * l)) - (fya >> (3 * l)) > 1)) ++l;
        at.l = l;
        const int xa = fxa >> (3 * l), xb = fxb >> (3 * l), ya = fya >> (3 * l), yb = fyb >> (3 * l);
        // Reading the ancestors' masks on the way down is counted apart from the cells the seed
        // counts (tiling starts at the enclosing cells, 4.3). The cells share their path down to
        // the smallest cell enclosing them all, read once.
        auto step = [&](int a, int x, int y, bool& covered, bool& vacant) {
            if (m_count_visits) ++stats.cells_visited_path;
            const int bx = (x >> (3 * (a - 1 - l))) & 7, by = (y >> (3 * (a - 1 - l))) & 7;
            const TriageMask& m = m_pyr.triage(a, x >> (3 * (a - l)), y >> (3 * (a - l)));
            covered = m.c >> (by * 8 + bx) & 1;
            vacant = m.v >> (by * 8 + bx) & 1;
        };
        int shared = l;  // the level of the smallest cell enclosing them all
        while (shared < m_pyr.root() && ((xa >> (3 * (shared - l))) != (xb >> (3 * (shared - l))) ||
                                         (ya >> (3 * (shared - l))) != (yb >> (3 * (shared - l))))) ++shared;
        bool shared_vacant = false, shared_covered = false;
        for (int a = m_pyr.root(); a > shared && !shared_covered && !shared_vacant; --a) step(a, xa, ya, shared_covered, shared_vacant);
        if (shared_covered) { at.verdict = Placement::Hidden; return at; }
        if (shared_vacant && mode == Mode::Probe) { at.verdict = Placement::ShowsVacant; return at; }
        bool shown = tp.inst == kNone;  // visible by the box test (which is for the model's polygons)
        m_rx = test;
        for (int y = ya; y <= yb; ++y) {
            for (int x = xa; x <= xb; ++x) {
                const int k = at.n++;
                at.cx[k] = x;
                at.cy[k] = y;
                bool vacant_path = shared_vacant, covered = false;
                for (int a = shared; a > l && !covered && !vacant_path; --a) step(a, x, y, covered, vacant_path);
                if (covered) continue;
                // A cell the test rectangle does not reach is tiled only if the polygon shows.
                const CellRect t = part_in_cell(test, l, x, y);
                if (t.x0 > t.x1 || t.y0 > t.y1) { at.deferred |= 1u << k; continue; }
                if (vacant_path) {
                    if (mode == Mode::Probe) { at.verdict = Placement::ShowsVacant; return at; }
                    shown = true;  // vacant: the polygon shows here
                    at.tile |= 1u << k;
                } else {
                    at.test |= 1u << k;  // the box test looks here, unless the polygon shows elsewhere
                }
            }
        }
        if (shown) {
            // Once one cell shows the polygon, the others are tiled untested: tile_poly skips
            // their covered subcells as the test would.
            at.tile |= at.test | at.deferred;
            at.test = at.deferred = 0;
        } else if (at.test) {
            ++stats.prims_tested;
        }
        if (!at.tile && !at.test) at.verdict = Placement::Hidden;
        return at;
    }

    // tile_poly from the placed cells (LISTING 1); in probe mode, whether it covers a vacant sample.
    bool tile_placed(TilePoly& tp, const Placement& at, Mode mode, std::vector<std::vector<uint32_t>>& visits) {
        if (at.verdict != Placement::Tile) return at.verdict == Placement::ShowsVacant;
        m_visits = &visits;
        m_poly = &tp;
        m_mode = mode;
        m_bounds = at.bounds;
        const uint32_t all = all_edges(tp);
        for (int k = 0; k < at.n; ++k) {
            if (!(at.tile >> k & 1)) continue;
            int64_t E[kMaxEdges];
            corner_values(tp, at.l, at.cx[k], at.cy[k], E);
            const bool r = at.l == 0 ? tile_fine(at.cx[k], at.cy[k], all, E) : tile(at.l, at.cx[k], at.cy[k], all, E);
            if (mode == Mode::Tile) m_pyr.propagate_up(at.l, at.cx[k], at.cy[k]);
            if (r && mode == Mode::Probe) return true;
        }
        return false;
    }

    // Tiles `tp` (a cube's silhouette or the background: no bounding-box test) into the pyramid
    // cells place() picks; in probe mode, returns whether it covers a vacant sample.
    bool tile_into_pyramid(TilePoly& tp, Mode mode, std::vector<std::vector<uint32_t>>& visits) {
        const Placement at = place(tp, mode, visits);
        prepare_edges(tp);
        return tile_placed(tp, at, mode, visits);
    }

    static uint32_t all_edges(const TilePoly& tp) { return tp.n == 32 ? 0xFFFFFFFFu : ((1u << tp.n) - 1); }

    // The edges' steps across a level-0 cell (an infinity where a side runs along the edge: never read).
    // And which edges' level-0 masks the vector compares make: exact ones that fit them.
    void prepare_edges(TilePoly& tp) const {
        tp.vector_edges = 0;
        for (int i = 0; i < tp.n; ++i) {
            const TileEdge& e = tp.e[i];
            tp.right0[i] = -e.dy * m_S0;
            tp.down0[i] = e.dx * m_S0;
            tp.inv_right[i] = 1.0 / double(tp.right0[i]);
            tp.inv_down[i] = 1.0 / double(tp.down0[i]);
            tp.x_slope[i] = double(-e.dy);
            tp.y_slope[i] = double(e.dx);
            const bool exact = m_exact || (tp.exact_edges >> i & 1);
            if (exact && m_cell_mask && cell_edge_fits(e.dx, e.dy)) tp.vector_edges |= 1u << i;
        }
    }

    // Edge values at the top-left corner of cell (l, cx, cy).
    void corner_values(const TilePoly& tp, int l, int cx, int cy, int64_t* E) const {
        const int64_t S = m_S0 << (3 * l);
        const int64_t X0 = m_OX + cx * S, Y0 = m_OY + cy * S;
        for (int i = 0; i < tp.n; ++i) E[i] = tp.e[i].at(X0, Y0);
    }

    // The bounding-box test (4.3) of the cells place() left to test, fused with tiling them:
    // false if the polygon is hidden there (or has nothing to draw); else it is set up, tiled
    // into the first cell that shows it, and `at.tile` holds the cells still to tile.
    template <class Setup>
    bool reveal(Placement& at, Setup& setup) {
        m_bounds = at.bounds;
        unsigned past_test = 0;  // hidden where the test looked, but the polygon reaches further
        for (int k = 0; k < at.n; ++k) {
            if (!(at.test >> k & 1)) continue;
            const Reveal r = test_and_tile(at.l, at.cx[k], at.cy[k], setup);
            if (r == Reveal::Nothing) return false;
            if (r == Reveal::Hidden) {
                if (!test_covers_bounds(at.l, at.cx[k], at.cy[k])) past_test |= 1u << k;
                continue;
            }
            if (m_mode == Mode::Tile) m_pyr.propagate_up(at.l, at.cx[k], at.cy[k]);
            // The later cells are tiled untested, as are those past the test rectangle.
            at.tile = (at.test & ~((2u << k) - 1)) | at.deferred | past_test;
            return true;
        }
        return false;
    }

    void count_visit(int l, int x, int y) {
        if (!m_count_visits) return;
        ++(*m_visits)[l][size_t(y) * m_pyr.nx(l) + x];
        if (m_visits == &m_visits_cube) ++stats.cells_visited_cube; else ++stats.cells_visited_polygon;
    }

    enum class Reveal { Hidden, Tiled, Nothing };  // Nothing: the polygon has nothing to draw

    // The bounding-box test (4.3) fused with tile_poly (LISTING 1). The test asks whether any
    // level-0 cell under the test rectangle m_rx is not covered: it descends the subcells under
    // the rectangle that are neither covered nor vacant until one shows a vacant sample. Only
    // then is the polygon set up (`setup`); the cell found is tiled, and each cell on the way
    // down is tiled as the recursion returns, skipping the subcells already looked into. Every
    // cell is visited once, not once by the test and again by tile_poly.
    template <class Setup>
    Reveal test_and_tile(int l, int cx, int cy, Setup& setup) {
        count_visit(l, cx, cy);
        const TilePoly& tp = *m_poly;
        int64_t E[kMaxEdges];
        if (l == 0) {
            if (m_pyr.fine(cx, cy) == kAllOnes) return Reveal::Hidden;
            if (!setup()) return Reveal::Nothing;
            corner_values(tp, 0, cx, cy, E);
            tile_fine_cell(cx, cy, all_edges(tp), E);
            return Reveal::Tiled;
        }
        const Mask64 rows = subcells_of(m_rx, l, cx, cy);
        TriageMask& cell = m_pyr.triage(l, cx, cy);
        Mask64 skip = 0;
        if (!(rows & cell.v)) {
            Reveal r = Reveal::Hidden;
            for (Mask64 active = rows & ~cell.c & ~cell.v; active && r == Reveal::Hidden; active &= active - 1) {
                const int b = __builtin_ctzll(active);
                const int sx = cx * 8 + (b & 7), sy = cy * 8 + (b >> 3);
                r = test_and_tile(l - 1, sx, sy, setup);
                if (r == Reveal::Nothing) return r;
                // A subcell hidden under the rectangle is skipped below unless the polygon
                // reaches past the rectangle in it (a BSP piece's test is its leaf's silhouette).
                if (r == Reveal::Tiled || test_covers_bounds(l - 1, sx, sy)) skip |= Mask64(1) << b;
                if (r == Reveal::Tiled && m_mode == Mode::Tile) absorb_subcell(cell, l, b, sx, sy);
            }
            if (r == Reveal::Hidden) return r;
        } else if (!setup()) {
            return Reveal::Nothing;
        }
        corner_values(tp, l, cx, cy, E);
        tile_cell(l, cx, cy, all_edges(tp), E, skip);
        return Reveal::Tiled;
    }

    // Whether, within cell (l, cx, cy), the test rectangle m_rx reaches as far as the bounds.
    bool test_covers_bounds(int l, int cx, int cy) const {
        if (!m_poly->tight_test) return true;
        const CellRect t = part_in_cell(m_rx, l, cx, cy), b = part_in_cell(m_bounds, l, cx, cy);
        return t.x0 == b.x0 && t.y0 == b.y0 && t.x1 == b.x1 && t.y1 == b.y1;
    }

    // Rectangle `r`'s part in cell (cx, cy) of level l, in level-0 cells (empty if x0 > x1).
    static CellRect part_in_cell(const CellRect& r, int l, int cx, int cy) {
        const int sh = 3 * l;
        return CellRect{std::max(r.x0, cx << sh), std::max(r.y0, cy << sh), std::min(r.x1, ((cx + 1) << sh) - 1),
                        std::min(r.y1, ((cy + 1) << sh) - 1)};
    }

    // LISTING 1, tile_poly, at a triage level l >= 1: the polygon's triage mask from its edges'
    // table masks, the write mask W = Cv & Pc, the active mask A = ~(W | Pv | Cc), subdivision
    // of active subcells with the edges that cross them, and propagation of their status.
    bool tile(int l, int cx, int cy, uint32_t edges, const int64_t* E) {
        count_visit(l, cx, cy);
        return tile_cell(l, cx, cy, edges, E, 0);
    }

    // tile's work at the cell, whose visit is counted; subcells `skip` are done already.
    bool tile_cell(int l, int cx, int cy, uint32_t edges, const int64_t* E, Mask64 skip) {
        const TilePoly& tp = *m_poly;
        const int64_t S = m_S0 << (3 * l), sub = S >> 3;
        const TriageTable& table = m_triage_table;
        const double scale = kLevelScale[l];  // 1 / 8^l, exact: the edges' steps at this level
        Mask64 pc = kAllOnes, pv = 0;
        uint32_t crossing = 0;
        for (uint32_t rest = edges; rest; rest &= rest - 1) {
            const int i = __builtin_ctz(rest);
            const TileEdge& e = tp.e[i];
            const EdgeCrossing x = classify_edge(E[i], -e.dy * S, e.dx * S, tp.inv_right[i] * scale, tp.inv_down[i] * scale);
            if (x.cls == EdgeClass::Outside) return false;  // the polygon misses this cell
            if (x.cls == EdgeClass::Inside) continue;       // the edge is dropped below here
            const TriageMask m = table.lookup(x);
            pc &= m.c;
            pv |= m.v;
            crossing |= 1u << i;
        }
        TriageMask& cell = m_pyr.triage(l, cx, cy);
        Mask64 active;
        if (mode_is(Mode::Tile)) {
            // A polygon reaching past the far plane writes no subcell whole: its samples are
            // tested one by one against the far plane (tile_fine_cell), as the z-buffer's are.
            const Mask64 w = tp.far_test ? 0 : cell.v & pc & ~skip;
            cell.c |= w;
            cell.v &= ~w;
            if (w) write_cells(l, cx, cy, w);
            active = ~(cell.c | pv);
        } else {
            if (mode_is(Mode::Probe) && (cell.v & pc)) return true;
            active = ~(cell.c | pv);  // z mode also descends into vacant cells: it needs depths
        }
        active &= bounds_mask(l, cx, cy) & ~skip;
        int64_t child[kMaxEdges], right[kMaxEdges], down[kMaxEdges];  // the edges' steps across a subcell
        if (active) {
            for (uint32_t rest = crossing; rest; rest &= rest - 1) {
                const int k = __builtin_ctz(rest);
                right[k] = -tp.e[k].dy * sub;
                down[k] = tp.e[k].dx * sub;
            }
        }
        while (active) {
            const int b = __builtin_ctzll(active);
            active &= active - 1;
            const int i = b & 7, j = b >> 3;
            for (uint32_t rest = crossing; rest; rest &= rest - 1) {
                const int k = __builtin_ctz(rest);
                child[k] = E[k] + right[k] * i + down[k] * j;
            }
            const int sx = cx * 8 + i, sy = cy * 8 + j;
            const bool r = l == 1 ? tile_fine(sx, sy, crossing, child) : tile(l - 1, sx, sy, crossing, child);
            if (m_mode == Mode::Probe) {
                if (r) return true;
                continue;
            }
            if (m_mode == Mode::Tile) absorb_subcell(cell, l, b, sx, sy);
        }
        return false;
    }

    bool mode_is(Mode m) const { return m_mode == m; }

    // LISTING 1's propagation: subcell b of `cell` (level l), cell (sx, sy) of level l - 1, was
    // tiled; its covered and vacant status goes into the cell's masks.
    void absorb_subcell(TriageMask& cell, int l, int b, int sx, int sy) {
        const Mask64 bit = Mask64(1) << b;
        if (m_pyr.cell_covered(l - 1, sx, sy)) cell.c |= bit;
        if (!m_pyr.cell_vacant(l - 1, sx, sy)) cell.v &= ~bit;
    }

    // The subcells of cell (l, cx, cy) that the polygon's bounding box reaches. An addition to
    // LISTING 1: near a vertex the edges' conservative masks leave subcells active that lie
    // inside every edge's band but outside the polygon; the box marks them vacant, so they are
    // never visited (ARCHITECTURE.md, "Tiling").
    Mask64 bounds_mask(int l, int cx, int cy) const { return subcells_of(m_bounds, l, cx, cy); }

    // The subcells of cell (l, cx, cy), l >= 1, under rectangle `r` of level-0 cells.
    static Mask64 subcells_of(const CellRect& r, int l, int cx, int cy) {
        const int sh = 3 * (l - 1);
        return subcell_block((r.x0 >> sh) - cx * 8, (r.y0 >> sh) - cy * 8, (r.x1 >> sh) - cx * 8, (r.y1 >> sh) - cy * 8);
    }

    // tile_poly at level 0: a one-bit mask of the cell's samples.
    bool tile_fine(int cx, int cy, uint32_t edges, const int64_t* E) {
        count_visit(0, cx, cy);
        return tile_fine_cell(cx, cy, edges, E);
    }

    // tile_fine's work at the cell, whose visit is counted.
    bool tile_fine_cell(int cx, int cy, uint32_t edges, const int64_t* E) {
        const TilePoly& tp = *m_poly;
        Mask64& cell = m_pyr.fine(cx, cy);
        const Mask64 vacant = ~cell;
        if (!vacant) return false;
        const int gx = m_fx0 + cx, gy = m_fy0 + cy;  // global pixel (or block)
        const int pattern = pattern_of(gx, gy);
        const FineTable& table = *m_fine_tables[pattern];
        Mask64 sure = kAllOnes, possible = kAllOnes;
        uint32_t settle = 0;  // crossing edges settled exactly at their unsure samples
        CellEdge vector_edges[kMaxEdges];  // crossing edges whose exact masks are computed whole
        int n_vector = 0;
        for (uint32_t rest = edges; rest; rest &= rest - 1) {
            const int i = __builtin_ctz(rest);
            if (tp.vector_edges >> i & 1) {
                // Only the corners are needed (inside, outside, or crossing): no table index.
                const int64_t e0 = E[i], e1 = e0 + tp.right0[i], e2 = e1 + tp.down0[i], e3 = e0 + tp.down0[i];
                if ((e0 | e1 | e2 | e3) >= 0) continue;     // inside at every corner
                if ((e0 & e1 & e2 & e3) < 0) return false;  // outside at every corner
                vector_edges[n_vector++] = {double(e0), tp.x_slope[i], tp.y_slope[i]};
                continue;
            }
            const bool exact = m_exact || (tp.exact_edges >> i & 1);
            const EdgeCrossing x = classify_edge(E[i], tp.right0[i], tp.down0[i], tp.inv_right[i], tp.inv_down[i]);
            if (x.cls == EdgeClass::Outside) return false;
            if (x.cls == EdgeClass::Inside) continue;
            const FineEdgeMask m = exact ? table.lookup_exact(x) : table.lookup(x);
            if (exact) {
                sure &= m.in;
                possible &= m.in | m.unsure;
                settle |= 1u << i;
            } else {
                // The paper's table lookup: the line through the interval midpoints decides.
                sure &= m.in | m.mid;
                possible &= m.in | m.mid;
            }
        }
        const int64_t X0 = m_OX + cx * m_S0, Y0 = m_OY + cy * m_S0;
        Mask64 in_vector = kAllOnes;
        if (n_vector) {
            in_vector = m_cell_mask(vector_edges, n_vector, m_cell_samples[m_point ? kJitterPatterns : pattern]);
            if (!(in_vector & vacant)) return false;
        }
        // Settle the unsure samples with the exact edge functions (raster.h's predicate).
        Mask64 w = vacant & in_vector & sure;
        Mask64 unsure = vacant & in_vector & possible & ~sure;
        while (unsure) {
            const int k = __builtin_ctzll(unsure);
            unsure &= unsure - 1;
            int64_t SX, SY;
            sample_position(gx, gy, pattern, k, SX, SY);
            bool in = true;
            for (uint32_t rest = settle; rest && in; rest &= rest - 1) {
                const int i = __builtin_ctz(rest);
                in = E[i] - tp.e[i].dy * (SX - X0) + tp.e[i].dx * (SY - Y0) >= 0;
            }
            if (in) w |= Mask64(1) << k;
        }
        if (tp.far_test && w) {
            for (Mask64 rest = w; rest; rest &= rest - 1) {
                const int k = __builtin_ctzll(rest);
                int64_t SX, SY;
                sample_position(gx, gy, pattern, k, SX, SY);
                if (tp.depth_at(SX, SY) < m_w_far) w &= ~(Mask64(1) << k);
            }
        }
        if (!w) return false;
        if (m_mode == Mode::Probe) return true;
        if (m_mode == Mode::ZCollect) {
            collect(cx, cy, gx, gy, pattern, w);
            return false;
        }
        cell |= w;
        write_samples(cx, cy, w, tp, pattern, [&](int k) {
            int64_t SX, SY;
            sample_position(gx, gy, pattern, k, SX, SY);
            return tp.w_at(SX, SY);
        });
        return false;
    }

    // The jitter pattern of level-0 cell (gx, gy) (global); point sampling has one.
    int pattern_of(int gx, int gy) const { return m_point ? 0 : jitter_pattern(gx, gy); }

    // Sample k of level-0 cell (gx, gy) (global): a jittered sample of pixel (gx, gy), or the
    // center of pixel (8 gx + i, 8 gy + j) when point sampling.
    void sample_position(int gx, int gy, int pattern, int k, int64_t& SX, int64_t& SY) const {
        const SamplePattern& sp = m_samples;
        if (m_point) {
            SX = (int64_t(gx) * 8 + (k & 7)) * kSubpixel + kSubpixel / 2;
            SY = (int64_t(gy) * 8 + (k >> 3)) * kSubpixel + kSubpixel / 2;
        } else {
            SX = int64_t(gx) * kSubpixel + sp.ox[pattern][k];
            SY = int64_t(gy) * kSubpixel + sp.oy[pattern][k];
        }
    }

    // Whole subcells W of cell (l, cx, cy) became the polygon's: every level-0 cell under them.
    void write_cells(int l, int cx, int cy, Mask64 w) {
        const TilePoly& tp = *m_poly;
        const int sh = 3 * (l - 1);
        while (w) {
            const int b = __builtin_ctzll(w);
            w &= w - 1;
            const int x0 = (cx * 8 + (b & 7)) << sh, y0 = (cy * 8 + (b >> 3)) << sh;
            const int x1 = std::min(x0 + (1 << sh), m_pyr.nx(0)), y1 = std::min(y0 + (1 << sh), m_pyr.ny(0));
            for (int y = y0; y < y1; ++y)
                for (int x = x0; x < x1; ++x) {
                    m_pyr.fine(x, y) = kAllOnes;
                    const int gx = m_fx0 + x, gy = m_fy0 + y;
                    const int pattern = pattern_of(gx, gy);
                    write_samples(x, y, kAllOnes, tp, pattern, [&](int k) {
                        int64_t SX, SY;
                        sample_position(gx, gy, pattern, k, SX, SY);
                        return tp.w_at(SX, SY);
                    });
                }
        }
    }

    // Samples `w` of level-0 cell (cx, cy) (jitter pattern `pattern`) show `tp`: filter them
    // (A-buffer: bit count x color) or write the pixels (point sampling); the pixel's ids and
    // depth come from its covered sample nearest the center.
    template <class DepthAt>
    void write_samples(int cx, int cy, Mask64 w, const TilePoly& tp, int pattern, DepthAt&& depth_at) {
        if (tp.inst != kNone) stats.pixels_written += uint64_t(__builtin_popcountll(w));
        const int gx = m_fx0 + cx, gy = m_fy0 + cy;
        if (m_point) {
            const float* bg = m_options.background;
            while (w) {
                const int k = __builtin_ctzll(w);
                w &= w - 1;
                const int px = gx * 8 + (k & 7) - m_window.x0, py = gy * 8 + (k >> 3) - m_window.y0;
                const size_t o = size_t(py) * m_window.w + px;
                if (tp.inst == kNone) {  // the background, composited as the z-buffer's resolve does
                    const double miss = double(bg[3]);
                    for (int c = 0; c < 3; ++c) m_rgba[4 * o + c] = float(miss * bg[c]);
                    m_rgba[4 * o + 3] = float(miss);
                    continue;
                }
                for (int c = 0; c < 3; ++c) m_rgba[4 * o + c] = tp.rgb[c];
                m_rgba[4 * o + 3] = 1.f;
                m_inst[o] = tp.inst;
                set_hit(o, tp, gx, gy, 0, k, depth_at);
            }
            return;
        }
        m_filter.add(gx, gy, w, tp.color);
        if (tp.inst == kNone) return;
        const int px = gx - m_window.x0, py = gy - m_window.y0;
        if (px < 0 || py < 0 || px >= m_window.w || py >= m_window.h) return;  // the apron
        const size_t o = size_t(py) * m_window.w + px;
        const int best = m_rank[o];
        if (!(w & m_order.closer[pattern][best])) return;
        for (int r = 0; r < best; ++r) {
            const int k = m_order.order[pattern][r];
            if (!(w & (Mask64(1) << k))) continue;
            m_rank[o] = uint8_t(r);
            m_inst[o] = tp.inst;
            set_hit(o, tp, gx, gy, pattern, k, depth_at);
            break;
        }
    }

    // Pixel o's primitive and 1 / depth: sample k's (of cell gx, gy). A whole face says which of its
    // triangles the sample shows.
    template <class DepthAt>
    void set_hit(size_t o, const TilePoly& tp, int gx, int gy, int pattern, int k, DepthAt&& depth_at) {
        if (!tp.face) {
            m_prim[o] = tp.prim;
            m_z[o] = depth_at(k);
            return;
        }
        int64_t SX, SY;
        sample_position(gx, gy, pattern, k, SX, SY);
        float w;
        m_prim[o] = tp.prim_at(SX, SY, w);
        m_z[o] = w;
    }

    // --- lazy z-buffer of a conflict group (6.1) ------------------------------------------------

    void collect(int cx, int cy, int gx, int gy, int pattern, Mask64 w) {
        const TilePoly& tp = *m_poly;
        const size_t cell = size_t(cy) * m_pyr.nx(0) + cx;
        // Made on the first conflict group: most frames have none.
        if (m_lazy_index.empty()) m_lazy_index.assign(size_t(m_pyr.nx(0)) * m_pyr.ny(0), kNone);
        if (m_lazy_index[cell] == kNone) {
            m_lazy_index[cell] = uint32_t(m_lazy_blocks.size());
            m_lazy_cells.push_back(uint32_t(cell));
            ZBlock blk;
            std::fill(blk.w, blk.w + 64, -1.f);
            std::fill(blk.inst, blk.inst + 64, kNone);
            std::fill(blk.prim, blk.prim + 64, kNone);
            m_lazy_blocks.push_back(blk);
            ++stats.lazy_z_cells;
        }
        ZBlock& blk = m_lazy_blocks[m_lazy_index[cell]];
        while (w) {
            const int k = __builtin_ctzll(w);
            w &= w - 1;
            int64_t SX, SY;
            sample_position(gx, gy, pattern, k, SX, SY);
            float z;
            const uint32_t prim = tp.prim_at(SX, SY, z);  // a face's: the triangle the sample shows
            const uint64_t key = (uint64_t(tp.inst) << 32) | prim;
            ++stats.samples_traversed;
            // Nearest wins; equal depth goes to the smaller (instance, primitive), as in the pipeline.
            if (z > blk.w[k] || (z == blk.w[k] && key < ((uint64_t(blk.inst[k]) << 32) | blk.prim[k]))) {
                blk.w[k] = z;
                blk.inst[k] = tp.inst;
                blk.prim[k] = prim;
            }
        }
    }

    // The group's nearest fragments become ordinary tiled samples: filtered, marked covered and
    // propagated up the pyramid.
    void commit_lazy() {
        for (size_t n = 0; n < m_lazy_cells.size(); ++n) {
            const uint32_t cell = m_lazy_cells[n];
            const int cx = int(cell % uint32_t(m_pyr.nx(0))), cy = int(cell / uint32_t(m_pyr.nx(0)));
            const ZBlock& blk = m_lazy_blocks[n];
            Mask64 todo = 0;
            for (int k = 0; k < 64; ++k)
                if (blk.inst[k] != kNone) todo |= Mask64(1) << k;
            Mask64& fine = m_pyr.fine(cx, cy);
            fine |= todo;
            while (todo) {
                const int k0 = __builtin_ctzll(todo);
                Mask64 same = 0;
                for (Mask64 rest = todo; rest; rest &= rest - 1) {
                    const int k = __builtin_ctzll(rest);
                    if (blk.inst[k] == blk.inst[k0] && blk.prim[k] == blk.prim[k0]) same |= Mask64(1) << k;
                }
                todo &= ~same;
                TilePoly tp;
                tp.inst = blk.inst[k0];
                tp.prim = blk.prim[k0];
                set_color(tp);
                write_samples(cx, cy, same, tp, pattern_of(m_fx0 + cx, m_fy0 + cy), [&](int k) { return blk.w[k]; });
            }
            m_pyr.propagate_up(0, cx, cy);
            m_lazy_index[cell] = kNone;
        }
        m_lazy_cells.clear();
        m_lazy_blocks.clear();
    }

    void set_color(TilePoly& tp) {
        const InstanceView view = instance_view(tp.inst);
        const InstanceView* saved = m_view;
        m_view = &view;
        const Vec3 rgb = shade(tp.prim);
        m_view = saved;
        tp.rgb[0] = rgb.x; tp.rgb[1] = rgb.y; tp.rgb[2] = rgb.z;
        tp.color = filter_color(rgb.x, rgb.y, rgb.z, 1.f, "a material color times its lighting");
    }

    const Scene& m_scene;
    const TilingStructures& m_tiling;
    const Camera& m_camera;
    const RenderOptions& m_options;
    Window m_window;
    const CenterOrder& m_order;
    const SamplePattern& m_samples;
    const TriageTable& m_triage_table = triage_table();
    const FineTable* m_fine_tables[kJitterPatterns] = {};
    CellMaskFunction m_cell_mask = nullptr;     // exact fine masks computed whole (cell_masks.h)
    const CellSamples* m_cell_samples = nullptr;  // per jitter pattern, then point sampling's
    bool m_point = false, m_exact = true;
    int m_rx0 = 0, m_ry0 = 0, m_rw = 0, m_rh = 0;  // the region tiled (pixels, global)
    int m_cell_px = 1;                           // pixels per level-0 cell side
    int64_t m_S0 = kSubpixel;                    // fixed-point units per level-0 cell side
    int m_S0_bits = kSubpixelBits;               // its log2
    int m_fx0 = 0, m_fy0 = 0;                    // global index of level-0 cell (0, 0)
    int64_t m_OX = 0, m_OY = 0;                  // its top-left corner, fixed point
    CoveragePyramid m_pyr;
    std::vector<std::vector<uint32_t>> m_visits_cube, m_visits_poly;
    std::vector<std::vector<uint32_t>>* m_visits = nullptr;
    bool m_count_visits = true;
    FilterBuffer m_filter;
    uint32_t *m_inst = nullptr, *m_prim = nullptr;  // out's buffers
    float* m_z = nullptr;  // out's: 1 / depth (w) until resolve()
    std::vector<float> m_rgba;
    std::vector<uint8_t> m_rank;
    Plane m_cull_planes[6];
    Plane m_clip_planes[5];
    float m_w_far = 0;

    // Traversal state.
    const InstanceView* m_view = nullptr;
    const BspOctree* m_tree = nullptr;
    Bounds2 m_last_silhouette{}, m_leaf_bounds{};
    bool m_last_silhouette_valid = false, m_leaf_bounds_valid = false;
    TilePoly* m_poly = nullptr;
    Mode m_mode = Mode::Tile;
    CellRect m_rx{};
    CellRect m_bounds{};  // the tiled polygon's (Placement::bounds)

    // The face setup slots, one set per thread (a window's own would cost clearing all of them), told
    // apart by a per-thread window number.
    // Which face a slot holds: (instance, primitive) + 1; and the window's number, times 2, plus
    // 1 if set up as a lone triangle (a face's fallback). Kept apart from the slots so that the
    // look-up reads a small array, not a line of a half-megabyte one.
    struct SetupTag {
        uint64_t key = 0, window = 0;
    };
    struct SetupSlots {
        std::unique_ptr<SetupTag[]> tags{new SetupTag[kSetupSlots]};
        std::unique_ptr<FaceSetup[]> slots{new FaceSetup[kSetupSlots]};
        // Each slot's hit planes (FaceHit::plane_of), apart: only faces of several triangles
        // read them, and in the slots they would push the hot fields into more cache lines.
        std::unique_ptr<DepthPlane[][kMaxHitTriangles]> hit_planes{new DepthPlane[kSetupSlots][kMaxHitTriangles]};
        uint64_t windows = 0;
    };
    static SetupSlots& thread_setups() {
        thread_local SetupSlots slots;
        return slots;
    }
    SetupTag* m_setup_tags = thread_setups().tags.get();
    FaceSetup* m_setups = thread_setups().slots.get();
    DepthPlane (*m_hit_planes)[kMaxHitTriangles] = thread_setups().hit_planes.get();
    uint64_t m_window_number = ++thread_setups().windows;

    // Lazy z-buffer blocks of the current conflict group.
    std::vector<uint32_t> m_lazy_index, m_lazy_cells;
    std::vector<ZBlock> m_lazy_blocks;
};

}  // namespace

void render_tiling(const Scene& scene, const Camera& camera, const Window& window, const RenderOptions& options,
                   RenderResult& out, const ImageTarget* into) {
    HIVIZ_CHECK(options.samples_per_side == 1 || options.samples_per_side == kCellSide,
                "tiling renders 1 (point sampled) or 64 (8 x 8 oversampled) samples per pixel");
    for (size_t p = 0; p < scene.prototypes.size(); ++p)
        HIVIZ_CHECK(scene.tiling().available(scene, p),
                    "tiling cannot order prototype " + std::to_string(p) +
                        ": its triangles cut each other into too many pieces for an octree of BSP trees "
                        "(seed 5.1); render this scene with hzb or zbuffer");
    auto t0 = std::chrono::steady_clock::now();
    Tiler tiler(scene, camera, window, options, out, into != nullptr);
    tiler.stats.time_clear_ms = ms_since(t0);
    auto t1 = std::chrono::steady_clock::now();
    tiler.render();  // an empty scene too: its frame is the background
    tiler.stats.time_traverse_ms = ms_since(t1);
    auto t2 = std::chrono::steady_clock::now();
    tiler.resolve(out, into);
    tiler.stats.time_resolve_ms = ms_since(t2);
    out.stats = tiler.stats;
}

}  // namespace hiviz
