// Hierarchical z-buffer visibility (seed, "Hierarchical Z-Buffer Visibility"):
// - 2.1.2 ProcessOctreeNode: cull the cube if outside the frustum or hidden, tile the node's
//   primitives, then the children in front-to-back order; over the octree of instances first,
//   then each visible instance's own octree ("octree of octrees", section 4).
// - 2.2: cubes and primitives are tested against the z-pyramid before any scan conversion.
// - 2.3: with the previous frame's visible nodes, pass 1 renders their primitives straight into
//   the z-buffer, the pyramid is built from it, and pass 2 is the usual traversal, which skips
//   the primitives pass 1 already drew and records the nodes visible now.
#include <algorithm>
#include <chrono>
#include <vector>

#include "algorithms.h"
#include "util/clock.h"

namespace hiviz {

namespace {

int near_octant(const OctreeNode& n, const Vec3& eye) {
    const Vec3 c = n.center();
    return (eye.x > c.x ? 1 : 0) | (eye.y > c.y ? 2 : 0) | (eye.z > c.z ? 4 : 0);
}

class HzbTraversal {
public:
    HzbTraversal(Pipeline& pipe, const VisibleSet* previous, VisibleSet& visible)
        : m_pipe(pipe), m_prev(previous), m_visible(visible) {}

    // Pass 1 of 2.3: the primitives of last frame's visible nodes, instances nearest first.
    // Departure from the seed: its pass 1 ran on a hardware z-buffer, where drawing blind was
    // cheaper than testing; in software the z-pyramid test per primitive (with propagation, so
    // the pyramid is built as the pass goes) is cheaper than scan converting hidden primitives.
    void render_previous() {
        const Scene& scene = m_pipe.scene;
        struct Group { float distance; size_t begin, end; };
        std::vector<Group> groups;
        const double* eye = m_pipe.camera.position;
        for (size_t i = 0; i < m_prev->keys.size();) {
            const uint32_t inst = uint32_t(m_prev->keys[i] >> 32);
            size_t j = i;
            while (j < m_prev->keys.size() && uint32_t(m_prev->keys[j] >> 32) == inst) ++j;
            if (inst < scene.n_instances) {
                const Box3& b = scene.instance_bounds[inst];
                float d = 0;
                for (int a = 0; a < 3; ++a) {
                    const float e = float(eye[a]);
                    const float gap = e < b.lo[a] ? b.lo[a] - e : (e > b.hi[a] ? e - b.hi[a] : 0.f);
                    d += gap * gap;
                }
                groups.push_back({d, i, j});
            }
            i = j;
        }
        std::sort(groups.begin(), groups.end(), [](const Group& a, const Group& b) { return a.distance < b.distance; });
        for (const Group& g : groups) {
            InstanceView view = m_pipe.instance_view(uint32_t(m_prev->keys[g.begin] >> 32));
            m_pipe.open_mailbox();
            const Octree& tree = view.proto->octree;
            for (size_t k = g.begin; k < g.end; ++k) {
                const uint32_t node = uint32_t(m_prev->keys[k]);
                if (node >= tree.node_count()) continue;
                ++m_pipe.stats.temporal_nodes_reused;
                // Nodes are tested too: one hidden by what pass 1 drew so far stays hidden, and
                // pass 2 skips it as drawn (culling is conservative, so the image is unchanged).
                const OctreeNode& n = tree.nodes()[node];
                bool inside = false;
                if (m_pipe.use_pyramid() && m_pipe.box_visibility(n.tight(), n.reach(), view, true, inside) != Visibility::Visible) continue;
                draw_items(view, n, m_pipe.use_pyramid(), inside);
            }
        }
        if (!m_pipe.use_pyramid()) m_pipe.rebuild_pyramid();
    }

    void traverse() {
        const Octree& tree = m_pipe.scene.instance_octree;
        if (tree.empty()) return;
        InstanceView world = m_pipe.world_view();
        visit_instance_node(tree, 0, world, false);
    }

private:
    void visit_instance_node(const Octree& tree, uint32_t index, const InstanceView& world, bool inside) {
        const OctreeNode& n = tree.nodes()[index];
        if (m_pipe.box_visibility(n.tight(), n.reach(), world, true, inside) != Visibility::Visible) return;
        for (uint32_t k = 0; k < n.item_count; ++k) {
            const uint32_t inst = tree.items()[n.item_begin + k];
            if (!m_pipe.first_instance_visit(inst)) continue;  // it may sit in several nodes
            // The instance's world bounds against the frustum first: cheaper than its own view.
            const int side = inside ? 1 : m_pipe.box_frustum_side(m_pipe.scene.instance_bounds[inst], world);
            if (side < 0) continue;
            visit_instance(inst, side > 0);
        }
        int order[8];
        front_to_back_octants(near_octant(n, world.eye_local), order);
        for (int o : order)
            if (uint32_t c = n.child(o); c != kNone) visit_instance_node(tree, c, world, inside);
    }

    // `inside`: the instance's bounds lie inside the window's frustum (so do all its nodes).
    void visit_instance(uint32_t inst, bool inside) {
        InstanceView view = m_pipe.instance_view(inst);
        const Octree& tree = view.proto->octree;
        if (tree.empty()) return;
        ++m_pipe.stats.instances_visited;
        m_pipe.open_mailbox();
        if (m_prev) {
            auto lo = std::lower_bound(m_prev->keys.begin(), m_prev->keys.end(), uint64_t(inst) << 32);
            auto hi = std::lower_bound(lo, m_prev->keys.end(), uint64_t(inst + 1) << 32);
            m_prev_lo = lo;
            m_prev_hi = hi;
        }
        visit_node(view, tree, 0, inside);
    }

    void visit_node(const InstanceView& view, const Octree& tree, uint32_t index, bool inside) {
        const OctreeNode& n = tree.nodes()[index];
        if (m_pipe.box_visibility(n.tight(), n.reach(), view, true, inside) != Visibility::Visible) return;
        if (n.item_count) {
            const uint64_t key = (uint64_t(view.instance) << 32) | index;
            m_visible.keys.push_back(key);
            bool drawn_in_pass1 = m_prev && std::binary_search(m_prev_lo, m_prev_hi, key);
            if (!drawn_in_pass1) draw_items(view, n, m_pipe.use_pyramid(), inside);
        }
        int order[8];
        front_to_back_octants(near_octant(n, view.eye_local), order);
        for (int o : order)
            if (uint32_t c = n.child(o); c != kNone) visit_node(view, tree, c, inside);
    }

    void draw_items(const InstanceView& view, const OctreeNode& n, bool test, bool inside) {
        const Prototype& p = *view.proto;
        const uint32_t* items = p.octree.items() + n.item_begin;
        for (uint32_t k = 0; k < n.item_count; ++k) {
            const uint32_t t = items[k];
            if (!m_pipe.first_visit(t)) continue;
            const uint32_t* idx = p.indices + 3 * size_t(t);
            const Vec3 cam[3] = {view.cam_from_local.apply(p.vertex(idx[0])), view.cam_from_local.apply(p.vertex(idx[1])),
                                 view.cam_from_local.apply(p.vertex(idx[2]))};
            m_pipe.draw_triangle(view, t, cam, test, true, inside);
        }
    }

    Pipeline& m_pipe;
    const VisibleSet* m_prev;
    VisibleSet& m_visible;
    std::vector<uint64_t>::const_iterator m_prev_lo, m_prev_hi;
};

}  // namespace

void render_hzb(Pipeline& pipe, const VisibleSet* previous, VisibleSet& visible) {
    HzbTraversal traversal(pipe, previous, visible);
    if (previous) {
        auto t0 = std::chrono::steady_clock::now();
        traversal.render_previous();
        pipe.stats.time_pass1_ms = ms_since(t0);
    }
    auto t1 = std::chrono::steady_clock::now();
    traversal.traverse();
    pipe.stats.time_traverse_ms = ms_since(t1);
    std::sort(visible.keys.begin(), visible.keys.end());
}

}  // namespace hiviz
