"""glTF 2.0 (.gltf + .bin, .glb) into a `Scene`, read from the JSON directly.

trimesh's loader flattens what we need (mesh reuse, EXT_mesh_gpu_instancing, cameras, animations)
and trusts the file (it loads out-of-range indices silently and follows URIs itself), so this
reader decodes accessors with numpy after checking every offset, stride and count against the
bufferView that holds it. Each glTF mesh becomes one prototype; each node using it an instance.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import urllib.parse

import numpy as np
import trimesh.transformations as tf

from renderer.ingest.build import SceneBuilder, camera_frame, camera_orientable, camera_path
from renderer.ingest.bundle import Bundle
from renderer.ingest.errors import CycleError, InvalidGeometry, LimitExceeded, MalformedFile
from renderer.ingest.gltf_schema import Accessor, Gltf, Node, parse_gltf_json
from renderer.scene import Scene

_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORM = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942
_SUPPORTED_REQUIRED = {"EXT_mesh_gpu_instancing", "KHR_materials_emissive_strength",
                       "KHR_texture_transform", "KHR_materials_unlit"}


def load_gltf(bundle: Bundle, fps: float = 24.0) -> Scene:
    return _Reader(bundle).load(fps)


class _Reader:
    def __init__(self, bundle: Bundle):
        self.bundle = bundle
        self.name = bundle.scene.name
        self.limits = bundle.limits
        self.builder = SceneBuilder(bundle.limits, name=bundle.scene.stem)
        self.glb_bin: bytes | None = None
        self.file_bytes = 0
        self.doc = self._read_document()
        self._buffers: dict[int, bytes] = {}
        self._zero_filled = 0  # bytes of accessors without a bufferView made so far
        self._own_bytes: int | None = None  # the file's and its external buffers', once read

    # ---- container -------------------------------------------------------------------------
    def _read_document(self) -> Gltf:
        data = self.bundle.read_bytes(self.bundle.scene, self.name)
        self.file_bytes = len(data)
        if self.bundle.kind == "glb":
            text = self._split_glb(data)
        else:
            text = data
        try:
            document = json.loads(text.decode("utf-8-sig"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise MalformedFile(f"{self.name}: the glTF JSON does not parse ({exc})") from None
        doc = parse_gltf_json(document, self.name)
        version = str(doc.asset.get("version", ""))
        if not version.startswith("2."):
            raise MalformedFile(f"{self.name}: glTF version {version!r}; only 2.x is read")
        unknown = set(doc.extensionsRequired) - _SUPPORTED_REQUIRED
        if unknown:
            raise MalformedFile(f"{self.name}: requires unsupported extension(s) "
                                f"{', '.join(sorted(unknown))} (e.g. Draco/meshopt compression); "
                                "re-export without them")
        return doc

    def _split_glb(self, data: bytes) -> bytes:
        if len(data) < 20:
            raise MalformedFile(f"{self.name}: GLB shorter than its header")
        _magic, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2 or length > len(data):
            raise MalformedFile(f"{self.name}: GLB version {version}, declared length {length} "
                                f"of {len(data)} bytes")
        offset, json_chunk = 12, None
        while offset + 8 <= length:
            size, kind = struct.unpack_from("<II", data, offset)
            body = data[offset + 8: offset + 8 + size]
            if len(body) != size:
                raise MalformedFile(f"{self.name}: GLB chunk at byte {offset} runs past the file")
            if kind == _GLB_JSON and json_chunk is None:
                json_chunk = body
            elif kind == _GLB_BIN and self.glb_bin is None:
                self.glb_bin = body
            offset += 8 + size + (-size % 4)
        if json_chunk is None:
            raise MalformedFile(f"{self.name}: GLB without a JSON chunk")
        return json_chunk

    def _item(self, items: list, index: int | None, what: str, where: str):
        # (Indices inside extensions are not validated by the schema: "x", 1.5, true.)
        if type(index) is not int or not 0 <= index < len(items):
            raise MalformedFile(f"{self.name}: {where} refers to {what} {index!r}, but the file has "
                                f"{len(items)} {what}; the file is corrupt")
        return items[index]

    def _buffer(self, index: int, where: str) -> bytes:
        if index in self._buffers:
            return self._buffers[index]
        buf = self._item(self.doc.buffers, index, "buffers", where)
        if buf.uri is None:
            if self.glb_bin is None or index != 0:
                raise MalformedFile(f"{self.name}: buffers[{index}] has no uri and no GLB chunk")
            data = self.glb_bin
        elif buf.uri.startswith("data:"):
            data = self._data_uri(buf.uri, f"buffers[{index}]")
        else:
            ref = urllib.parse.unquote(buf.uri)
            path = self.bundle.resolve(ref, self.bundle.scene)
            data = self.bundle.read_bytes(path, f"{self.name} buffers[{index}]")
        if len(data) < buf.byteLength:
            raise MalformedFile(f"{self.name}: buffers[{index}] holds {len(data)} bytes but "
                                f"declares byteLength {buf.byteLength}")
        self._buffers[index] = data
        return data

    def _data_uri(self, uri: str, where: str) -> bytes:
        head, _, payload = uri.partition(",")
        if not head.endswith(";base64"):
            raise MalformedFile(f"{self.name}: {where} data: URI is not base64")
        decoded = len(payload) * 3 // 4
        if decoded > self.limits.max_data_uri_bytes:
            raise LimitExceeded(f"{self.name} {where} data: URI size", decoded,
                                self.limits.max_data_uri_bytes, "move the data into a .bin file")
        try:
            return base64.b64decode(payload, validate=True)
        except ValueError as exc:
            raise MalformedFile(f"{self.name}: {where} data: URI is not valid base64") from exc

    # ---- accessors ---------------------------------------------------------------------------
    def accessor(self, index: int, where: str) -> np.ndarray:
        """Accessor `index` as a (count, width) array, bounds-checked before any read."""
        acc: Accessor = self._item(self.doc.accessors, index, "accessors", where)
        where = f"accessors[{index}]"
        dtype, width = np.dtype(_DTYPES[acc.componentType]), _WIDTH[acc.type]
        elem = dtype.itemsize * width
        if acc.bufferView is None:
            if acc.count * elem > self.limits.max_bundle_bytes:
                raise LimitExceeded(f"{self.name} {where} size", acc.count * elem,
                                    self.limits.max_bundle_bytes)
            self._check_zero_fill(acc.count * elem, where)
            out = np.zeros((acc.count, width), dtype=dtype)
        else:
            out = self._view_array(acc.bufferView, acc.byteOffset, acc.count, dtype, width, where)
        if acc.sparse is not None:
            sp = acc.sparse
            if sp.count > acc.count:
                raise MalformedFile(f"{self.name}: {where}.sparse.count exceeds the count")
            idx = self._view_array(sp.indices.bufferView, sp.indices.byteOffset, sp.count,
                                   np.dtype(_DTYPES[sp.indices.componentType]), 1,
                                   where + ".sparse.indices")[:, 0]
            if idx.size and int(idx.max()) >= acc.count:
                raise MalformedFile(f"{self.name}: {where}.sparse.indices out of range")
            out = out.copy()
            out[idx.astype(np.int64)] = self._view_array(sp.values.bufferView, sp.values.byteOffset,
                                                         sp.count, dtype, width,
                                                         where + ".sparse.values")
        if acc.normalized and acc.componentType in _NORM:
            out = np.maximum(out.astype(np.float64) / _NORM[acc.componentType], -1.0)
        return out

    def _check_zero_fill(self, nbytes: int, where: str) -> None:
        """An accessor without a bufferView is zeros (plus sparse values) made of nothing: a few
        hundred bytes of JSON could declare gigabytes. They may expand the bytes the file and
        its buffers hold as much as a zip entry may (max_zip_ratio): no more than what a
        compressed upload carrying those zeros could already make."""
        if self._own_bytes is None:  # (data: URIs are in the file)
            self._own_bytes = self.file_bytes + sum(
                len(self._buffer(i, f"buffers[{i}]")) for i, b in enumerate(self.doc.buffers)
                if b.uri is not None and not b.uri.startswith("data:"))
        own = self._own_bytes
        self._zero_filled += nbytes
        allowed = int(self.limits.max_zip_ratio * own)
        if self._zero_filled > allowed:
            raise LimitExceeded(
                f"{self.name}: zero-filled accessor bytes (at {where}, which has no bufferView)",
                self._zero_filled, allowed, f"at most {self.limits.max_zip_ratio:g} times the "
                f"{own:,} bytes of the file and its buffers; store the data in a buffer")

    def _view_array(self, view_index: int, offset: int, count: int, dtype: np.dtype, width: int,
                    where: str) -> np.ndarray:
        view = self._item(self.doc.bufferViews, view_index, "bufferViews", where)
        data = self._buffer(view.buffer, f"bufferViews[{view_index}]")
        if view.byteOffset + view.byteLength > len(data):
            raise MalformedFile(f"{self.name}: bufferViews[{view_index}] ends at byte "
                                f"{view.byteOffset + view.byteLength} of a {len(data)}-byte buffer")
        elem = dtype.itemsize * width
        stride = view.byteStride or elem
        if stride < elem:
            raise MalformedFile(f"{self.name}: bufferViews[{view_index}].byteStride {stride} is "
                                f"smaller than the {elem}-byte elements of {where}")
        needed = offset + stride * (count - 1) + elem
        if needed > view.byteLength:
            raise MalformedFile(f"{self.name}: {where} needs {needed} bytes of "
                                f"bufferViews[{view_index}] which has {view.byteLength}")
        raw = np.ndarray((count, width), dtype=dtype, buffer=data,
                         offset=view.byteOffset + offset, strides=(stride, dtype.itemsize))
        return np.array(raw)

    # ---- scene -------------------------------------------------------------------------------
    def load(self, fps: float):
        doc = self.doc
        if doc.scenes:
            scene = self._item(doc.scenes, doc.scene if doc.scene is not None else 0, "scenes",
                               "scene")
            roots = scene.nodes
        else:  # no scenes: every node that is nobody's child is a root
            children = {c for n in doc.nodes for c in n.children}
            roots = [i for i in range(len(doc.nodes)) if i not in children]
        self._check_image_uris()
        parents = self._parents(roots)
        world = self._world_matrices(roots)
        self._check_instance_budget(world)
        mesh_protos: dict[int, int | None] = {}
        for node_index, matrix in world.items():
            node = doc.nodes[node_index]
            if node.mesh is not None:
                if node.mesh not in mesh_protos:
                    mesh_protos[node.mesh] = self._prototype(node.mesh, f"nodes[{node_index}]")
                proto = mesh_protos[node.mesh]
                if proto is not None:
                    self.builder.add_instances(proto, self._gpu_instances(node, node_index, matrix),
                                               f"nodes[{node_index}] ({node.name or 'unnamed'})")
            if node.camera is not None:
                self._camera(node_index, parents, world, fps)
            if node.skin is not None:
                self.builder.warn("skinned meshes are rendered in their bind pose")
        if doc.animations:
            self.builder.warn(f"{len(doc.animations)} animation(s): geometry is static at t=0; "
                              "only camera animation is used")
        return self.builder.build()

    def _check_image_uris(self) -> None:
        """Images are never decoded (no textures), but their URIs must still stay in the bundle."""
        for index, image in enumerate(getattr(self.doc, "images", None) or []):
            uri = image.get("uri") if isinstance(image, dict) else None
            if not isinstance(uri, str):
                continue
            if uri.startswith("data:"):
                if len(uri) * 3 // 4 > self.limits.max_data_uri_bytes:
                    raise LimitExceeded(f"{self.name} images[{index}] data: URI size",
                                        len(uri) * 3 // 4, self.limits.max_data_uri_bytes)
                continue
            self.bundle.resolve(urllib.parse.unquote(uri), self.bundle.scene)

    def _parents(self, roots: list[int]) -> dict[int, int | None]:
        """Parent of every node reachable from `roots`; refuses cycles, shared children, depth."""
        parents: dict[int, int | None] = {}
        for root in roots:
            self._item(self.doc.nodes, root, "nodes", "scene.nodes")
            if root in parents:
                raise CycleError(f"{self.name}: node {root} is listed twice as a scene root")
            parents[root] = None
            stack = [(root, 1, (root,))]
            while stack:
                index, depth, path = stack.pop()
                if depth > self.limits.max_node_depth:
                    raise LimitExceeded(f"{self.name}: node depth", depth, self.limits.max_node_depth)
                for child in self.doc.nodes[index].children:
                    self._item(self.doc.nodes, child, "nodes", f"nodes[{index}].children")
                    if child in path:
                        raise CycleError(
                            f"{self.name}: node children form a cycle "
                            f"({' -> '.join(map(str, path + (child,)))}); glTF nodes must be a tree")
                    if child in parents:
                        raise CycleError(f"{self.name}: node {child} has two parents "
                                         f"({parents[child]} and {index}); glTF nodes must be a tree")
                    parents[child] = index
                    stack.append((child, depth + 1, path + (child,)))
        return parents

    def _world_matrices(self, roots: list[int]) -> dict[int, np.ndarray]:
        world: dict[int, np.ndarray] = {}
        stack = [(r, np.eye(4)) for r in roots]
        while stack:
            index, parent = stack.pop()
            node = self.doc.nodes[index]
            local = local_matrix(node)
            if not np.isfinite(local).all():
                self.builder.warn(f"nodes[{index}] ({node.name or 'unnamed'}): non-finite "
                                  "transform, node and its children dropped")
                continue
            world[index] = parent @ local
            stack.extend((c, world[index]) for c in node.children)
        return world

    def _instancing(self, node: Node, node_index: int) -> dict[str, int]:
        """The TRANSLATION / ROTATION / SCALE accessors of a node's EXT_mesh_gpu_instancing,
        checked against the extension's types (the schema does not cover extensions)."""
        ext = node.extensions.get("EXT_mesh_gpu_instancing")
        attrs = ext.get("attributes", {}) if isinstance(ext, dict) else {}
        where = f"nodes[{node_index}].extensions.EXT_mesh_gpu_instancing.attributes"
        if not isinstance(attrs, dict):
            raise MalformedFile(f"{self.name}: {where} is not an object of accessor indices")
        found = {}
        for key, kind in (("TRANSLATION", "VEC3"), ("ROTATION", "VEC4"), ("SCALE", "VEC3")):
            if key not in attrs:
                continue
            acc = self._item(self.doc.accessors, attrs[key], "accessors", f"{where}.{key}")
            if acc.type != kind:
                raise MalformedFile(f"{self.name}: {where}.{key} is accessors[{attrs[key]}], a "
                                    f"{acc.type}; {key} must be {kind}")
            found[key] = attrs[key]
        return found

    def _check_instance_budget(self, world: dict[int, np.ndarray]) -> None:
        total = 0
        for index in world:
            node = self.doc.nodes[index]
            if node.mesh is None:
                continue
            attrs = self._instancing(node, index)
            if attrs:
                total += self.doc.accessors[next(iter(attrs.values()))].count
            else:
                total += 1
        self.builder.reserve_instances(total, self.name)

    def _gpu_instances(self, node: Node, node_index: int, world: np.ndarray) -> np.ndarray:
        attrs = self._instancing(node, node_index)
        if not attrs:
            return world
        where = f"nodes[{node_index}].extensions.EXT_mesh_gpu_instancing"
        arrays = {k: self.accessor(v, f"{where}.attributes.{k}") for k, v in attrs.items()}
        counts = {len(a) for a in arrays.values()}
        if len(counts) != 1:
            raise MalformedFile(f"{self.name}: {where} attributes have different counts {counts}")
        n = counts.pop()
        t = arrays.get("TRANSLATION", np.zeros((n, 3))).astype(np.float64)
        r = arrays.get("ROTATION", np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))).astype(np.float64)
        s = arrays.get("SCALE", np.ones((n, 3))).astype(np.float64)
        return world[None] @ trs_matrices(t, r, s)

    def _prototype(self, mesh_index: int, where: str) -> int | None:
        mesh = self._item(self.doc.meshes, mesh_index, "meshes", f"{where}.mesh")
        label = f"meshes[{mesh_index}] ({mesh.name or 'unnamed'})"
        declared = 0
        for p_index, prim in enumerate(mesh.primitives):
            ref = prim.indices if prim.indices is not None else prim.attributes.get("POSITION")
            acc = self._item(self.doc.accessors, ref, "accessors",
                             f"meshes[{mesh_index}].primitives[{p_index}]")
            declared += acc.count // (3 if prim.mode == 4 else 1)
        self.builder.check_prototype_budget(declared, label)
        positions, indices, materials, base = [], [], [], 0
        for p_index, prim in enumerate(mesh.primitives):
            pwhere = f"{label}.primitives[{p_index}]"
            if prim.mode not in (4, 5, 6):
                self.builder.warn(f"{pwhere}: mode {prim.mode} (points/lines) is not triangles, "
                                  "skipped")
                continue
            if "POSITION" not in prim.attributes:
                self.builder.warn(f"{pwhere}: no POSITION attribute, skipped")
                continue
            if prim.targets:
                self.builder.warn(f"{pwhere}: morph targets ignored (base shape rendered)")
            pos = self.accessor(prim.attributes["POSITION"], pwhere)
            if pos.shape[1] != 3:
                raise MalformedFile(f"{self.name}: {pwhere} POSITION is not VEC3")
            if prim.indices is not None:
                idx = self.accessor(prim.indices, pwhere)
                if idx.shape[1] != 1 or idx.dtype.kind != "u":
                    raise MalformedFile(f"{self.name}: {pwhere} indices are not unsigned scalars")
                idx = idx[:, 0].astype(np.int64)
            else:
                idx = np.arange(len(pos), dtype=np.int64)
            tris = _triangles(idx, prim.mode)
            if prim.mode != 4:  # strips and fans join with degenerate triangles
                tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2])
                            & (tris[:, 0] != tris[:, 2])]
            if tris.size and (tris.max() >= len(pos)):
                bad = int((tris >= len(pos)).sum())
                raise InvalidGeometry(
                    f"{self.name}: {pwhere}: {bad} vertex indices out of range (max "
                    f"{int(tris.max())}, {len(pos)} vertices); the file is corrupt: re-export it")
            materials.append(self._triangle_materials(prim, tris, len(pos), pwhere))
            positions.append(pos)
            indices.append(tris + base)
            base += len(pos)
        if not indices:
            return None
        return self.builder.add_prototype(np.concatenate(positions), np.concatenate(indices),
                                          np.concatenate(materials), label)

    def _triangle_materials(self, prim, tris: np.ndarray, vertex_count: int, where: str):
        if prim.material is not None:
            mat = self._item(self.doc.materials, prim.material, "materials", f"{where}.material")
            factor = np.array(mat.pbrMetallicRoughness.baseColorFactor[:3], dtype=np.float64)
            double, name = mat.doubleSided, mat.name or f"materials[{prim.material}]"
        else:
            factor, double, name = np.ones(3), False, "default"
        if "COLOR_0" not in prim.attributes:
            color = factor if prim.material is not None else np.array([0.8, 0.8, 0.8])
            return np.full(len(tris), self.builder.material(color, double, name), dtype=np.uint32)
        colors = self.accessor(prim.attributes["COLOR_0"], where).astype(np.float64)[:, :3]
        if len(colors) != vertex_count:
            raise MalformedFile(f"{self.name}: {where} COLOR_0 count differs from POSITION count")
        # Vertex colors become per-triangle materials, quantized so the table stays small.
        per_tri = np.clip(colors[tris].mean(axis=1) * factor, 0.0, 1.0)
        quant = np.round(per_tri * 255.0).astype(np.int64)
        keys, inverse = np.unique(quant, axis=0, return_inverse=True)
        ids = np.array([self.builder.material(k / 255.0, double, f"{name}+COLOR_0") for k in keys],
                       dtype=np.uint32)
        return ids[inverse.reshape(-1)]

    # ---- cameras -----------------------------------------------------------------------------
    def _camera(self, node_index: int, parents, world, fps: float) -> None:
        node = self.doc.nodes[node_index]
        cam = self._item(self.doc.cameras, node.camera, "cameras", f"nodes[{node_index}].camera")
        name = cam.name or node.name or f"camera{node.camera}"
        if cam.type != "perspective" or cam.perspective is None:
            self.builder.warn(f"camera {name!r}: {cam.type} cameras are not supported, skipped")
            return
        p = cam.perspective
        fov, near = math.degrees(p.yfov), p.znear
        far = p.zfar if p.zfar is not None else max(1000.0, near * 1e4)
        if not 0 < fov < 180:
            self.builder.warn(f"camera {name!r}: yfov {p.yfov} rad out of range, skipped")
            return
        chain = []
        at = node_index
        while at is not None:
            chain.append(at)
            at = parents[at]
        animations = [a for a in self.doc.animations
                      if any(c.target.node in chain for c in a.channels)]
        if not animations:
            if not camera_orientable(world[node_index]):
                self.builder.warn(f"camera {name!r}: its transform has no view direction (a zero "
                                  "rotation or scale, or not finite), skipped")
                return
            self.builder.add_camera(name, camera_path([camera_frame(world[node_index], fov, near,
                                                                     far)], fps, 0))
            return
        for anim_index, anim in enumerate(animations):
            tracks = self._tracks(anim, anim_index, set(chain))
            t0 = min(float(t[0]) for t, _, _ in tracks.values())
            t1 = max(float(t[-1]) for t, _, _ in tracks.values())
            first, last = math.floor(t0 * fps + 1e-9), math.ceil(t1 * fps - 1e-9)
            if last - first + 1 > self.limits.max_camera_frames:
                raise LimitExceeded(f"camera {name!r} frames", last - first + 1,
                                    self.limits.max_camera_frames)
            frames = []
            label = name if len(animations) == 1 else f"{name}@{anim.name or anim_index}"
            for f in range(first, last + 1):
                matrix = np.eye(4)
                with np.errstate(invalid="ignore", divide="ignore"):  # (zero quaternions)
                    for at in reversed(chain):  # root first
                        matrix = matrix @ self._animated_local(at, tracks, f / fps)
                if not camera_orientable(matrix):
                    self.builder.warn(f"camera {label!r}: no view direction at frame {f} (a zero "
                                      "rotation or scale, or not finite), skipped")
                    break
                frames.append(camera_frame(matrix, fov, near, far))
            else:
                self.builder.add_camera(label, camera_path(frames, fps, first))

    def _tracks(self, anim, anim_index: int, nodes: set[int]):
        tracks = {}
        for c_index, ch in enumerate(anim.channels):
            if ch.target.node not in nodes or ch.target.path not in ("translation", "rotation",
                                                                     "scale"):
                continue
            where = f"animations[{anim_index}].channels[{c_index}]"
            sampler = self._item(anim.samplers, ch.sampler, "samplers", where)
            times = self.accessor(sampler.input, where)[:, 0].astype(np.float64)
            values = self.accessor(sampler.output, where).astype(np.float64)
            if not (np.isfinite(times).all() and np.isfinite(values).all()):
                self.builder.warn(f"{where}: non-finite keyframes, channel ignored")
                continue
            per_key = 3 if sampler.interpolation == "CUBICSPLINE" else 1
            if len(values) != len(times) * per_key or np.any(np.diff(times) < 0):
                raise MalformedFile(f"{self.name}: {where}: {len(times)} key times for "
                                    f"{len(values)} values, or times not increasing")
            tracks[(ch.target.node, ch.target.path)] = (times, values, sampler.interpolation)
        if not tracks:
            raise MalformedFile(f"{self.name}: animations[{anim_index}] has no usable camera "
                                "channel")
        return tracks

    def _animated_local(self, index: int, tracks, t: float) -> np.ndarray:
        node = self.doc.nodes[index]
        if node.matrix is not None and not any(k[0] == index for k in tracks):
            return local_matrix(node)
        trs = {"translation": node.translation, "rotation": node.rotation, "scale": node.scale}
        for path in trs:
            if (index, path) in tracks:
                trs[path] = sample_track(*tracks[(index, path)], t, rotation=path == "rotation")
        return trs_matrices(np.array([trs["translation"]]), np.array([trs["rotation"]]),
                            np.array([trs["scale"]]))[0]


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    if mode == 4:
        n = len(idx) // 3 * 3
        return idx[:n].reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    k = np.arange(len(idx) - 2)
    if mode == 5:  # strip: alternate winding to keep faces consistent
        even = k % 2 == 0
        a = idx[k]
        b = np.where(even, idx[k + 1], idx[k + 2])
        c = np.where(even, idx[k + 2], idx[k + 1])
        return np.stack([a, b, c], axis=1)
    return np.stack([np.full(len(k), idx[0]), idx[k + 1], idx[k + 2]], axis=1)  # fan


def local_matrix(node: Node) -> np.ndarray:
    if node.matrix is not None:
        return np.array(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
    return trs_matrices(np.array([node.translation]), np.array([node.rotation]),
                        np.array([node.scale]))[0]


def trs_matrices(t: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(N,4,4) matrices T @ R @ S from translations, unit quaternions [x,y,z,w] and scales."""
    r = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-30)
    x, y, z, w = r.T
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)
    m = np.zeros((len(t), 4, 4))
    m[:, :3, :3] = rot * s[:, None, :]
    m[:, :3, 3] = t
    m[:, 3, 3] = 1.0
    return m


def sample_track(times, values, interpolation: str, t: float, rotation: bool):
    """A glTF animation sampler evaluated at time t (clamped to its range)."""
    if interpolation == "CUBICSPLINE":
        keys = values.reshape(len(times), 3, -1)  # in-tangent, value, out-tangent
        points = keys[:, 1]
    else:
        points = values
    if t <= times[0] or len(times) == 1:
        return points[0]
    if t >= times[-1]:
        return points[-1]
    i = int(np.searchsorted(times, t, side="right") - 1)
    dt = times[i + 1] - times[i]
    u = (t - times[i]) / dt if dt > 0 else 0.0
    if interpolation == "STEP":
        return points[i]
    if interpolation == "CUBICSPLINE":
        u2, u3 = u * u, u * u * u
        v = ((2 * u3 - 3 * u2 + 1) * points[i] + (u3 - 2 * u2 + u) * dt * keys[i, 2]
             + (-2 * u3 + 3 * u2) * points[i + 1] + (u3 - u2) * dt * keys[i + 1, 0])
        return v / np.linalg.norm(v) if rotation else v
    if rotation:
        a, b = points[i], points[i + 1]
        # trimesh quaternions are [w, x, y, z]
        q = tf.quaternion_slerp(np.roll(a, 1), np.roll(b, 1), u, shortestpath=True)
        return np.roll(q, -1)
    return (1 - u) * points[i] + u * points[i + 1]
