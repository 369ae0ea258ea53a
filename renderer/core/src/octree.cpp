// Octree construction (seed 2.1.3 and 4) and its flat serialization.
#include "octree.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>

#include "util/check.h"

namespace hiviz {

namespace {

struct TempNode {
    double lo[3];
    double size;
    std::vector<uint32_t> items;
    std::unique_ptr<TempNode> child[8];
    uint32_t subtree_items = 0;
    Box3 tight, reach;
};

Box3 cube_box(const double lo[3], double size) {
    Box3 b;
    b.lo = {float(lo[0]), float(lo[1]), float(lo[2])};
    b.hi = {float(lo[0] + size), float(lo[1] + size), float(lo[2] + size)};
    return b;
}

class Builder {
public:
    Builder(const OctreeItems& items, const OctreeParams& params) : m_items(items), m_params(params) {}

    void build(TempNode& node, std::vector<uint32_t>&& list, int depth) {
        if (list.size() <= m_params.leaf_size || depth >= m_params.max_depth) {
            node.items = std::move(list);
            node.subtree_items = uint32_t(node.items.size());
            tighten(node);
            return;
        }
        const double half = 0.5 * node.size;
        const double center[3] = {node.lo[0] + half, node.lo[1] + half, node.lo[2] + half};
        const double face_area = node.size * node.size;
        std::vector<uint32_t> child_lists[8];
        for (uint32_t item : list) {
            Box3 b = m_items.bounds(item);
            bool straddles = false;
            int octant = 0;
            for (int a = 0; a < 3; ++a) {
                if (b.lo[a] < center[a] && b.hi[a] > center[a]) straddles = true;
                if (b.lo[a] >= center[a]) octant |= 1 << a;
            }
            if (!straddles) {
                child_lists[octant].push_back(item);
            } else if (m_items.area(item) < m_params.small_area_fraction * face_area) {
                // Small but straddling: into every child it intersects (seed 2.1.3).
                int placed = 0;
                for (int o = 0; o < 8; ++o) {
                    double clo[3] = {node.lo[0] + ((o & 1) ? half : 0), node.lo[1] + ((o & 2) ? half : 0),
                                     node.lo[2] + ((o & 4) ? half : 0)};
                    if (m_items.intersects(item, cube_box(clo, half))) {
                        child_lists[o].push_back(item);
                        ++placed;
                    }
                }
                if (!placed) node.items.push_back(item);  // float noise in the overlap test: keep it here
            } else {
                node.items.push_back(item);
            }
        }
        list.clear();
        list.shrink_to_fit();
        node.subtree_items = uint32_t(node.items.size());
        for (int o = 0; o < 8; ++o) {
            if (child_lists[o].empty()) continue;
            auto child = std::make_unique<TempNode>();
            child->size = half;
            child->lo[0] = node.lo[0] + ((o & 1) ? half : 0);
            child->lo[1] = node.lo[1] + ((o & 2) ? half : 0);
            child->lo[2] = node.lo[2] + ((o & 4) ? half : 0);
            build(*child, std::move(child_lists[o]), depth + 1);
            if (child->subtree_items < m_params.merge_below) {
                // Too few to be worth a node: the parent takes them (seed section 4).
                collect(*child, node.items);
            } else {
                node.subtree_items += child->subtree_items;
                node.child[o] = std::move(child);
            }
        }
        // A primitive pushed into several merged children appears once.
        std::sort(node.items.begin(), node.items.end());
        node.items.erase(std::unique(node.items.begin(), node.items.end()), node.items.end());
        uint32_t total = uint32_t(node.items.size());
        for (auto& c : node.child) if (c) total += c->subtree_items;
        node.subtree_items = total;
        tighten(node);
    }

    // The subtree's bounds: items clipped to the cube (tight) and whole (reach), with the children's.
    void tighten(TempNode& node) const {
        const Box3 cube = cube_box(node.lo, node.size);
        node.tight = node.reach = Box3{};
        for (uint32_t item : node.items) {
            Box3 b = m_items.bounds(item);
            node.reach.extend(b);
            b.lo = vmax(b.lo, cube.lo);
            b.hi = vmin(b.hi, cube.hi);
            node.tight.extend(b);
        }
        for (auto& c : node.child) {
            if (!c) continue;
            node.tight.extend(c->tight);
            node.reach.extend(c->reach);
        }
        if (node.tight.empty()) node.tight = cube;
        if (node.reach.empty()) node.reach = cube;
    }

private:
    static void collect(TempNode& n, std::vector<uint32_t>& out) {
        out.insert(out.end(), n.items.begin(), n.items.end());
        for (auto& c : n.child) if (c) collect(*c, out);
    }
    const OctreeItems& m_items;
    const OctreeParams& m_params;
};

struct BlobHeader {
    char magic[4];
    uint32_t version;
    uint32_t node_count;
    uint32_t item_count;
};
constexpr uint32_t kBlobVersion = 3;  // 2: tight node bounds, 3: and reach bounds

}  // namespace

Octree Octree::build(const OctreeItems& items, const OctreeParams& params) {
    Octree tree;
    if (items.count == 0) return tree;
    // Root: the cube enclosing all item bounds.
    Box3 all;
    for (uint32_t i = 0; i < items.count; ++i) all.extend(items.bounds(i));
    double size = 0;
    for (int a = 0; a < 3; ++a) size = std::max(size, double(all.hi[a]) - double(all.lo[a]));
    size = size > 0 ? size * (1 + 1e-6) : 1.0;
    TempNode root;
    root.size = size;
    for (int a = 0; a < 3; ++a) root.lo[a] = double(all.lo[a]) - 0.5 * (size - (double(all.hi[a]) - double(all.lo[a])));
    std::vector<uint32_t> list(items.count);
    for (uint32_t i = 0; i < items.count; ++i) list[i] = i;
    Builder(items, params).build(root, std::move(list), 0);

    // Flatten breadth first so each node's children are contiguous.
    std::vector<const TempNode*> queue{&root};
    for (size_t head = 0; head < queue.size(); ++head) {
        const TempNode* t = queue[head];
        OctreeNode n{};
        for (int a = 0; a < 3; ++a) n.lo[a] = float(t->lo[a]);
        n.size = float(t->size);
        for (int a = 0; a < 3; ++a) {
            n.tight_lo[a] = t->tight.lo[a]; n.tight_hi[a] = t->tight.hi[a];
            n.reach_lo[a] = t->reach.lo[a]; n.reach_hi[a] = t->reach.hi[a];
        }
        n.item_begin = uint32_t(tree.m_owned_items.size());
        n.item_count = uint32_t(t->items.size());
        tree.m_owned_items.insert(tree.m_owned_items.end(), t->items.begin(), t->items.end());
        n.first_child = kNone;
        for (int o = 0; o < 8; ++o) {
            if (!t->child[o]) continue;
            if (n.first_child == kNone) n.first_child = uint32_t(queue.size());
            n.child_mask |= uint8_t(1u << o);
            queue.push_back(t->child[o].get());
        }
        tree.m_owned_nodes.push_back(n);
    }
    tree.adopt();
    return tree;
}

void Octree::adopt() {
    m_nodes = m_owned_nodes.data();
    m_items = m_owned_items.data();
    m_node_count = uint32_t(m_owned_nodes.size());
    m_item_count = uint32_t(m_owned_items.size());
}

size_t Octree::serialized_size() const {
    return sizeof(BlobHeader) + size_t(m_node_count) * sizeof(OctreeNode) + size_t(m_item_count) * sizeof(uint32_t);
}

void Octree::serialize(std::vector<uint8_t>& out) const {
    BlobHeader h{{'H', 'V', 'O', 'T'}, kBlobVersion, m_node_count, m_item_count};
    size_t at = out.size();
    out.resize(at + serialized_size());
    std::memcpy(out.data() + at, &h, sizeof h);
    at += sizeof h;
    if (m_node_count) std::memcpy(out.data() + at, m_nodes, size_t(m_node_count) * sizeof(OctreeNode));
    at += size_t(m_node_count) * sizeof(OctreeNode);
    if (m_item_count) std::memcpy(out.data() + at, m_items, size_t(m_item_count) * sizeof(uint32_t));
}

Octree Octree::view(const uint8_t* bytes, size_t size, uint32_t item_limit) {
    HIVIZ_CHECK(size >= sizeof(BlobHeader), "octree blob is truncated");
    BlobHeader h;
    std::memcpy(&h, bytes, sizeof h);
    HIVIZ_CHECK(std::memcmp(h.magic, "HVOT", 4) == 0, "octree blob has a bad magic number");
    HIVIZ_CHECK_EQ(h.version, kBlobVersion, "octree blob version is not supported by this core");
    size_t need = sizeof h + size_t(h.node_count) * sizeof(OctreeNode) + size_t(h.item_count) * sizeof(uint32_t);
    HIVIZ_CHECK_EQ(need, size, "octree blob size does not match its header");
    HIVIZ_CHECK(reinterpret_cast<uintptr_t>(bytes) % 4 == 0, "octree blob must be 4-byte aligned");
    Octree t;
    t.m_nodes = reinterpret_cast<const OctreeNode*>(bytes + sizeof h);
    t.m_items = reinterpret_cast<const uint32_t*>(bytes + sizeof h + size_t(h.node_count) * sizeof(OctreeNode));
    t.m_node_count = h.node_count;
    t.m_item_count = h.item_count;
    // A blob from disk is checked once so traversal can trust every index in it.
    for (uint32_t i = 0; i < t.m_node_count; ++i) {
        const OctreeNode& n = t.m_nodes[i];
        HIVIZ_CHECK(uint64_t(n.item_begin) + n.item_count <= t.m_item_count, "octree blob: node items out of range");
        int children = __builtin_popcount(n.child_mask);
        if (children) {
            HIVIZ_CHECK(n.first_child > i && uint64_t(n.first_child) + children <= t.m_node_count,
                        "octree blob: child index out of range");
        }
        HIVIZ_CHECK(std::isfinite(n.size) && n.size > 0, "octree blob: bad node size");
        for (int a = 0; a < 3; ++a)
            HIVIZ_CHECK(std::isfinite(n.tight_lo[a]) && std::isfinite(n.tight_hi[a]) && std::isfinite(n.lo[a]) &&
                            std::isfinite(n.reach_lo[a]) && std::isfinite(n.reach_hi[a]),
                        "octree blob: bad node bounds");
    }
    for (uint32_t i = 0; i < t.m_item_count; ++i)
        HIVIZ_CHECK_LT(t.m_items[i], item_limit, "octree blob: item index out of range");
    return t;
}

// --- triangle / box overlap -------------------------------------------------------------------

namespace {

inline bool axis_separates(const Vec3& axis, const Vec3& v0, const Vec3& v1, const Vec3& v2, const Vec3& h) {
    float p0 = dot(axis, v0), p1 = dot(axis, v1), p2 = dot(axis, v2);
    float r = h.x * std::fabs(axis.x) + h.y * std::fabs(axis.y) + h.z * std::fabs(axis.z);
    float mn = std::min({p0, p1, p2}), mx = std::max({p0, p1, p2});
    return mn > r || mx < -r;
}

}  // namespace

bool triangle_box_overlap(const Vec3& a, const Vec3& b, const Vec3& c, const Box3& box) {
    Vec3 center = (box.lo + box.hi) * 0.5f;
    Vec3 h = (box.hi - box.lo) * 0.5f;
    Vec3 v0 = a - center, v1 = b - center, v2 = c - center;
    // The box's three face normals: the triangle's bounds against the box.
    for (int i = 0; i < 3; ++i) {
        float mn = std::min({v0[i], v1[i], v2[i]}), mx = std::max({v0[i], v1[i], v2[i]});
        if (mn > h[i] || mx < -h[i]) return false;
    }
    // The triangle's normal.
    Vec3 e0 = v1 - v0, e1 = v2 - v1, e2 = v0 - v2;
    Vec3 n = cross(e0, e1);
    if (axis_separates(n, v0, v1, v2, h)) return false;
    // The nine edge x axis cross products.
    const Vec3 axes[3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
    for (const Vec3& e : {e0, e1, e2})
        for (const Vec3& u : axes)
            if (axis_separates(cross(u, e), v0, v1, v2, h)) return false;
    return true;
}

}  // namespace hiviz
