// Octrees over primitives (one per prototype) and over instance bounds (the "octree of
// octrees" of the seed's section 4), built once and stored flat so they can be serialized to
// bytes and mapped back without rebuilding.
//
// Seed, "Hierarchical Z-Buffer Visibility", 2.1.3 and 4: a node's items are the primitives
// that straddle its dividing planes; a primitive small relative to the cube (area under one
// tenth of a cube face) that straddles them goes instead into each child it intersects; a leaf
// holds at most `leaf_size` items (or stops at `max_depth`); a node whose subtree holds fewer
// than `merge_below` items is eliminated and its items given to the parent.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "util/math.h"

namespace hiviz {

constexpr uint32_t kNone = 0xFFFFFFFFu;

struct OctreeNode {
    float lo[3];
    float size;            // the node is the cube [lo, lo + size]
    uint32_t first_child;  // index of the first existing child (children are contiguous), kNone for a leaf
    uint32_t item_begin;   // the node's items are items[item_begin, item_begin + item_count)
    uint32_t item_count;
    uint8_t child_mask;    // bit o set when octant o (x | y << 1 | z << 2) has a child
    uint8_t pad[3];
    // Tight bounds of what the subtree draws, clipped to the cube (for culling; a straddler's
    // parts outside the cube are culled with the other cubes that hold it), and the bounds of
    // all it draws, unclipped (to know the whole subtree is inside the frustum). Departure from
    // the seed, which tests the cube itself: cubes of architectural models are mostly empty
    // space, and the tight box culls the same subtree earlier. The cube decides octant order.
    float tight_lo[3];
    float tight_hi[3];
    float reach_lo[3];
    float reach_hi[3];

    // Index of the child in octant o, or kNone.
    uint32_t child(int o) const {
        if (!(child_mask & (1u << o))) return kNone;
        return first_child + uint32_t(__builtin_popcount(child_mask & ((1u << o) - 1)));
    }
    Vec3 center() const { return {lo[0] + 0.5f * size, lo[1] + 0.5f * size, lo[2] + 0.5f * size}; }
    Box3 box() const { Box3 b; b.lo = {lo[0], lo[1], lo[2]}; b.hi = {lo[0] + size, lo[1] + size, lo[2] + size}; return b; }
    Box3 tight() const { Box3 b; b.lo = {tight_lo[0], tight_lo[1], tight_lo[2]}; b.hi = {tight_hi[0], tight_hi[1], tight_hi[2]}; return b; }
    Box3 reach() const { Box3 b; b.lo = {reach_lo[0], reach_lo[1], reach_lo[2]}; b.hi = {reach_hi[0], reach_hi[1], reach_hi[2]}; return b; }
};
static_assert(sizeof(OctreeNode) == 80);

struct OctreeParams {
    uint32_t leaf_size = 32;
    uint32_t merge_below = 20;
    double small_area_fraction = 0.1;
    int max_depth = 20;
};

// What the builder needs to know of the items it sorts into cubes.
struct OctreeItems {
    uint32_t count = 0;
    std::function<Box3(uint32_t)> bounds;
    std::function<double(uint32_t)> area;  // compared with a cube face's area
    std::function<bool(uint32_t, const Box3&)> intersects;  // exact (or conservative) overlap with a box
};

// Nodes and item lists, either owned or viewing memory that someone else keeps alive.
class Octree {
public:
    Octree() = default;
    static Octree build(const OctreeItems& items, const OctreeParams& params);
    // Views `bytes` (as written by serialize) without copying; throws on a malformed blob.
    static Octree view(const uint8_t* bytes, size_t size, uint32_t item_limit);
    void serialize(std::vector<uint8_t>& out) const;
    size_t serialized_size() const;

    const OctreeNode* nodes() const { return m_nodes; }
    const uint32_t* items() const { return m_items; }
    uint32_t node_count() const { return m_node_count; }
    uint32_t item_count() const { return m_item_count; }
    bool empty() const { return m_node_count == 0; }

private:
    std::vector<OctreeNode> m_owned_nodes;
    std::vector<uint32_t> m_owned_items;
    const OctreeNode* m_nodes = nullptr;
    const uint32_t* m_items = nullptr;
    uint32_t m_node_count = 0, m_item_count = 0;
    void adopt();
};

// Front-to-back octant order (seed 2.1.2, Figure 2): the octant nearest the eye first, then the
// three sharing a face with it, then the three sharing a face with the backmost, then the backmost.
// `near_octant` is the octant on the eye's side of all three dividing planes.
inline void front_to_back_octants(int near_octant, int order[8]) {
    static constexpr int kClusterOrder[8] = {0, 1, 2, 4, 3, 5, 6, 7};
    for (int i = 0; i < 8; ++i) order[i] = near_octant ^ kClusterOrder[i];
}

// Exact triangle / axis-aligned box overlap (separating axes; Akenine-Moeller 2001).
bool triangle_box_overlap(const Vec3& a, const Vec3& b, const Vec3& c, const Box3& box);

}  // namespace hiviz
