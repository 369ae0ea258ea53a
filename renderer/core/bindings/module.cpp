// Python bindings of the core: thin and declarative; the exported names are listed in
// NB_MODULE below and match the C++ names. Arrays come in as views (no copies) and go out as
// numpy arrays that own the core's buffers (no copies either).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/shared_ptr.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/unique_ptr.h>
#include <nanobind/stl/vector.h>

#include <chrono>
#include <memory>
#ifdef __GLIBC__
#include <malloc.h>
#endif
#include <optional>
#include <string>

#include "cell_masks.h"
#include "coverage_masks.h"
#include "filter.h"
#include "painter.h"
#include "render.h"
#include "sampling.h"
#include "scene.h"
#include "util/check.h"

namespace nb = nanobind;
using namespace nb::literals;

namespace hiviz {
namespace {

template <class T>
using InArray = nb::ndarray<const T, nb::c_contig, nb::device::cpu>;

// A scene plus the Python arrays it views, kept alive as long as it is.
struct PyScene {
    Scene scene;
    std::vector<nb::object> keep_alive;
};

template <class T>
const T* view_rows(const InArray<T>& a, size_t cols, const std::string& what, uint32_t& rows_out) {
    const bool ok = (cols == 0 && a.ndim() == 1) || (cols > 0 && a.ndim() == 2 && a.shape(1) == cols);
    if (!ok) throw std::invalid_argument(what + " must have shape (n" + (cols ? ", " + std::to_string(cols) : std::string()) + ")");
    if (a.shape(0) > 0xFFFFFFF0u) throw std::invalid_argument(what + " is too large");
    rows_out = uint32_t(a.shape(0));
    return a.data();
}

std::unique_ptr<PyScene> make_scene(const std::vector<std::tuple<InArray<float>, InArray<uint32_t>, InArray<uint32_t>>>& prototypes,
                                    const InArray<uint32_t>& instance_prototypes,
                                    const InArray<float>& instance_transforms,
                                    const InArray<float>& material_colors,
                                    const InArray<uint8_t>& material_double_sided,
                                    std::optional<InArray<uint8_t>> octrees, uint32_t leaf_size) {
    auto ps = std::make_unique<PyScene>();
    Scene& s = ps->scene;
    for (size_t i = 0; i < prototypes.size(); ++i) {
        const auto& [pos, idx, mat] = prototypes[i];
        const std::string name = "prototype " + std::to_string(i);
        Prototype p;
        p.positions = view_rows(pos, 3, name + " positions", p.n_vertices);
        p.indices = view_rows(idx, 3, name + " indices", p.n_triangles);
        uint32_t n_mat = 0;
        p.materials = view_rows(mat, 0, name + " material_ids", n_mat);
        if (n_mat != p.n_triangles)
            throw std::invalid_argument(name + ": material_ids has " + std::to_string(n_mat) + " entries for " +
                                        std::to_string(p.n_triangles) + " triangles");
        s.prototypes.push_back(p);
        ps->keep_alive.push_back(nb::cast(pos));
        ps->keep_alive.push_back(nb::cast(idx));
        ps->keep_alive.push_back(nb::cast(mat));
    }
    s.instance_prototype = view_rows(instance_prototypes, 0, "instance_prototypes", s.n_instances);
    if (instance_transforms.ndim() != 3 || instance_transforms.shape(0) != s.n_instances ||
        instance_transforms.shape(1) != 3 || instance_transforms.shape(2) != 4)
        throw std::invalid_argument("instance_transforms must have shape (n_instances, 3, 4)");
    s.instance_transform = instance_transforms.data();
    s.material_color = view_rows(material_colors, 3, "material_colors", s.n_materials);
    uint32_t n_ds = 0;
    s.material_double_sided = view_rows(material_double_sided, 0, "material_double_sided", n_ds);
    if (n_ds != s.n_materials) throw std::invalid_argument("material_double_sided must have one entry per material");
    for (const nb::handle h : {nb::cast(instance_prototypes), nb::cast(instance_transforms), nb::cast(material_colors),
                               nb::cast(material_double_sided)})
        ps->keep_alive.push_back(nb::borrow(h));

    s.validate();
    s.compute_bounds();
    s.compute_faces();
    if (octrees) {
        s.load_octrees(octrees->data(), octrees->size());
        ps->keep_alive.push_back(nb::cast(*octrees));
    } else {
        OctreeParams params;
        params.leaf_size = leaf_size;
        nb::gil_scoped_release release;
        s.build_octrees(params);
    }
    return ps;
}

nb::dict build_info_dict(const BuildInfo& b) {
    nb::dict d;
    d["build_seconds"] = b.build_seconds;
    d["nodes"] = b.nodes;
    d["leaves"] = b.leaves;
    d["item_refs"] = b.item_refs;
    d["bytes"] = b.bytes;
    d["primitives"] = b.primitives;
    d["faces"] = b.faces;
    d["items_per_leaf"] = b.items_per_leaf;
    d["refs_per_primitive"] = b.refs_per_primitive;
    return d;
}

nb::dict tiling_info_dict(const BspBuildInfo& b) {
    nb::dict d;
    d["fragments"] = b.fragments;
    d["cuts"] = b.cuts;
    d["bsp_nodes"] = b.bsp_nodes;
    d["octree_nodes"] = b.octree_nodes;
    d["conflict_groups"] = b.conflict_groups;
    d["bytes"] = b.bytes;
    return d;
}

nb::dict stats_dict(const Stats& s) {
    nb::dict d;
#define HIVIZ_STAT(name) d[#name] = s.name
    HIVIZ_STAT(nodes_visited); HIVIZ_STAT(nodes_culled_frustum); HIVIZ_STAT(nodes_culled_occlusion);
    HIVIZ_STAT(instances_visited); HIVIZ_STAT(prims_considered); HIVIZ_STAT(prims_in_frustum);
    HIVIZ_STAT(prims_front_facing); HIVIZ_STAT(prims_tested); HIVIZ_STAT(prims_tiled);
    HIVIZ_STAT(pyramid_cells_visited); HIVIZ_STAT(samples_traversed); HIVIZ_STAT(pixels_written);
    HIVIZ_STAT(cube_samples_traversed); HIVIZ_STAT(temporal_nodes_reused);
    HIVIZ_STAT(cells_visited_cube); HIVIZ_STAT(cells_visited_polygon); HIVIZ_STAT(cells_visited_path); HIVIZ_STAT(lazy_z_groups);
    HIVIZ_STAT(lazy_z_cells); HIVIZ_STAT(faces_split); HIVIZ_STAT(faces_culled_early); HIVIZ_STAT(coverage_pyramid_bytes); HIVIZ_STAT(samples);
    HIVIZ_STAT(time_clear_ms); HIVIZ_STAT(time_pass1_ms); HIVIZ_STAT(time_traverse_ms);
    HIVIZ_STAT(time_resolve_ms); HIVIZ_STAT(time_total_ms);
#undef HIVIZ_STAT
    return d;
}

template <class T>
nb::ndarray<nb::numpy, T> adopt(std::unique_ptr<T[]>& p, std::initializer_list<size_t> shape) {
    T* raw = p.release();
    nb::capsule owner(raw, [](void* q) noexcept { delete[] static_cast<T*>(q); });
    return nb::ndarray<nb::numpy, T>(raw, shape, owner);
}

Algorithm parse_algorithm(const std::string& name) {
    if (name == "zbuffer") return Algorithm::ZBuffer;
    if (name == "hzb") return Algorithm::HZB;
    if (name == "tiling") return Algorithm::Tiling;
    throw std::invalid_argument("unknown algorithm '" + name + "' (expected 'zbuffer', 'hzb' or 'tiling')");
}

Filter parse_filter(const std::string& name) {
    if (name == "box") return Filter::Box;
    if (name == "cosine") return Filter::Cosine;
    throw std::invalid_argument("unknown filter '" + name + "' (expected 'box' or 'cosine')");
}

int samples_per_side(int samples) {
    for (int k = 1; k <= kMaxSamplesPerSide; k *= 2)
        if (k * k == samples) return k;
    throw std::invalid_argument("samples must be 1, 4, 16 or 64, got " + std::to_string(samples));
}

Window window_of(std::tuple<int, int, int, int> window) {
    Window w;
    std::tie(w.x0, w.y0, w.w, w.h) = window;
    return w;
}

// The result's buffers handed to numpy without copies, with work images, stats and visible set
// (only the stats and visible set when the images went into the caller's arrays).
nb::dict result_dict(RenderResult& r) {
    const size_t H = size_t(r.height), W = size_t(r.width);
    nb::dict out, work;
    if (r.delivered) {
        out["stats"] = stats_dict(r.stats);
        out["visible"] = r.visible;
        return out;
    }
    out["rgba"] = adopt(r.rgba, {H, W, 4});
    out["z"] = adopt(r.z, {H, W});
    out["prim_id"] = adopt(r.prim_id, {H, W});
    out["instance_id"] = adopt(r.instance_id, {H, W});
    work["pyramid"] = adopt(r.work_pyramid, {H, W});
    work["polygon"] = adopt(r.work_polygon, {H, W});
    work["cube"] = adopt(r.work_cube, {H, W});
    out["work"] = work;
    out["stats"] = stats_dict(r.stats);
    out["visible"] = r.visible;
    return out;
}

using ColorImage = nb::ndarray<float, nb::ndim<3>, nb::device::cpu>;
using FloatImage = nb::ndarray<float, nb::ndim<2>, nb::device::cpu>;
using IdImage = nb::ndarray<uint32_t, nb::ndim<2>, nb::device::cpu>;
// rgba, z, prim_id, instance_id and the work images pyramid, polygon, cube: the window's part of
// a frame's arrays (numpy views), rows of one stride.
using IntoImages = std::tuple<ColorImage, FloatImage, IdImage, IdImage, FloatImage, FloatImage, FloatImage>;

ImageTarget target_of(const IntoImages& into, const Window& w) {
    const auto& [rgba, z, prim, inst, pyramid, polygon, cube] = into;
    const auto H = size_t(w.h), W = size_t(w.w);
    HIVIZ_CHECK(rgba.shape(0) == H && rgba.shape(1) == W && rgba.shape(2) == 4 && rgba.stride(2) == 1 &&
                    rgba.stride(1) == 4 && rgba.stride(0) % 4 == 0 && size_t(rgba.stride(0) / 4) >= W,
                "into: rgba must be the window's (h, w, 4) part of a row-major float32 frame");
    const int64_t S = rgba.stride(0) / 4;
    auto fits = [&](const auto& a) { return a.shape(0) == H && a.shape(1) == W && a.stride(1) == 1 && a.stride(0) == S; };
    HIVIZ_CHECK(fits(z) && fits(prim) && fits(inst) && fits(pyramid) && fits(polygon) && fits(cube),
                "into: z, ids and work images must be the window's (h, w) part of frames of rgba's width");
    return {rgba.data(), z.data(), prim.data(), inst.data(), pyramid.data(), polygon.data(), cube.data(), size_t(S)};
}

nb::dict render_window(const PyScene& ps, const Camera& camera, std::tuple<int, int, int, int> window,
                       const std::string& algorithm, int samples, bool cull_backfaces, bool use_pyramid,
                       float ambient, std::tuple<float, float, float, float> background,
                       std::shared_ptr<VisibleSet> previous, const std::string& filter, bool exact_masks,
                       std::optional<IntoImages> into) {
    RenderOptions o;
    o.algorithm = parse_algorithm(algorithm);
    o.samples_per_side = samples_per_side(samples);
    o.cull_backfaces = cull_backfaces;
    o.use_pyramid = use_pyramid;
    o.ambient = ambient;
    o.filter = parse_filter(filter);
    o.exact_masks = exact_masks;
    std::tie(o.background[0], o.background[1], o.background[2], o.background[3]) = background;
    const Window w = window_of(window);
    std::optional<ImageTarget> target;
    if (into) target = target_of(*into, w);
    RenderResult r;
    {
        nb::gil_scoped_release release;
        r = render(ps.scene, camera, w, o, previous.get(), target ? &*target : nullptr);
    }
    return result_dict(r);
}

// The painter's-algorithm baseline of the tiling benchmark (painter.h): same arguments and
// result as render() for what it supports; no occlusion culling, no visible set.
nb::dict painter_window(const PyScene& ps, const Camera& camera, std::tuple<int, int, int, int> window, int samples,
                        bool cull_backfaces, float ambient, std::tuple<float, float, float, float> background) {
    RenderOptions o;
    o.samples_per_side = samples_per_side(samples);
    o.cull_backfaces = cull_backfaces;
    o.ambient = ambient;
    std::tie(o.background[0], o.background[1], o.background[2], o.background[3]) = background;
    const Window w = window_of(window);
    RenderResult r;
    {
        nb::gil_scoped_release release;
        r = render_painter(ps.scene, camera, w, o);
    }
    return result_dict(r);
}

}  // namespace
}  // namespace hiviz

// A process rendering windows allocates the same few megabytes for each (its buffers, the arrays
// handed to Python) and frees them after. glibc returns such blocks to the system (mmap above
// 128 KiB, heap trimming above 128 KiB free) and each window then faults fresh zeroed pages back
// in: a tenth of a tiling frame (peer frame 26.2 -> 22.0 ms on 2 threads). Called by the
// processes that render (work horses, the local pool's), not by the worker that forks them.
static void keep_freed_blocks() {
#ifdef __GLIBC__
    mallopt(M_MMAP_THRESHOLD, 64 << 20);   // blocks under 64 MiB come from the heap
    mallopt(M_TRIM_THRESHOLD, 256 << 20);  // and up to 256 MiB freed stays for the next window
#endif
}

NB_MODULE(_core, m) {
    using namespace hiviz;
    m.doc() = "hiviz core: hierarchical z-buffer visibility (Greene). See renderer/core/src/camera.h for conventions.";
    // The recipe of the structures scene packs carry (tiling's section): a cache of packs keys on it.
    m.attr("TILING_STRUCTURES_VERSION") = kTilingStructuresVersion;
    nb::register_exception_translator([](const std::exception_ptr& p, void*) {
        try { std::rethrow_exception(p); } catch (const std::invalid_argument& e) { PyErr_SetString(PyExc_ValueError, e.what()); }
    });

    nb::class_<Camera>(m, "Camera", "One frame's camera (world-from-camera rotation, vertical fov in degrees).")
        .def("__init__",
             [](Camera* c, InArray<double> position, InArray<double> rotation, double fov_y, double near, double far,
                int width, int height) {
                 if (position.size() != 3) throw std::invalid_argument("camera position must have 3 numbers");
                 if (rotation.size() != 9) throw std::invalid_argument("camera rotation must be 3x3");
                 new (c) Camera();
                 for (int i = 0; i < 3; ++i) c->position[i] = position.data()[i];
                 for (int i = 0; i < 9; ++i) c->rotation[i] = rotation.data()[i];
                 c->fov_y_degrees = fov_y;
                 c->near_plane = near;
                 c->far_plane = far;
                 c->width = width;
                 c->height = height;
                 Camera check = *c;
                 check.prepare();  // fail early with the reason
             },
             "position"_a, "rotation"_a, "fov_y"_a, "near"_a, "far"_a, "width"_a, "height"_a)
        .def_ro("width", &Camera::width)
        .def_ro("height", &Camera::height);

    nb::class_<VisibleSet>(m, "VisibleSet", "Octree nodes visible in a window's frame (opaque; pass to the next frame).")
        .def("__len__", [](const VisibleSet& v) { return v.keys.size(); });

    nb::class_<PyScene>(m, "Scene", "Prototypes, instances and materials (viewed, not copied) with their octrees.")
        .def(nb::new_(&make_scene), "prototypes"_a, "instance_prototypes"_a, "instance_transforms"_a,
             "material_colors"_a, "material_double_sided"_a, "octrees"_a = nb::none(), "leaf_size"_a = 32,
             "Builds the octrees unless `octrees` (from octree_blob()) is given; raises ValueError on bad input.")
        .def("octree_blob",
             [](const PyScene& ps) {
                 auto buf = std::make_unique<std::vector<uint8_t>>();
                 ps.scene.serialize_octrees(*buf);
                 std::vector<uint8_t>* raw = buf.release();
                 nb::capsule owner(raw, [](void* q) noexcept { delete static_cast<std::vector<uint8_t>*>(q); });
                 return nb::ndarray<nb::numpy, uint8_t>(raw->data(), {raw->size()}, owner);
             },
             "All octrees as bytes, to store in a scene pack and pass back as `octrees`.")
        .def_prop_ro("build_info", [](const PyScene& ps) { return build_info_dict(ps.scene.build_info); })
        .def_prop_ro("tiling_info",
                     [](const PyScene& ps) {
                         nb::gil_scoped_release unlocked;
                         const BspBuildInfo info = ps.scene.tiling().info();
                         nb::gil_scoped_acquire locked;
                         return tiling_info_dict(info);
                     },
                     "The octrees of BSP trees and the instance order tree of the tiling algorithm "
                     "(built now if not yet: they are built on first use, or loaded with the octrees).")
        .def_prop_ro("tiling_built", [](const PyScene& ps) { return ps.scene.tiling_built(); },
                     "Whether tiling's structures exist yet (octree_blob() includes them only then).")
        .def_prop_ro("triangle_count", [](const PyScene& ps) { return ps.scene.triangle_count(); })
        .def_prop_ro("instance_count", [](const PyScene& ps) { return ps.scene.n_instances; })
        .def_prop_ro("prototype_count", [](const PyScene& ps) { return ps.scene.prototypes.size(); });

    m.def("render", &render_window, "scene"_a, "camera"_a, "window"_a, "algorithm"_a = "hzb", "samples"_a = 1,
          "cull_backfaces"_a = true, "use_pyramid"_a = true, "ambient"_a = 0.2f,
          "background"_a = std::make_tuple(0.f, 0.f, 0.f, 0.f), "previous"_a = nb::none(), "filter"_a = "box",
          "exact_masks"_a = true, "into"_a.noconvert() = nb::none(),
          "Renders window (x0, y0, w, h) of the frame; releases the GIL. Returns a dict of arrays, "
          "work images, stats and the visible set; given `into` (the window's views of a frame's rgba, "
          "z, prim_id, instance_id and pyramid, polygon, cube work images), writes the images there and "
          "returns the stats and visible set only.");
    m.def("build_tables", [] {
              nb::gil_scoped_release unlocked;
              build_mask_tables();
              build_filter_tables();
          },
          "Builds the tables tiling builds on a process's first frame (coverage masks, filter kernels: "
          "about 0.2 s), so processes forked afterwards share them instead of each building its own.");
    m.def("keep_freed_blocks", &keep_freed_blocks,
          "For a process that renders window after window: keep freed blocks in the heap (under "
          "64 MiB, up to 256 MiB free) instead of giving them back and faulting them in again.");
    m.def("tables_built", [] { return mask_tables_built() + filter_tables_built(); },
          "How many of those tables this process has built (or inherited built) so far.");
    m.def("cell_masks", [] { return std::string(cell_mask_path()); },
          "How tiling computes its exact finest-level masks on this CPU: \"avx512\", \"avx2\" (vector "
          "compares) or \"table\" (table, then the unsure samples one by one); HIVIZ_CELL_MASKS=table or "
          "avx2 in the environment, read once, chooses a slower one.");
    m.def("painter", &painter_window, "scene"_a, "camera"_a, "window"_a, "samples"_a = 64, "cull_backfaces"_a = true,
          "ambient"_a = 0.2f, "background"_a = std::make_tuple(0.f, 0.f, 0.f, 0.f),
          "Benchmark baseline: the painter's algorithm (back to front, no depth test) on the same jittered "
          "samples, box filtered; same result dict as render(). Exact only where depth order is (painter.h).");
}
