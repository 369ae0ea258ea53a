// Scene validation, bounds and the octrees of prototypes and instances.
#include "scene.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>

#include "faces.h"
#include "util/check.h"

namespace hiviz {

namespace {
std::atomic<uint64_t> g_next_scene_id{1};

struct SceneBlobHeader {
    char magic[4];
    uint32_t version;
    uint32_t n_prototypes;
    uint32_t n_instances;
};
constexpr uint32_t kSceneBlobVersion = 2;  // 2: the tiling structures follow the octrees

size_t align16(size_t n) { return (n + 15) & ~size_t(15); }
}  // namespace

void Scene::validate() const {
    for (size_t p = 0; p < prototypes.size(); ++p) {
        const Prototype& pr = prototypes[p];
        const std::string where = "prototype " + std::to_string(p);
        for (uint64_t i = 0; i < uint64_t(pr.n_vertices) * 3; ++i)
            HIVIZ_CHECK(std::isfinite(pr.positions[i]),
                        where + ": vertex " + std::to_string(i / 3) + " is not finite (NaN or infinite)");
        for (uint64_t i = 0; i < uint64_t(pr.n_triangles) * 3; ++i)
            HIVIZ_CHECK(pr.indices[i] < pr.n_vertices,
                        where + ": triangle " + std::to_string(i / 3) + " has vertex index " +
                            std::to_string(pr.indices[i]) + " out of range (" + std::to_string(pr.n_vertices) + " vertices)");
        for (uint32_t t = 0; t < pr.n_triangles; ++t)
            HIVIZ_CHECK(pr.materials[t] < n_materials,
                        where + ": triangle " + std::to_string(t) + " has material " + std::to_string(pr.materials[t]) +
                            " out of range (" + std::to_string(n_materials) + " materials)");
    }
    for (uint32_t i = 0; i < n_instances; ++i) {
        HIVIZ_CHECK(instance_prototype[i] < prototypes.size(),
                    "instance " + std::to_string(i) + " names prototype " + std::to_string(instance_prototype[i]) +
                        " out of range (" + std::to_string(prototypes.size()) + " prototypes)");
        for (int k = 0; k < 12; ++k)
            HIVIZ_CHECK(std::isfinite(instance_transform[12 * size_t(i) + k]),
                        "instance " + std::to_string(i) + " has a non-finite transform");
    }
    for (uint64_t i = 0; i < uint64_t(n_materials) * 3; ++i)
        HIVIZ_CHECK(std::isfinite(material_color[i]), "material colors must be finite");
}

void Scene::compute_faces() {
    build_info.faces = 0;
    for (Prototype& p : prototypes) {
        hiviz::compute_faces(p);
        for (uint8_t offset : p.face_offset) build_info.faces += offset == 0;
    }
}

void Scene::compute_bounds() {
    max_prototype_triangles = 0;
    for (Prototype& p : prototypes) {
        p.bounds = Box3{};
        for (uint32_t v = 0; v < p.n_vertices; ++v) p.bounds.extend(p.vertex(v));
        max_prototype_triangles = std::max(max_prototype_triangles, p.n_triangles);
    }
    instance_bounds.assign(n_instances, Box3{});
    for (uint32_t i = 0; i < n_instances; ++i) {
        const Prototype& p = prototypes[instance_prototype[i]];
        if (p.bounds.empty()) continue;
        Affine m = instance_affine(i).to_float();
        for (int c = 0; c < 8; ++c) instance_bounds[i].extend(m.apply(p.bounds.corner(c)));
    }
    scene_id = g_next_scene_id++;
}

uint64_t Scene::triangle_count() const {
    uint64_t n = 0;
    for (uint32_t i = 0; i < n_instances; ++i) n += prototypes[instance_prototype[i]].n_triangles;
    return n;
}

void Scene::build_octrees(const OctreeParams& params) {
    auto t0 = std::chrono::steady_clock::now();
    for (Prototype& p : prototypes) {
        OctreeItems items;
        items.count = p.n_triangles;
        auto tri = [&p](uint32_t t, Vec3 v[3]) {
            for (int k = 0; k < 3; ++k) v[k] = p.vertex(p.indices[3 * size_t(t) + k]);
        };
        items.bounds = [tri](uint32_t t) { Vec3 v[3]; tri(t, v); Box3 b; for (auto& x : v) b.extend(x); return b; };
        items.area = [tri](uint32_t t) { Vec3 v[3]; tri(t, v); Vec3 n = cross(v[1] - v[0], v[2] - v[0]); return 0.5 * std::sqrt(double(dot(n, n))); };
        items.intersects = [tri](uint32_t t, const Box3& box) { Vec3 v[3]; tri(t, v); return triangle_box_overlap(v[0], v[1], v[2], box); };
        p.octree = Octree::build(items, params);
    }
    // The instance octree: items are instance bounds; an instance's "area" is its largest face.
    OctreeItems inst;
    inst.count = n_instances;
    inst.bounds = [this](uint32_t i) { return instance_bounds[i]; };
    inst.area = [this](uint32_t i) {
        Vec3 e = instance_bounds[i].hi - instance_bounds[i].lo;
        return double(std::max({e.x * e.y, e.y * e.z, e.x * e.z}));
    };
    inst.intersects = [this](uint32_t i, const Box3& box) {
        const Box3& b = instance_bounds[i];
        return b.lo.x < box.hi.x && b.hi.x > box.lo.x && b.lo.y < box.hi.y && b.hi.y > box.lo.y &&
               b.lo.z < box.hi.z && b.hi.z > box.lo.z;
    };
    OctreeParams ip = params;
    ip.leaf_size = 8;   // instances are whole octrees: fewer per leaf than primitives
    ip.merge_below = 4;
    instance_octree = Octree::build(inst, ip);
    build_info.build_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    summarize();
}

const TilingStructures& Scene::tiling() const {
    std::lock_guard<std::mutex> lock(*m_tiling_mutex);
    if (!m_tiling.built()) m_tiling.build(*this, BspBuildParams{});
    return m_tiling;
}

bool Scene::tiling_built() const {
    std::lock_guard<std::mutex> lock(*m_tiling_mutex);
    return m_tiling.built();
}

void Scene::summarize() {
    BuildInfo& b = build_info;
    b.nodes = b.leaves = b.item_refs = b.primitives = 0;
    std::vector<uint8_t> blob;
    serialize_octrees(blob);
    b.bytes = blob.size();
    uint64_t leaf_items = 0;
    for (const Prototype& p : prototypes) {
        const Octree& t = p.octree;
        b.nodes += t.node_count();
        b.item_refs += t.item_count();
        b.primitives += p.n_triangles;
        for (uint32_t i = 0; i < t.node_count(); ++i) {
            if (t.nodes()[i].first_child == kNone) { ++b.leaves; leaf_items += t.nodes()[i].item_count; }
        }
    }
    b.items_per_leaf = b.leaves ? double(leaf_items) / double(b.leaves) : 0;
    b.refs_per_primitive = b.primitives ? double(b.item_refs) / double(b.primitives) : 0;
}

void Scene::serialize_octrees(std::vector<uint8_t>& out) const {
    SceneBlobHeader h{{'H', 'V', 'S', 'C'}, kSceneBlobVersion, uint32_t(prototypes.size()), n_instances};
    out.clear();
    out.resize(sizeof h);
    std::memcpy(out.data(), &h, sizeof h);
    auto put = [&out](const Octree& t) {
        uint64_t size = t.serialized_size();
        size_t at = out.size();
        out.resize(align16(at + 8));
        std::memcpy(out.data() + at, &size, 8);
        t.serialize(out);
        out.resize(align16(out.size()));
    };
    for (const Prototype& p : prototypes) put(p.octree);
    put(instance_octree);
    // The tiling section only once built (a blob without it loads, and tiling builds on demand).
    if (tiling_built()) m_tiling.serialize(out);
}

void Scene::load_octrees(const uint8_t* bytes, size_t size) {
    HIVIZ_CHECK(size >= sizeof(SceneBlobHeader), "octree data is truncated");
    SceneBlobHeader h;
    std::memcpy(&h, bytes, sizeof h);
    HIVIZ_CHECK(std::memcmp(h.magic, "HVSC", 4) == 0, "octree data has a bad magic number (not from octree_blob())");
    HIVIZ_CHECK_EQ(h.version, kSceneBlobVersion, "octree data was written by another core version; rebuild the scene pack");
    HIVIZ_CHECK_EQ(h.n_prototypes, uint32_t(prototypes.size()), "octree data is for a different scene (prototype count)");
    HIVIZ_CHECK_EQ(h.n_instances, n_instances, "octree data is for a different scene (instance count)");
    size_t at = sizeof h;
    auto take = [&](uint32_t item_limit) {
        HIVIZ_CHECK(align16(at + 8) <= size, "octree data is truncated");
        uint64_t n;
        std::memcpy(&n, bytes + at, 8);
        at = align16(at + 8);
        HIVIZ_CHECK(n <= size - at, "octree data is truncated");
        Octree t = Octree::view(bytes + at, size_t(n), item_limit);
        at = align16(at + size_t(n));
        return t;
    };
    for (Prototype& p : prototypes) p.octree = take(p.n_triangles);
    instance_octree = take(n_instances);
    at = align16(at);
    HIVIZ_CHECK(at <= size, "octree data is truncated");
    if (at < size) m_tiling.load(*this, bytes + at, size - at);
    build_info.build_seconds = 0;
    summarize();
}

}  // namespace hiviz
