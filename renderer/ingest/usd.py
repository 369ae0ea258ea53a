"""USD (.usda, .usdc, extracted .usdz) into a `Scene` with usd-core.

Before the stage opens anything, every layer the root layer pulls in (sublayers, references,
payloads, clips, asset paths) is checked to resolve inside the bundle and the layer graph to be
acyclic. The walk then keeps instancing: each mesh or gprim prim is one prototype in its own
space; native instances and PointInstancers place prototypes by matrix stacks (one walk per
prototype, cached), never by copying geometry. World space is normalized to +Y up, meters from
the stage's own upAxis/metersPerUnit. Like USD itself (and usdview), layers pulled in with other
units are not rescaled by default: real assets such as the Mini Car Kit author their placements
assuming exactly that. Each such layer is named in the warnings; `correct_layer_units=True`
instead corrects every reference/payload whose layer authors other units, at the arc's root.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from renderer.ingest.build import (
    DEFAULT_COLOR,
    F32_MAX,
    SceneBuilder,
    camera_frame,
    camera_orientable,
    camera_path,
    fan_triangulate,
)
from renderer.ingest.bundle import Bundle
from renderer.ingest.errors import (
    CycleError,
    InvalidGeometry,
    LimitExceeded,
    MalformedFile,
    UnsafeReference,
)
from renderer.ingest.tessellate import gprim_mesh
from renderer.scene import Scene

os.environ.pop("PXR_AR_DEFAULT_SEARCH_PATH", None)  # no resolver search outside the bundle

from pxr import Gf, Pcp, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdUtils

_LAYER_EXTS = {".usd", ".usda", ".usdc", ".usdz"}
_PXR_NAMESPACE = re.compile(r"pxrInternal_v\w+?__pxrReserved__::")
_GPRIMS = ("Cube", "Sphere", "Cylinder", "Cone", "Capsule", "Plane")


def load_usd(bundle: Bundle, time: float | None = None, correct_layer_units: bool = False) -> Scene:
    check_layer_graph(bundle)
    try:
        stage = Usd.Stage.Open(str(bundle.scene), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise MalformedFile(f"{bundle.scene.name}: USD could not open it: "
                            f"{usd_error_text(exc)}") from None
    if stage is None:
        raise MalformedFile(f"{bundle.scene.name}: USD could not open it")
    return _StageReader(stage, bundle, time, correct_layer_units).load()


# ---- confinement ---------------------------------------------------------------------------

def check_layer_graph(bundle: Bundle) -> None:
    """Refuse a layer graph that leaves the bundle or loops, before USD composes anything."""
    done: set[Path] = set()

    def visit(path: Path, chain: tuple[Path, ...]) -> None:
        # Only sublayer chains must be acyclic per layer; references and payloads may target
        # other prims of a layer already open (Pcp reports real prim-level cycles, see below).
        if path in done or not path.is_file():
            return  # a missing layer is a composition warning, as in USD
        if len(chain) > bundle.limits.max_node_depth:
            raise LimitExceeded("layer nesting depth", len(chain), bundle.limits.max_node_depth)
        size = path.stat().st_size
        if size > bundle.limits.max_bundle_bytes:
            raise LimitExceeded(f"layer {path.name} size", size, bundle.limits.max_bundle_bytes)
        done.add(path)  # before descending: references may lead back here
        if path.suffix.lower() == ".usdz":
            raise UnsafeReference(path.name, "nested .usdz packages are not supported; unpack "
                                  "it into the bundle")
        try:
            sublayers, references, payloads = UsdUtils.ExtractExternalReferences(str(path))
        except Tf.ErrorException as exc:
            raise MalformedFile(f"{path.name}: USD could not parse it: "
                                f"{usd_error_text(exc)}") from None
        for kind, refs in (("sublayer", sublayers), ("reference", references),
                           ("payload", payloads)):
            for ref in refs:
                if not ref or ref.startswith("{") or "`" in ref:
                    if ref:
                        raise UnsafeReference(ref, "expression asset paths are not supported",
                                              path.name)
                    continue
                target = bundle.resolve(_strip_package(ref), path)
                if kind == "sublayer" and (target in chain or target == path):
                    names = " -> ".join(p.name for p in chain + (path, target))
                    raise CycleError(f"sublayer cycle: {names}; remove one of these subLayers")
                if target.suffix.lower() in _LAYER_EXTS and target != path:
                    visit(target, chain + (path,) if kind == "sublayer" else ())

    visit(bundle.scene, ())


def usd_error_text(exc: Tf.ErrorException) -> str:
    """What USD said, without the C++ function, source file and namespace around each error
    (loaders.parse_bundle takes the bundle's folder out of the paths)."""
    texts = [str(getattr(e, "commentary", e)).strip() for e in exc.args] or [str(exc)]
    return "; ".join(_PXR_NAMESPACE.sub("", t) for t in texts)


def check_composition_cycles(stage: Usd.Stage) -> list[str]:
    """Refuse prim-level composition cycles that Pcp found; the other errors become warnings."""
    warnings = []
    for err in stage.GetCompositionErrors():
        text = str(err)
        if "cycle" in type(err).__name__.lower() or "cycle" in text.lower():
            raise CycleError(f"composition cycle: {' '.join(text.split())}; break the loop of "
                             "references/payloads")
        warnings.append(f"composition: {text.strip()}")
    return warnings


def _strip_package(ref: str) -> str:
    return ref.split("[", 1)[0] if ref.endswith("]") else ref


# ---- units and axes ------------------------------------------------------------------------

def _axis_to_y(axis: str) -> np.ndarray:
    m = np.eye(4)
    if axis == "Z":  # +Z up -> +Y up: rotate -90 degrees about X
        m[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    elif axis == "X":  # +X up -> +Y up: rotate +90 degrees about Z
        m[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    return m


def _units_matrix(mpu_from: float, up_from: str, mpu_to: float, up_to: str) -> np.ndarray:
    """Takes points authored in (mpu_from, up_from) into (mpu_to, up_to)."""
    scale = np.diag([mpu_from / mpu_to] * 3 + [1.0])
    return np.linalg.inv(_axis_to_y(up_to)) @ _axis_to_y(up_from) @ scale


def _layer_units(layer: Sdf.Layer) -> tuple[float | None, str | None]:
    root = layer.pseudoRoot
    mpu = root.GetInfo("metersPerUnit") if root.HasInfo("metersPerUnit") else None
    up = root.GetInfo("upAxis") if root.HasInfo("upAxis") else None
    return (float(mpu) if mpu else None), (str(up) if up in ("X", "Y", "Z") else None)


def _matrix(m: Gf.Matrix4d) -> np.ndarray:
    return np.array(m, dtype=np.float64).T  # USD is row-vector: transpose to column-vector


class _StageReader:
    def __init__(self, stage: Usd.Stage, bundle: Bundle, time: float | None,
                 correct_layer_units: bool):
        self.stage = stage
        self.correct_layer_units = correct_layer_units
        self.bundle = bundle
        self.limits = bundle.limits
        self.builder = SceneBuilder(bundle.limits, name=bundle.scene.stem)
        if time is not None:
            self.time = Usd.TimeCode(time)
        elif stage.HasAuthoredTimeCodeRange():
            self.time = Usd.TimeCode(stage.GetStartTimeCode())
        else:
            self.time = Usd.TimeCode.EarliestTime()
        up = UsdGeom.GetStageUpAxis(stage)
        if up not in ("X", "Y", "Z"):
            self.builder.warn(f"upAxis {up!r} is not X, Y or Z; Y assumed")
            up = "Y"
        mpu = UsdGeom.GetStageMetersPerUnit(stage)
        if not (mpu > 0 and math.isfinite(mpu)):
            self.builder.warn(f"metersPerUnit {mpu!r} is not positive; 1 assumed")
            mpu = 1.0
        self.units = (mpu, up)
        self.root_matrix = _units_matrix(mpu, up, 1.0, "Y")
        self.proto_cache: dict[tuple, int | None] = {}
        self.parts_cache: dict[str, list] = {}
        self.in_progress: set[str] = set()
        self.placements: dict[int, list[np.ndarray]] = {}
        self.placed = 0
        self.subdiv = 0

    def load(self) -> Scene:
        for warning in check_composition_cycles(self.stage):
            self.builder.warn(warning)
        self._warn_sublayer_units()
        eye = self.root_matrix[None]
        for child in self.stage.GetPseudoRoot().GetChildren():
            self._walk(child, eye, self.units, self.placements, depth=1)
        for proto, stacks in self.placements.items():
            self.builder.add_instances(proto, np.concatenate(stacks), self.builder.prototypes[
                proto].name)
        if self.subdiv:
            self.builder.warn(f"{self.subdiv} subdivision mesh(es) rendered as their control cage")
        self._cameras()
        return self.builder.build()

    def _warn_sublayer_units(self) -> None:
        for layer in self.stage.GetLayerStack(includeSessionLayers=False)[1:]:
            mpu, up = _layer_units(layer)
            if (mpu is not None and mpu != self.units[0]) or (up is not None and up != self.units[1]):
                self.builder.warn(f"sublayer {Path(layer.realPath).name} is authored in "
                                  f"metersPerUnit={mpu}, upAxis={up}; as in USD, the stage's "
                                  "units apply to sublayers")

    # ---- the walk ----------------------------------------------------------------------------
    def _walk(self, prim: Usd.Prim, parent: np.ndarray, units, sink: dict, depth: int) -> None:
        """Place everything under `prim` for each of the (N,4,4) `parent` matrices into `sink`."""
        if depth > self.limits.max_node_depth:
            raise LimitExceeded(f"prim nesting depth at {prim.GetPath()}", depth,
                                self.limits.max_node_depth)
        if not self._renderable(prim):
            return
        matrix = parent
        if prim.IsA(UsdGeom.Xformable):
            xf = UsdGeom.Xformable(prim)
            local = _matrix(xf.GetLocalTransformation(self.time))
            if xf.GetResetXformStack():
                matrix = np.broadcast_to(self.root_matrix, parent.shape)
            correction, units = self._arc_units(prim, units)
            matrix = matrix @ correction @ local
        if prim.IsA(UsdGeom.Camera):
            return
        if prim.IsA(UsdGeom.PointInstancer):
            self._point_instancer(prim, matrix, sink, depth)
            return
        type_name = str(prim.GetTypeName())
        if prim.IsA(UsdGeom.Mesh) or type_name in _GPRIMS:
            proto = self._prototype(prim, type_name)
            if proto is not None:
                self._place(sink, proto, matrix, str(prim.GetPath()))
        if prim.IsInstance():
            prototype = prim.GetPrototype()
            parts = self._parts(prototype, prototype.GetChildren(), units, depth)
            for proto, rel in parts:
                self._place(sink, proto, (matrix[:, None] @ rel[None]).reshape(-1, 4, 4),
                            str(prim.GetPath()))
            return
        for child in prim.GetChildren():
            self._walk(child, matrix, units, sink, depth + 1)

    def _place(self, sink: dict, proto: int, matrices: np.ndarray, where: str) -> None:
        self.placed += len(matrices)
        if self.placed > self.limits.max_instances:
            raise LimitExceeded(f"instance count (at {where})", self.placed,
                                self.limits.max_instances)
        sink.setdefault(proto, []).append(np.asarray(matrices))

    def _parts(self, key_prim: Usd.Prim, roots, units, depth: int) -> list:
        """(prototype, (K,4,4) relative matrices) placed by one walk of a prototype, cached."""
        key = str(key_prim.GetPath())
        if key in self.parts_cache:
            return self.parts_cache[key]
        if key in self.in_progress:
            raise CycleError(f"instancing cycle: {key} contains itself; fix the prototypes "
                             "relationship")
        self.in_progress.add(key)
        sink: dict = {}
        for root in roots:
            self._walk(root, np.eye(4)[None], units, sink, depth + 1)
        self.in_progress.discard(key)
        parts = [(proto, np.concatenate(stacks)) for proto, stacks in sink.items()]
        self.parts_cache[key] = parts
        return parts

    def _renderable(self, prim: Usd.Prim) -> bool:
        if not prim.IsA(UsdGeom.Imageable):
            return prim.IsA(UsdGeom.Xformable) or not prim.GetTypeName() or prim.IsInstance() \
                or str(prim.GetTypeName()) in ("Scope",)
        img = UsdGeom.Imageable(prim)
        if img.GetVisibilityAttr().Get(self.time) == UsdGeom.Tokens.invisible:
            return False
        return img.GetPurposeAttr().Get() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)

    def _arc_units(self, prim: Usd.Prim, units):
        """Correction for a reference/payload introduced here whose layer has other units."""
        if not (prim.HasAuthoredReferences() or prim.HasAuthoredPayloads()):
            return np.eye(4), units
        for arc in Usd.PrimCompositionQuery(prim).GetCompositionArcs():
            if arc.GetArcType() not in (Pcp.ArcTypeReference,
                                        Pcp.ArcTypePayload):
                continue
            if arc.IsAncestral():  # introduced above this prim: its correction is already applied
                continue
            layer = arc.GetTargetNode().layerStack.identifier.rootLayer
            mpu, up = _layer_units(layer)
            new = (mpu or units[0], up or units[1])
            if new == units:
                return np.eye(4), units
            if not self.correct_layer_units:
                self.builder.warn(f"{Path(layer.realPath).name} is authored in metersPerUnit="
                                  f"{new[0]}, upAxis={new[1]} but referenced into "
                                  f"metersPerUnit={units[0]}, upAxis={units[1]}; not rescaled, "
                                  "as in USD")
                return np.eye(4), units
            return _units_matrix(new[0], new[1], units[0], units[1]), new
        return np.eye(4), units

    # ---- PointInstancer ----------------------------------------------------------------------
    def _point_instancer(self, prim: Usd.Prim, matrix: np.ndarray, sink: dict, depth: int):
        pi = UsdGeom.PointInstancer(prim)
        where = str(prim.GetPath())
        targets = pi.GetPrototypesRel().GetTargets()
        proto_indices = np.asarray(pi.GetProtoIndicesAttr().Get(self.time) or [], dtype=np.int64)
        if len(proto_indices) * len(matrix) + self.placed > self.limits.max_instances:
            raise LimitExceeded(f"instance count (at {where})",
                                len(proto_indices) * len(matrix) + self.placed,
                                self.limits.max_instances)
        if len(proto_indices) == 0:
            return
        if proto_indices.min() < 0 or proto_indices.max() >= len(targets):
            raise InvalidGeometry(f"{where}: protoIndices reach {int(proto_indices.max())} but "
                                  f"there are {len(targets)} prototypes; the file is corrupt")
        xforms = pi.ComputeInstanceTransformsAtTime(
            self.time, self.time, UsdGeom.PointInstancer.ExcludeProtoXform,
            UsdGeom.PointInstancer.IgnoreMask)
        xforms = np.array([np.array(m) for m in xforms], dtype=np.float64).reshape(-1, 4, 4)
        if len(xforms) != len(proto_indices):
            self.builder.warn(f"{where}: positions and protoIndices differ in length; skipped")
            return
        xforms = xforms.transpose(0, 2, 1)
        mask = np.asarray(pi.ComputeMaskAtTime(self.time), dtype=bool)
        visible = mask if mask.size == len(proto_indices) else np.ones(len(proto_indices), bool)
        for j, target in enumerate(targets):
            chosen = xforms[(proto_indices == j) & visible]
            proto_prim = self.stage.GetPrimAtPath(target)
            if len(chosen) == 0 or not proto_prim:
                continue
            parts = self._parts(proto_prim, [proto_prim], self.units, depth)
            inst = (matrix[:, None] @ chosen[None]).reshape(-1, 4, 4)
            for proto, rel in parts:
                self._place(sink, proto, (inst[:, None] @ rel[None]).reshape(-1, 4, 4), where)

    # ---- geometry ----------------------------------------------------------------------------
    def _prototype(self, prim: Usd.Prim, type_name: str) -> int | None:
        gprim = UsdGeom.Gprim(prim)
        double = bool(gprim.GetDoubleSidedAttr().Get())
        if type_name in _GPRIMS:
            return self._gprim(prim, type_name, double)
        key = ("mesh", str(prim.GetPath()))  # a prim in a prototype is keyed by its prototype path
        if key not in self.proto_cache:
            self.proto_cache[key] = self._mesh(prim, double)
        return self.proto_cache[key]

    def _gprim(self, prim: Usd.Prim, type_name: str, double: bool) -> int | None:
        def get(name, fallback):
            attr = prim.GetAttribute(name)
            value = attr.Get(self.time) if attr else None
            return fallback if value is None else value

        params = {"size": float(get("size", 2.0)), "radius": float(get("radius", 1.0)),
                  "height": float(get("height", 2.0)), "axis": str(get("axis", "Z")),
                  "width": float(get("width", 2.0)), "length": float(get("length", 2.0))}
        # Finite as the float32 vertices they become (NaN fails the comparison too).
        if not all(abs(v) <= F32_MAX for v in params.values() if isinstance(v, float)):
            self.builder.warn(f"{prim.GetPath()}: non-finite {type_name} parameters (NaN, "
                              "infinite or past the 32-bit float range), skipped")
            return None
        material = self._constant_material(prim, double)
        key = (type_name, tuple(sorted(params.items())), material)
        if key not in self.proto_cache:
            positions, indices = gprim_mesh(type_name, **params)
            self.proto_cache[key] = self.builder.add_prototype(
                positions, indices, np.full(len(indices), material, np.uint32),
                f"{type_name}({', '.join(f'{k}={v}' for k, v in params.items())})")
        return self.proto_cache[key]

    def _mesh(self, prim: Usd.Prim, double: bool) -> int | None:
        mesh = UsdGeom.Mesh(prim)
        name = str(prim.GetPath())
        counts = mesh.GetFaceVertexCountsAttr().Get(self.time)
        flat = mesh.GetFaceVertexIndicesAttr().Get(self.time)
        points = mesh.GetPointsAttr().Get(self.time)
        if not counts or not flat or not points:
            self.builder.warn(f"{name}: mesh without points or faces, skipped")
            return None
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            self.builder.warn(f"{name}: points are not an array of 3-vectors "
                              f"({mesh.GetPointsAttr().GetTypeName()}), skipped")
            return None
        counts = np.asarray(counts, dtype=np.int64)
        self.builder.check_prototype_budget(int(np.maximum(counts - 2, 0).sum()), name)
        tris, face = fan_triangulate(counts, np.asarray(flat, dtype=np.int64), name,
                                     self.builder.warn)
        if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
            tris = tris[:, [0, 2, 1]]
        if mesh.GetSubdivisionSchemeAttr().Get() != UsdGeom.Tokens.none:
            self.subdiv += 1
        materials = self._face_materials(prim, double, len(counts), counts, tris, face,
                                         len(points))
        return self.builder.add_prototype(points, tris, materials, name)

    # ---- materials ---------------------------------------------------------------------------
    def _bound_color(self, prim: Usd.Prim):
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        if not material:
            return None, ""
        shader = material.ComputeSurfaceSource()[0]
        if not shader:
            return None, str(material.GetPath())
        color = shader.GetInput("diffuseColor")
        value = color.Get(self.time) if color else None
        if value is None and color and color.HasConnectedSource():
            self.builder.warn("textured diffuseColor rendered with displayColor (no textures)")
        return (tuple(value) if value is not None else None), str(material.GetPath())

    def _display_colors(self, prim: Usd.Prim):
        primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if not primvar or not primvar.HasValue():
            return None, None
        values = primvar.ComputeFlattened(self.time)
        if values is None or len(values) == 0:
            return None, None
        return np.asarray(values, dtype=np.float64).reshape(-1, 3), primvar.GetInterpolation()

    def _constant_material(self, prim: Usd.Prim, double: bool) -> int:
        color, name = self._bound_color(prim)
        if color is None:
            colors, _ = self._display_colors(prim)
            color = tuple(colors[0]) if colors is not None else DEFAULT_COLOR
            name = name or ("displayColor" if colors is not None else "default")
        return self.builder.material(color, double, name)

    def _face_materials(self, prim, double, face_count, counts, tris, face, vertex_count):
        base = self._constant_material(prim, double)
        per_face = np.full(face_count, base, dtype=np.uint32)
        bound, _ = self._bound_color(prim)
        if bound is None:
            colors, interp = self._display_colors(prim)
            per_tri_colors = None
            if colors is not None and len(colors) > 1:
                if interp == UsdGeom.Tokens.uniform and len(colors) == face_count:
                    per_tri_colors = colors[face]
                elif interp == UsdGeom.Tokens.vertex and len(colors) == vertex_count:
                    per_tri_colors = colors[tris].mean(axis=1)
                elif interp == UsdGeom.Tokens.faceVarying and len(colors) == counts.sum():
                    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
                    per_tri_colors = colors[starts[face]]
            if per_tri_colors is not None:
                quant = np.round(np.clip(per_tri_colors, 0, 1) * 255).astype(np.int64)
                keys, inverse = np.unique(quant, axis=0, return_inverse=True)
                ids = np.array([self.builder.material(k / 255.0, double, "displayColor")
                                for k in keys], dtype=np.uint32)
                return ids[inverse.reshape(-1)]
        for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
            color, name = self._bound_color(subset.GetPrim())
            if color is None:
                continue
            faces = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], dtype=np.int64)
            faces = faces[(faces >= 0) & (faces < face_count)]
            per_face[faces] = self.builder.material(color, double, name)
        return per_face[face]

    # ---- cameras -----------------------------------------------------------------------------
    def _cameras(self) -> None:
        tcps = self.stage.GetTimeCodesPerSecond() or 24.0
        for prim in self.stage.Traverse():
            if not prim.IsA(UsdGeom.Camera):
                continue
            cam = UsdGeom.Camera(prim)
            times = self._camera_times(prim)
            if len(times) > self.limits.max_camera_frames:
                raise LimitExceeded(f"camera {prim.GetPath()} frames", len(times),
                                    self.limits.max_camera_frames)
            frames = []
            for t in times:
                code = Usd.TimeCode(t) if t is not None else self.time
                world = self.root_matrix @ _matrix(cam.ComputeLocalToWorldTransform(code))
                gf = cam.GetCamera(code)
                fov = gf.GetFieldOfView(Gf.Camera.FOVVertical)
                near, far = gf.clippingRange.min, gf.clippingRange.max
                if gf.projection != Gf.Camera.Perspective:
                    self.builder.warn(f"camera {prim.GetPath()}: orthographic, skipped")
                    break
                if not (0 < fov < 180 and camera_orientable(world)):
                    self.builder.warn(f"camera {prim.GetPath()}: invalid at time {t}, skipped")
                    break
                frames.append(camera_frame(world, fov, near * self.units[0],
                                           far * self.units[0]))
            else:
                first = int(round(times[0])) if times[0] is not None else 0  # noqa: RUF046 (times may be numpy floats)
                self.builder.add_camera(str(prim.GetPath()), camera_path(frames, tcps, first))

    def _camera_times(self, prim: Usd.Prim) -> list:
        """Every time code of the stage when the camera or an ancestor moves, else one sample."""
        attrs = []
        at = prim
        while at and not at.IsPseudoRoot():
            if at.IsA(UsdGeom.Xformable):
                attrs += [op.GetAttr() for op in UsdGeom.Xformable(at).GetOrderedXformOps()]
            at = at.GetParent()
        attrs += [prim.GetAttribute(n) for n in ("focalLength", "verticalAperture",
                                                 "horizontalAperture", "clippingRange")]
        samples = sorted({t for a in attrs if a for t in a.GetTimeSamples()})
        if len(samples) < 2:
            return [None]
        if self.stage.HasAuthoredTimeCodeRange():
            start, end = self.stage.GetStartTimeCode(), self.stage.GetEndTimeCode()
        else:
            start, end = samples[0], samples[-1]
        return [float(t) for t in np.arange(math.floor(start), math.ceil(end) + 1)]
