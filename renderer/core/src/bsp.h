// Strict front-to-back order for hierarchical tiling: an octree of BSP trees per prototype
// (seed, "Hierarchical Polygon Tiling with Coverage Masks", 5.1) and an order tree of instances.
//
// Octree of BSP trees (5.1): polygons are inserted into a root cube; a cube holding more than
// `leaf_size` (1000) polygons is split into octants and its polygons clipped to the three median
// planes, so polygons live in leaves only; each leaf's polygons are organized into a BSP tree.
// Cubes front to back, then each leaf's BSP tree front to back, is a strict visibility order.
//
// The polygons are faces (faces.h): a quad is one polygon, as in the seed's models, not two
// triangles. Fragments keep the exact coverage of their face. A fragment is not stored as its own
// clipped polygon (whose snapped vertices would crack or overlap its neighbours) but as its
// face plus the cuts that bound it: a cut is the line where a splitting plane meets the
// face's plane, stored once as a segment P -> Q (centered where the plane met the polygon,
// as long as the face is wide, so its direction is exact even when the plane grazes a corner) and
// shared by the two pieces, which lie on its left (side 1) and right (side 0) with respect to
// the face's winding. In screen space both pieces use the
// same projected, snapped segment with opposite orientations and the watertight fill rule, so
// every sample of the face goes to exactly one fragment. Only cuts that are still edges of
// a fragment's polygon are kept (a convex polygon is the intersection of its edges' half-planes);
// the renderer always adds the face's own edges, so a piece never reaches outside its
// face even where the snapped cuts of a sliver are not quite the 3D ones.
//
// Instances (departure, see render_tiling): the core's instance octree keeps instances that
// straddle a dividing plane in inner nodes, which is not a strict order. For tiling, instances
// are ordered by a kd-tree whose planes separate instance bounds cleanly (every instance wholly
// on one side); where no clean plane exists the instances of that node overlap and form a
// conflict group, which the renderer resolves exactly with a lazy z-buffer (6.1).
#pragma once

#include <cstdint>
#include <vector>

#include "faces.h"
#include "octree.h"
#include "util/math.h"

namespace hiviz {

struct BspNode {
    uint32_t plane_prim;            // the splitting plane is this triangle's plane (a face's first)
    uint32_t front, back;           // children (kNone when empty)
    uint32_t frag_begin, frag_count;  // fragments in the plane, by primitive id
    // The subtree's fragments: how many, and their bounds (prototype space). Tiling culls a
    // hidden subtree by its box as it culls octree cubes (5.2), with no clipping to pay.
    uint32_t subtree_fragments;
    float lo[3], hi[3];
};

struct BspFragment {
    uint32_t prim;         // the first triangle of the fragment's face (faces.h)
    uint32_t facet_begin;  // kNone: the whole face; else facets[facet_begin] = count, then facets
};

// A facet is an edge of the fragment's face (k: loop vertex k -> k + 1, faces.h) or a cut and a side.
constexpr uint32_t kFacetCutBase = kMaxFaceVertices;
inline bool facet_is_cut(uint32_t f) { return f >= kFacetCutBase; }
inline uint32_t facet_cut(uint32_t f) { return (f - kFacetCutBase) >> 1; }
inline int facet_side(uint32_t f) { return int((f - kFacetCutBase) & 1); }

struct BspCut {
    float p[3], q[3];
};

template <class T>
struct ArrayView {
    const T* data = nullptr;
    uint32_t size = 0;
    const T& operator[](size_t i) const { return data[i]; }
};

// The octree of BSP trees of one prototype. Octree nodes reuse OctreeNode: for a leaf,
// item_begin is the root of its BSP tree (kNone if empty) and item_count its fragment count.
struct BspOctree {
    ArrayView<OctreeNode> nodes;
    ArrayView<BspNode> bsp;
    ArrayView<BspFragment> fragments;
    ArrayView<uint32_t> facets;
    ArrayView<BspCut> cuts;
    bool empty() const { return nodes.size == 0; }
};

struct InstanceKdNode {
    float lo[3], hi[3];  // bounds of the node's instances
    uint32_t axis;       // 0..2: split; kKdLeaf: a leaf
    float split;         // instances below have hi <= split on `axis`, above have lo >= split
    uint32_t below, above;             // children
    uint32_t item_begin, item_count;   // a leaf's instances (more than one: a conflict group)
};
constexpr uint32_t kKdLeaf = 3;

// The tiling section's format and build recipe: 2, BSP nodes carry their subtree's bounds and
// leaves hold 1000 polygons; 3, the polygons are faces (faces.h), not triangles; 4, a prototype
// of up to 32768 faces is one BSP tree, splitters the best of 128; 5, a dominant plane (a floor)
// splits first; 6, splits are weighted by area. Bumped when either changes, so cached packs are
// rebuilt.
constexpr uint32_t kTilingStructuresVersion = 6;

struct BspBuildParams {
    // Seed 5.1: "a specified threshold (e.g. 30)". Every split clips polygons to the median
    // planes, and the pieces' extra edges and set-up cost more than finer cubes save once BSP
    // subtrees are culled by their own bounds (BspNode). Triangles, tiling 64, tower interior /
    // office:33 / tower exterior / flat 5M-triangle office on two cores, in ms: at 30 (no subtree
    // culling) 211 / 259 / 3881 / 92.6; at 100, 158 / 185 / - / -; 400: 140 / 166 / 1612 / 63.8;
    // 1000: 139 / 160 / 1591 / 60.1; 3000: 144 / 167; one BSP tree per module: 158 / 165.
    uint32_t leaf_size = 1000;
    // ... but a prototype of at most this many faces is one BSP tree: its instances are culled
    // whole by the instance order tree and its subtrees by their bounds, and median planes only
    // add cuts. Faces, in ms: 1000-polygon leaves 85 / 114 / 762 / 44.7; one tree up to 32768
    // faces 81 / 109 / 652 / 44.7 (the flat office is an octree either way; as one octree of
    // 32768-polygon leaves it took 47.7 ms and its build 74 s instead of 51 s).
    uint32_t single_tree = 32768;
    int max_depth = 10;
};

struct BspBuildInfo {
    uint64_t fragments = 0, cuts = 0, bsp_nodes = 0, octree_nodes = 0, conflict_groups = 0;
    uint64_t bytes = 0;
};

struct Scene;

// Owned storage for everything above, or views of a serialized blob.
class TilingStructures {
public:
    void build(const Scene& scene, const BspBuildParams& params);
    void serialize(std::vector<uint8_t>& out) const;
    // Views `bytes` without copying; throws std::invalid_argument on a malformed blob.
    size_t load(const Scene& scene, const uint8_t* bytes, size_t size);

    const BspOctree& prototype(size_t i) const { return m_protos[i]; }
    ArrayView<InstanceKdNode> kd_nodes() const { return m_kd; }
    ArrayView<uint32_t> kd_items() const { return m_kd_items; }
    const BspBuildInfo& info() const { return m_info; }
    bool built() const { return m_built; }  // by build() or load(); else empty
    // A prototype with triangles but no fragments could not be ordered within the piece budget.
    bool available(const Scene& scene, size_t prototype) const;

private:
    struct Owned {
        std::vector<OctreeNode> nodes;
        std::vector<BspNode> bsp;
        std::vector<BspFragment> fragments;
        std::vector<uint32_t> facets;
        std::vector<BspCut> cuts;
    };
    std::vector<Owned> m_owned;
    std::vector<InstanceKdNode> m_owned_kd;
    std::vector<uint32_t> m_owned_kd_items;
    std::vector<BspOctree> m_protos;
    ArrayView<InstanceKdNode> m_kd;
    ArrayView<uint32_t> m_kd_items;
    BspBuildInfo m_info;
    bool m_built = false;
    void summarize();
};

}  // namespace hiviz
