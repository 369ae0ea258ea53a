// Building the octree of BSP trees (seed 5.1) and the instance order tree; their serialization.
#include "bsp.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>

#include "scene.h"
#include "util/check.h"

namespace hiviz {

namespace {

// A face's normal, in double, from its first triangle (whose plane the face takes); zero length
// for a degenerate face, which covers no sample and orders nothing.
D3 face_normal(const Prototype& p, const FaceLoop& loop) {
    const uint8_t* c = loop.corner[0];
    auto d3 = [&](int k) { const Vec3 f = p.vertex(loop.vertex[c[k]]); return D3{f.x, f.y, f.z}; };
    return cross(d3(1) - d3(0), d3(2) - d3(0));
}

// A convex polygon being clipped, with the source (facet) of the edge leaving each vertex.
struct BuildPoly {
    uint32_t prim;
    std::vector<D3> v;
    std::vector<uint32_t> src;
};

enum class Side { Front, Back, Coplanar, Split };

// Splits `in` by the plane n.x = d (front: n.x > d). A split records one cut, the segment where
// the plane meets the polygon, directed as the front piece runs along it; the front piece lies
// on its left (side 1) in the face's winding, the back piece on its right (side 0).
Side split(const BuildPoly& in, D3 n, double d, double eps, D3 face_normal, double face_size, BuildPoly& front,
           BuildPoly& back, std::vector<BspCut>& cuts) {
    const size_t nv = in.v.size();
    std::vector<double> dist(nv);
    std::vector<int> cls(nv);
    bool any_front = false, any_back = false;
    for (size_t i = 0; i < nv; ++i) {
        dist[i] = dot(n, in.v[i]) - d;
        cls[i] = dist[i] > eps ? 1 : (dist[i] < -eps ? -1 : 0);
        any_front |= cls[i] > 0;
        any_back |= cls[i] < 0;
    }
    if (!any_front && !any_back) return Side::Coplanar;
    if (!any_back) return Side::Front;
    if (!any_front) return Side::Back;
    const uint32_t c = uint32_t(cuts.size());
    const uint32_t cut_front = kFacetCutBase + (c << 1 | 1), cut_back = kFacetCutBase + (c << 1);
    front = {in.prim, {}, {}};
    back = {in.prim, {}, {}};
    for (size_t i = 0; i < nv; ++i) {
        const size_t j = (i + 1) % nv;
        const D3 a = in.v[i], b = in.v[j];
        const uint32_t s = in.src[i];
        const int ca = cls[i], cb = cls[j];
        if (ca >= 0) { front.v.push_back(a); front.src.push_back(ca == 0 && cb < 0 ? cut_front : s); }
        if (ca <= 0) { back.v.push_back(a); back.src.push_back(ca == 0 && cb > 0 ? cut_back : s); }
        if ((ca > 0 && cb < 0) || (ca < 0 && cb > 0)) {
            const D3 x = a + (b - a) * (dist[i] / (dist[i] - dist[j]));
            if (ca > 0) {  // leaving the front: the front piece continues along the plane
                front.v.push_back(x); front.src.push_back(cut_front);
                back.v.push_back(x); back.src.push_back(s);
            } else {
                front.v.push_back(x); front.src.push_back(s);
                back.v.push_back(x); back.src.push_back(cut_back);
            }
        }
    }
    double cut_length = 0;
    D3 mid{0, 0, 0};
    for (size_t i = 0; i < front.v.size(); ++i) {
        if (front.src[i] != cut_front) continue;
        const D3 p = front.v[i], q = front.v[(i + 1) % front.v.size()];
        cut_length = std::sqrt(dot(q - p, q - p));
        mid = (p + q) * 0.5;
    }
    // The stored cut is the line where the two planes meet, not the (possibly tiny) segment:
    // centered on the segment, along cross(n_plane, n_face), which points so that the front
    // piece lies on its left, and as long as the face is wide, so its direction survives rounding.
    D3 t = cross(n, face_normal);
    const double tl = std::sqrt(dot(t, t));
    t = tl > 0 ? t * (face_size / tl) : t;
    const D3 p = mid - t, q = mid + t;
    const BspCut cut{{float(p.x), float(p.y), float(p.z)}, {float(q.x), float(q.y), float(q.z)}};
    const bool degenerate = front.v.size() < 3 || back.v.size() < 3 || !(cut_length > eps) || !(tl > 1e-9);
    if (degenerate) {
        double reach_front = 0, reach_back = 0;
        for (size_t i = 0; i < nv; ++i) {
            reach_front = std::max(reach_front, dist[i]);
            reach_back = std::max(reach_back, -dist[i]);
        }
        return reach_front >= reach_back ? Side::Front : Side::Back;
    }
    cuts.push_back(cut);
    return Side::Split;
}

// Thrown when clipping a prototype into octree cubes and BSP leaves would multiply its pieces
// beyond the budget (large, mutually intersecting triangles): the prototype is left without an
// ordering structure and tiling refuses it with the reason, instead of exhausting memory.
struct BudgetExceeded {};

class PrototypeBuilder {
public:
    PrototypeBuilder(const Prototype& proto, const BspBuildParams& params, std::vector<OctreeNode>& nodes,
                     std::vector<BspNode>& bsp, std::vector<BspFragment>& fragments, std::vector<uint32_t>& facets,
                     std::vector<BspCut>& cuts)
        : m_proto(proto), m_params(params), m_nodes(nodes), m_bsp(bsp), m_fragments(fragments), m_facets(facets),
          m_cuts(cuts) {}

    void build() {
        const Prototype& p = m_proto;
        m_budget = m_cuts.size() + 16 * size_t(p.n_triangles) + 4096;
        m_normal.resize(p.n_triangles);
        m_offset.resize(p.n_triangles);
        m_size.resize(p.n_triangles);
        std::vector<BuildPoly> polys;
        Box3 all;
        // The polygons are faces (faces.h), indexed by their first triangle, whose plane they take.
        for (uint32_t t = 0; t < p.n_triangles; t += uint32_t(face_triangles(p, t))) {
            const FaceLoop loop = face_loop(p, t);
            if (loop.n == 0) continue;  // (never: compute_faces made the face)
            D3 v[kMaxFaceVertices];
            for (int k = 0; k < loop.n; ++k) {
                const Vec3 f = p.vertex(loop.vertex[k]);
                v[k] = {f.x, f.y, f.z};
            }
            D3 n = face_normal(p, loop);
            const double len = std::sqrt(dot(n, n));
            if (!(len > 0)) continue;  // degenerate: covers no sample, orders nothing
            n = n * (1 / len);
            m_normal[t] = n;
            m_offset[t] = dot(n, v[loop.corner[0][0]]);
            for (int a = 0; a < loop.n; ++a)  // the face's width: cuts are drawn this long
                for (int b = a + 1; b < loop.n; ++b) m_size[t] = std::max(m_size[t], std::sqrt(dot(v[b] - v[a], v[b] - v[a])));
            BuildPoly poly{t, {}, {}};
            for (int k = 0; k < loop.n; ++k) {
                poly.v.push_back(v[k]);
                poly.src.push_back(uint32_t(k));
                all.extend(Vec3(float(v[k].x), float(v[k].y), float(v[k].z)));
            }
            polys.push_back(std::move(poly));
        }
        if (polys.empty()) return;
        double size = 0;
        for (int a = 0; a < 3; ++a) size = std::max(size, double(all.hi[a]) - double(all.lo[a]));
        size = size > 0 ? size * (1 + 1e-6) : 1.0;
        OctreeNode root{};
        for (int a = 0; a < 3; ++a) root.lo[a] = float(double(all.lo[a]) - 0.5 * (size - (double(all.hi[a]) - double(all.lo[a]))));
        root.size = float(size);
        m_nodes.push_back(root);
        build_node(0, std::move(polys), 0);
    }

private:
    size_t m_budget = 0;
    size_t m_tree_size = 0;  // polygons at the root of the BSP tree being built
    void build_node(uint32_t index, std::vector<BuildPoly> polys, int depth) {
        if (m_cuts.size() > m_budget) throw BudgetExceeded{};
        const double size = m_nodes[index].size;
        const double eps = 1e-7 * size;
        if (polys.size() <= m_params.leaf_size || depth >= m_params.max_depth ||
            (depth == 0 && polys.size() <= m_params.single_tree)) {
            m_nodes[index].first_child = kNone;
            m_nodes[index].item_count = uint32_t(polys.size());
            m_tree_size = polys.size();
            m_nodes[index].item_begin = build_bsp(polys, eps * 10);
            return;
        }
        // Clip to the three median planes (5.1): x, then y, then z.
        double center[3];
        for (int a = 0; a < 3; ++a) center[a] = double(m_nodes[index].lo[a]) + 0.5 * size;
        std::vector<BuildPoly> lists[8];
        lists[0] = std::move(polys);
        for (int a = 0; a < 3; ++a) {
            const D3 n = {a == 0 ? 1.0 : 0.0, a == 1 ? 1.0 : 0.0, a == 2 ? 1.0 : 0.0};
            for (int o = 0; o < (1 << a); ++o) {
                std::vector<BuildPoly> in = std::move(lists[o]), lo, hi;
                for (BuildPoly& poly : in) {
                    BuildPoly f, b;
                    switch (split(poly, n, center[a], eps, m_normal[poly.prim], m_size[poly.prim], f, b, m_cuts)) {
                        case Side::Front: case Side::Coplanar: hi.push_back(std::move(poly)); break;
                        case Side::Back: lo.push_back(std::move(poly)); break;
                        case Side::Split: hi.push_back(std::move(f)); lo.push_back(std::move(b)); break;
                    }
                }
                lists[o] = std::move(lo);
                lists[o | (1 << a)] = std::move(hi);
            }
        }
        // Children are contiguous (OctreeNode::child).
        OctreeNode& node = m_nodes[index];
        node.item_begin = kNone;
        node.item_count = 0;
        node.first_child = uint32_t(m_nodes.size());
        const float half = float(0.5 * size);
        uint32_t child_index[8];
        for (int o = 0; o < 8; ++o) {
            if (lists[o].empty()) continue;
            m_nodes[index].child_mask |= uint8_t(1u << o);
            OctreeNode c{};
            for (int a = 0; a < 3; ++a) c.lo[a] = float(center[a] - ((o >> a) & 1 ? 0.0 : 0.5 * size));
            c.size = half;
            child_index[o] = uint32_t(m_nodes.size());
            m_nodes.push_back(c);
        }
        for (int o = 0; o < 8; ++o)
            if (!lists[o].empty()) build_node(child_index[o], std::move(lists[o]), depth + 1);
    }

    uint32_t build_bsp(std::vector<BuildPoly>& polys, double eps) {
        if (polys.empty()) return kNone;
        if (m_cuts.size() > m_budget) throw BudgetExceeded{};
        // Splitter: among 128 candidates (every n/128-th polygon of the n here), the one with the
        // least 64 x splits + imbalance. Every split adds a fragment and a cut edge to tile.
        // Tiling 64 on faces with 1000-polygon leaves, tower interior / exterior / office:33:
        // 32 candidates, splits weighted 16: 102 / 993 / 118 ms; weighted 64: 91 / 900 / 115;
        // 128 candidates: 85 / 762 / 114 (the flat 5M-triangle office's build: 51 s). Weighting
        // the cuts by their length instead of their number made more, shorter cuts, and was slower.
        // First, while a node holds at least half of its tree: the plane holding a tenth or
        // more of the polygons' area, if any (a floor). The score below never picks a floor that
        // furniture sinks into (it splits every leg), and then every other splitter cuts the
        // floor instead, across the most visible surface. In both modules it is the floor, at
        // the root: tiling 64, tower interior 90 -> 76 ms (1.80 -> 1.48 cells per pixel),
        // exterior 664 -> 603, office:33 117 -> 105 (2.28 -> 1.91), and 13 views of the two
        // all faster (the largest face first instead helped the tower and not the office,
        // whose floor is 328 small faces).
        std::vector<double> areas(polys.size());
        for (size_t i = 0; i < polys.size(); ++i) areas[i] = area(polys[i]);
        size_t best = polys.size() * 2 >= m_tree_size ? dominant_plane(polys, areas, eps) : polys.size();
        const bool dominant = best < polys.size();
        // Then the score: each split weighs the split polygon's area in units of the mean here
        // (at least 1), so a desk top is not cut by every book on it. With the floor taken
        // first, tiling 64 on tower interior / exterior / office:33: 75 / 623 / 105 ms ->
        // 69 / 523 / 106 (1.48 -> 1.34 cells per pixel on the interior); six views of the tower
        // 1511 -> 1273 ms in all, seven of the office 747 -> 746; the flat office (1000-polygon
        // leaves) 42.8 -> 43.2 on two cores. Weighted by area^1.5: 68 / 491 / 103, the flat
        // office 45.8. Weighted by area without the floor first: 1056 ms on the exterior.
        std::vector<double> weight;
        if (!dominant) weight = split_weights(areas);
        double best_score = -1;
        const size_t step = std::max<size_t>(1, polys.size() / 128);
        for (size_t c = 0; !dominant && c < polys.size(); c += step) {
            const uint32_t t = polys[c].prim;
            long front = 0, back = 0;
            double splits = 0;
            for (size_t i = 0; i < polys.size(); ++i) {
                bool f = false, b = false;
                for (const D3& v : polys[i].v) {
                    double dd = dot(m_normal[t], v) - m_offset[t];
                    f |= dd > eps;
                    b |= dd < -eps;
                }
                if (f && b) splits += weight[i];
                front += f && !b;
                back += b && !f;
            }
            const double score = 64 * splits + double(std::labs(front - back));
            if (best_score < 0 || score < best_score) { best_score = score; best = c; }
        }
        const uint32_t plane = polys[best].prim;
        std::vector<BuildPoly> coplanar, front, back;
        for (BuildPoly& q : polys) {
            // The splitter's own face lies in its plane, even where a later triangle of the face is
            // off it by more than eps (faces are planar to 1e-6 of their own size, eps is 1e-6 of
            // the cube's): classified by its vertices it could land in a child, with nothing
            // placed here, and the recursion would never end.
            if (q.prim == plane) { coplanar.push_back(std::move(q)); continue; }
            BuildPoly f, b;
            switch (split(q, m_normal[plane], m_offset[plane], eps, m_normal[q.prim], m_size[q.prim], f, b, m_cuts)) {
                case Side::Coplanar: coplanar.push_back(std::move(q)); break;
                case Side::Front: front.push_back(std::move(q)); break;
                case Side::Back: back.push_back(std::move(q)); break;
                case Side::Split: front.push_back(std::move(f)); back.push_back(std::move(b)); break;
            }
        }
        polys.clear();
        const uint32_t index = uint32_t(m_bsp.size());
        m_bsp.push_back({plane, kNone, kNone, 0, 0, 0, {0, 0, 0}, {0, 0, 0}});
        double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
        for (const BuildPoly& q : coplanar)
            for (const D3& v : q.v) {
                const double c[3] = {v.x, v.y, v.z};
                for (int a = 0; a < 3; ++a) { lo[a] = std::min(lo[a], c[a]); hi[a] = std::max(hi[a], c[a]); }
            }
        // Overlapping polygons in one plane: the smaller primitive id first, as the z-buffer's
        // tie rule prefers it.
        std::sort(coplanar.begin(), coplanar.end(), [](const BuildPoly& a, const BuildPoly& b) { return a.prim < b.prim; });
        m_bsp[index].frag_begin = uint32_t(m_fragments.size());
        m_bsp[index].frag_count = uint32_t(coplanar.size());
        for (const BuildPoly& q : coplanar) emit_fragment(q);
        const uint32_t f = build_bsp(front, eps);
        m_bsp[index].front = f;
        const uint32_t b = build_bsp(back, eps);
        m_bsp[index].back = b;
        BspNode& node = m_bsp[index];
        node.subtree_fragments = uint32_t(coplanar.size());
        for (const uint32_t child : {f, b}) {
            if (child == kNone) continue;
            const BspNode& c = m_bsp[child];
            node.subtree_fragments += c.subtree_fragments;
            for (int a = 0; a < 3; ++a) { lo[a] = std::min(lo[a], double(c.lo[a])); hi[a] = std::max(hi[a], double(c.hi[a])); }
        }
        // Rounded outward, so the float box holds every fragment.
        for (int a = 0; a < 3; ++a) {
            node.lo[a] = std::nextafter(float(lo[a]), -INFINITY);
            node.hi[a] = std::nextafter(float(hi[a]), INFINITY);
        }
        return index;
    }

    static double area(const BuildPoly& q) {
        D3 a{0, 0, 0};
        for (size_t k = 1; k + 1 < q.v.size(); ++k) a = a + cross(q.v[k] - q.v[0], q.v[k + 1] - q.v[0]);
        return 0.5 * std::sqrt(dot(a, a));
    }

    // What splitting each polygon costs the score: its area over the mean area, at least 1.
    static std::vector<double> split_weights(const std::vector<double>& areas) {
        const double mean = std::accumulate(areas.begin(), areas.end(), 0.0) / double(areas.size());
        std::vector<double> w(areas.size());
        for (size_t i = 0; i < areas.size(); ++i) w[i] = mean > 0 ? std::max(1.0, areas[i] / mean) : 1.0;
        return w;
    }

    // The plane holding the most polygon area (both facings), as the index of its first
    // polygon here, if that is at least kDominantShare of all; else polys.size(). Planes are
    // told apart by their normal rounded to 1e-5 and their offset to 100 eps, a grid, not a
    // tolerance: nearly equal planes may round apart, which only makes one look smaller. Ties:
    // the first polygon (in the tower, carpet and ceiling hold 256 m2 each; the carpet comes
    // first, and the ceiling first would be as good: the floor would be the next node's).
    static constexpr double kDominantShare = 0.1;
    size_t dominant_plane(const std::vector<BuildPoly>& polys, const std::vector<double>& areas, double eps) const {
        struct Entry {
            int64_t key[4];
            double area;
            size_t index;
        };
        std::vector<Entry> entries;
        entries.reserve(polys.size());
        double total = 0;
        for (size_t c = 0; c < polys.size(); ++c) {
            const double a = areas[c];
            total += a;
            const D3 n = m_normal[polys[c].prim];
            Entry e{{std::llround(n.x * 1e5), std::llround(n.y * 1e5), std::llround(n.z * 1e5),
                     std::llround(m_offset[polys[c].prim] / (100 * eps))}, a, c};
            // Both facings alike: the rounded key negated (llround is odd) so that its first
            // non-zero normal component is positive.
            const int64_t lead = e.key[0] != 0 ? e.key[0] : (e.key[1] != 0 ? e.key[1] : e.key[2]);
            if (lead < 0)
                for (int64_t& k : e.key) k = -k;
            entries.push_back(e);
        }
        std::sort(entries.begin(), entries.end(), [](const Entry& a, const Entry& b) {
            return std::lexicographical_compare(a.key, a.key + 4, b.key, b.key + 4) ||
                   (std::equal(a.key, a.key + 4, b.key) && a.index < b.index);
        });
        double best_area = 0;
        size_t best = polys.size();
        for (size_t i = 0; i < entries.size();) {
            size_t j = i;
            double plane_area = 0;
            const size_t first = entries[i].index;
            for (; j < entries.size() && std::equal(entries[i].key, entries[i].key + 4, entries[j].key); ++j)
                plane_area += entries[j].area;
            if (plane_area > best_area || (plane_area == best_area && first < best)) { best_area = plane_area; best = first; }
            i = j;
        }
        return best_area > 0 && best_area >= kDominantShare * total ? best : polys.size();
    }

    void emit_fragment(const BuildPoly& q) {
        std::vector<uint32_t> facets = q.src;
        std::sort(facets.begin(), facets.end());
        facets.erase(std::unique(facets.begin(), facets.end()), facets.end());
        // No cut left among its edges: the whole (convex) face.
        const bool whole = std::none_of(facets.begin(), facets.end(), facet_is_cut);
        if (whole) {
            m_fragments.push_back({q.prim, kNone});
            return;
        }
        m_fragments.push_back({q.prim, uint32_t(m_facets.size())});
        m_facets.push_back(uint32_t(facets.size()));
        m_facets.insert(m_facets.end(), facets.begin(), facets.end());
    }

    const Prototype& m_proto;
    const BspBuildParams& m_params;
    std::vector<OctreeNode>& m_nodes;
    std::vector<BspNode>& m_bsp;
    std::vector<BspFragment>& m_fragments;
    std::vector<uint32_t>& m_facets;
    std::vector<BspCut>& m_cuts;
    std::vector<D3> m_normal;
    std::vector<double> m_offset;
    std::vector<double> m_size;  // width of each face (by its first triangle)
};

// The instance order tree: clean axis-aligned separations of instance bounds.
class KdBuilder {
public:
    KdBuilder(const std::vector<Box3>& bounds, std::vector<InstanceKdNode>& nodes, std::vector<uint32_t>& items)
        : m_bounds(bounds), m_nodes(nodes), m_items(items) {}

    uint32_t build(std::vector<uint32_t> set) {
        const uint32_t index = uint32_t(m_nodes.size());
        m_nodes.push_back({});
        Box3 b;
        for (uint32_t i : set) b.extend(m_bounds[i]);
        InstanceKdNode node{};
        for (int a = 0; a < 3; ++a) { node.lo[a] = b.lo[a]; node.hi[a] = b.hi[a]; }
        node.axis = kKdLeaf;
        node.below = node.above = kNone;
        int best_axis = -1;
        size_t best_at = 0;
        float best_split = 0;
        size_t best_balance = set.size();
        std::vector<uint32_t> sorted = set;
        if (set.size() > 1) {
            for (int a = 0; a < 3; ++a) {
                std::sort(sorted.begin(), sorted.end(), [&](uint32_t x, uint32_t y) {
                    return m_bounds[x].lo[a] < m_bounds[y].lo[a] || (m_bounds[x].lo[a] == m_bounds[y].lo[a] && x < y);
                });
                float reach = -INFINITY;
                for (size_t i = 0; i + 1 < sorted.size(); ++i) {
                    reach = std::max(reach, m_bounds[sorted[i]].hi[a]);
                    const float next = m_bounds[sorted[i + 1]].lo[a];
                    if (reach > next) continue;  // an instance would straddle any plane here
                    const size_t below = i + 1, above = sorted.size() - below;
                    const size_t balance = below > above ? below - above : above - below;
                    if (balance < best_balance) { best_balance = balance; best_axis = a; best_at = below; best_split = next; }
                }
            }
        }
        if (best_axis < 0) {
            node.item_begin = uint32_t(m_items.size());
            node.item_count = uint32_t(set.size());
            std::sort(set.begin(), set.end());
            m_items.insert(m_items.end(), set.begin(), set.end());
            if (set.size() > 1) ++conflict_groups;
            m_nodes[index] = node;
            return index;
        }
        const int a = best_axis;
        std::sort(sorted.begin(), sorted.end(), [&](uint32_t x, uint32_t y) {
            return m_bounds[x].lo[a] < m_bounds[y].lo[a] || (m_bounds[x].lo[a] == m_bounds[y].lo[a] && x < y);
        });
        std::vector<uint32_t> lo(sorted.begin(), sorted.begin() + long(best_at)), hi(sorted.begin() + long(best_at), sorted.end());
        set.clear();
        sorted.clear();
        node.axis = uint32_t(a);
        node.split = best_split;
        node.item_begin = node.item_count = 0;
        m_nodes[index] = node;
        const uint32_t below = build(std::move(lo));
        m_nodes[index].below = below;
        const uint32_t above = build(std::move(hi));
        m_nodes[index].above = above;
        return index;
    }
    uint64_t conflict_groups = 0;

private:
    const std::vector<Box3>& m_bounds;
    std::vector<InstanceKdNode>& m_nodes;
    std::vector<uint32_t>& m_items;
};

// --- serialization ---------------------------------------------------------------------------

struct SectionHeader {
    char magic[4];
    uint32_t version;
    uint32_t n_prototypes;
    uint32_t pad;
};
size_t align16(size_t n) { return (n + 15) & ~size_t(15); }

template <class T>
void put(std::vector<uint8_t>& out, const T* data, uint32_t count) {
    size_t at = align16(out.size());
    out.resize(at + 16);
    const uint64_t n = count;
    std::memcpy(out.data() + at, &n, 8);
    at = out.size();
    out.resize(at + sizeof(T) * size_t(count));
    if (count) std::memcpy(out.data() + at, data, sizeof(T) * size_t(count));
    out.resize(align16(out.size()));
}

template <class T>
ArrayView<T> take(const uint8_t* bytes, size_t size, size_t& at) {
    at = align16(at);
    HIVIZ_CHECK(at + 16 <= size, "tiling data is truncated");
    uint64_t n;
    std::memcpy(&n, bytes + at, 8);
    at += 16;
    HIVIZ_CHECK(n < 0xFFFFFFF0u && n * sizeof(T) <= size - at, "tiling data is truncated");
    HIVIZ_CHECK(reinterpret_cast<uintptr_t>(bytes + at) % alignof(T) == 0, "tiling data is misaligned");
    ArrayView<T> v{reinterpret_cast<const T*>(bytes + at), uint32_t(n)};
    at = align16(at + size_t(n) * sizeof(T));
    return v;
}

template <class T>
ArrayView<T> view_of(const std::vector<T>& v) { return {v.data(), uint32_t(v.size())}; }

}  // namespace

void TilingStructures::build(const Scene& scene, const BspBuildParams& params) {
    m_owned.assign(scene.prototypes.size(), Owned{});
    for (size_t i = 0; i < scene.prototypes.size(); ++i) {
        Owned& o = m_owned[i];
        try {
            PrototypeBuilder(scene.prototypes[i], params, o.nodes, o.bsp, o.fragments, o.facets, o.cuts).build();
        } catch (const BudgetExceeded&) {
            o = Owned{};  // no ordering for this prototype: available() says so
        }
    }
    m_owned_kd.clear();
    m_owned_kd_items.clear();
    std::vector<uint32_t> set;
    for (uint32_t i = 0; i < scene.n_instances; ++i)
        if (!scene.instance_bounds[i].empty()) set.push_back(i);
    m_info = {};
    if (!set.empty()) {
        KdBuilder kd(scene.instance_bounds, m_owned_kd, m_owned_kd_items);
        kd.build(std::move(set));
        m_info.conflict_groups = kd.conflict_groups;
    }
    m_protos.clear();
    for (const Owned& o : m_owned)
        m_protos.push_back({view_of(o.nodes), view_of(o.bsp), view_of(o.fragments), view_of(o.facets), view_of(o.cuts)});
    m_kd = view_of(m_owned_kd);
    m_kd_items = view_of(m_owned_kd_items);
    summarize();
    m_built = true;
}

namespace {

// Whether every face of `p` is degenerate (no area: the builder's own test), so that it makes no
// fragment and needs none: nothing of it covers a sample.
bool all_faces_degenerate(const Prototype& p) {
    for (uint32_t t = 0; t < p.n_triangles; t += uint32_t(face_triangles(p, t))) {
        const FaceLoop loop = face_loop(p, t);
        if (loop.n == 0) continue;
        const D3 n = face_normal(p, loop);
        if (std::sqrt(dot(n, n)) > 0) return false;
    }
    return true;
}

}  // namespace

bool TilingStructures::available(const Scene& scene, size_t prototype) const {
    // No fragments: over the piece budget (build() dropped them), unless there were none to make.
    return m_protos[prototype].fragments.size > 0 || all_faces_degenerate(scene.prototypes[prototype]);
}

void TilingStructures::summarize() {
    const uint64_t groups = m_info.conflict_groups;
    m_info = {};
    m_info.conflict_groups = groups;
    for (const BspOctree& t : m_protos) {
        m_info.fragments += t.fragments.size;
        m_info.cuts += t.cuts.size;
        m_info.bsp_nodes += t.bsp.size;
        m_info.octree_nodes += t.nodes.size;
        m_info.bytes += uint64_t(t.nodes.size) * sizeof(OctreeNode) + uint64_t(t.bsp.size) * sizeof(BspNode) +
                        uint64_t(t.fragments.size) * sizeof(BspFragment) + uint64_t(t.facets.size) * 4 +
                        uint64_t(t.cuts.size) * sizeof(BspCut);
    }
    m_info.bytes += uint64_t(m_kd.size) * sizeof(InstanceKdNode) + uint64_t(m_kd_items.size) * 4;
}

void TilingStructures::serialize(std::vector<uint8_t>& out) const {
    out.resize(align16(out.size()));
    SectionHeader h{{'H', 'V', 'T', 'L'}, kTilingStructuresVersion, uint32_t(m_protos.size()), 0};
    const size_t at = out.size();
    out.resize(at + sizeof h);
    std::memcpy(out.data() + at, &h, sizeof h);
    for (const BspOctree& t : m_protos) {
        put(out, t.nodes.data, t.nodes.size);
        put(out, t.bsp.data, t.bsp.size);
        put(out, t.fragments.data, t.fragments.size);
        put(out, t.facets.data, t.facets.size);
        put(out, t.cuts.data, t.cuts.size);
    }
    put(out, m_kd.data, m_kd.size);
    put(out, m_kd_items.data, m_kd_items.size);
    const uint64_t groups = m_info.conflict_groups;
    put(out, &groups, 1);
}

size_t TilingStructures::load(const Scene& scene, const uint8_t* bytes, size_t size) {
    size_t at = 0;
    HIVIZ_CHECK(size >= sizeof(SectionHeader), "tiling data is truncated");
    SectionHeader h;
    std::memcpy(&h, bytes, sizeof h);
    HIVIZ_CHECK(std::memcmp(h.magic, "HVTL", 4) == 0, "tiling data has a bad magic number");
    // Another core version's structures are dropped, not refused: tiling builds its own on
    // first use, as for a pack written before any tiling render.
    if (h.version != kTilingStructuresVersion) return 0;
    HIVIZ_CHECK_EQ(h.n_prototypes, uint32_t(scene.prototypes.size()), "tiling data is for a different scene");
    at = sizeof h;
    m_built = false;
    m_owned.clear();
    m_protos.clear();
    for (size_t p = 0; p < scene.prototypes.size(); ++p) {
        BspOctree t;
        t.nodes = take<OctreeNode>(bytes, size, at);
        t.bsp = take<BspNode>(bytes, size, at);
        t.fragments = take<BspFragment>(bytes, size, at);
        t.facets = take<uint32_t>(bytes, size, at);
        t.cuts = take<BspCut>(bytes, size, at);
        // Checked once, so traversal can trust every index.
        const uint32_t n_tri = scene.prototypes[p].n_triangles;
        for (uint32_t i = 0; i < t.nodes.size; ++i) {
            const OctreeNode& n = t.nodes[i];
            const int children = __builtin_popcount(n.child_mask);
            if (children)
                HIVIZ_CHECK(n.first_child > i && uint64_t(n.first_child) + children <= t.nodes.size, "tiling data: bad octree child");
            HIVIZ_CHECK(n.item_begin == kNone || n.item_begin < t.bsp.size, "tiling data: bad BSP root");
        }
        for (uint32_t i = 0; i < t.bsp.size; ++i) {
            const BspNode& b = t.bsp[i];
            HIVIZ_CHECK(b.plane_prim < n_tri, "tiling data: bad BSP plane");
            HIVIZ_CHECK(b.front == kNone || (b.front > i && b.front < t.bsp.size), "tiling data: bad BSP child");
            HIVIZ_CHECK(b.back == kNone || (b.back > i && b.back < t.bsp.size), "tiling data: bad BSP child");
            HIVIZ_CHECK(uint64_t(b.frag_begin) + b.frag_count <= t.fragments.size, "tiling data: bad BSP fragments");
            for (int a = 0; a < 3; ++a)
                HIVIZ_CHECK(std::isfinite(b.lo[a]) && std::isfinite(b.hi[a]) && b.lo[a] <= b.hi[a], "tiling data: bad BSP bounds");
        }
        for (uint32_t i = 0; i < t.fragments.size; ++i) {
            const BspFragment& f = t.fragments[i];
            HIVIZ_CHECK(f.prim < n_tri && face_first(scene.prototypes[p], f.prim) == f.prim, "tiling data: bad fragment primitive");
            if (f.facet_begin == kNone) continue;
            HIVIZ_CHECK(f.facet_begin < t.facets.size && uint64_t(f.facet_begin) + 1 + t.facets[f.facet_begin] <= t.facets.size,
                        "tiling data: bad fragment facets");
            for (uint32_t k = 1; k <= t.facets[f.facet_begin]; ++k) {
                const uint32_t x = t.facets[f.facet_begin + k];
                HIVIZ_CHECK(!facet_is_cut(x) || facet_cut(x) < t.cuts.size, "tiling data: bad cut");
            }
        }
        m_protos.push_back(t);
    }
    m_kd = take<InstanceKdNode>(bytes, size, at);
    m_kd_items = take<uint32_t>(bytes, size, at);
    for (uint32_t i = 0; i < m_kd.size; ++i) {
        const InstanceKdNode& n = m_kd[i];
        if (n.axis == kKdLeaf) {
            HIVIZ_CHECK(uint64_t(n.item_begin) + n.item_count <= m_kd_items.size, "tiling data: bad kd items");
        } else {
            HIVIZ_CHECK(n.axis < 3 && n.below > i && n.below < m_kd.size && n.above > i && n.above < m_kd.size,
                        "tiling data: bad kd node");
        }
    }
    for (uint32_t i = 0; i < m_kd_items.size; ++i)
        HIVIZ_CHECK_LT(m_kd_items[i], scene.n_instances, "tiling data: kd item out of range");
    ArrayView<uint64_t> groups = take<uint64_t>(bytes, size, at);
    HIVIZ_CHECK_EQ(groups.size, 1u, "tiling data: bad trailer");
    m_info = {};
    m_info.conflict_groups = groups[0];
    summarize();
    m_built = true;
    return at;
}

}  // namespace hiviz
