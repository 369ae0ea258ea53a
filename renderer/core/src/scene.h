// The scene the core renders: prototypes (triangle meshes), instances placing them, materials,
// and their octrees. Arrays are viewed, never copied: the caller (the bindings) keeps them alive,
// which lets a memory-mapped scene pack be rendered without loading it.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "bsp.h"
#include "octree.h"
#include "util/math.h"

namespace hiviz {

struct Prototype {
    const float* positions = nullptr;     // (n_vertices, 3)
    const uint32_t* indices = nullptr;    // (n_triangles, 3), counter-clockwise front faces
    const uint32_t* materials = nullptr;  // (n_triangles,)
    uint32_t n_vertices = 0, n_triangles = 0;
    Box3 bounds;
    Octree octree;
    std::vector<uint8_t> face_offset;  // faces.h: per triangle, how far back its face's first one is
    std::vector<uint8_t> face_join;    // faces.h: per triangle after a face's first, where it joins the loop

    Vec3 vertex(uint32_t i) const { return {positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]}; }
};

struct BuildInfo {
    double build_seconds = 0;
    uint64_t nodes = 0, leaves = 0, item_refs = 0, bytes = 0;
    uint64_t primitives = 0;  // distinct primitives over all prototypes
    uint64_t faces = 0;       // the faces they form (faces.h)
    double items_per_leaf = 0, refs_per_primitive = 0;
};

struct Scene {
    std::vector<Prototype> prototypes;
    const uint32_t* instance_prototype = nullptr;  // (n_instances,)
    const float* instance_transform = nullptr;     // (n_instances, 3, 4) row-major
    uint32_t n_instances = 0;
    const float* material_color = nullptr;         // (n_materials, 3) linear RGB
    const uint8_t* material_double_sided = nullptr;  // (n_materials,)
    uint32_t n_materials = 0;

    Octree instance_octree;
    std::vector<Box3> instance_bounds;  // world-space bounds of each instance
    BuildInfo build_info;
    uint64_t scene_id = 0;              // distinguishes scenes for visible sets
    uint32_t max_prototype_triangles = 0;

    // Checks every array for what would make rendering wrong or unsafe; throws with a message.
    void validate() const;
    void compute_bounds();
    void compute_faces();  // faces.h
    void build_octrees(const OctreeParams& params);
    void serialize_octrees(std::vector<uint8_t>& out) const;
    void load_octrees(const uint8_t* bytes, size_t size);  // views bytes; caller keeps them alive
    uint64_t triangle_count() const;
    void summarize();  // fills build_info from the octrees

    // Tiling's octrees of BSP trees and instance order tree (bsp.h), built on first use unless
    // loaded with the octrees: a zbuffer or hzb render of a large flat mesh never pays for them
    // (office-flat:7: 160 s and 1.9 GB). Thread-safe; windows on several threads share one build.
    const TilingStructures& tiling() const;
    bool tiling_built() const;

    AffineD instance_affine(uint32_t i) const { return AffineD::from(instance_transform + 12 * size_t(i)); }

private:
    mutable TilingStructures m_tiling;
    std::shared_ptr<std::mutex> m_tiling_mutex = std::make_shared<std::mutex>();
};

}  // namespace hiviz
