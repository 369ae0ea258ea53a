"""The part of the glTF 2.0 JSON that hiviz reads, as pydantic models (unknown fields allowed).

Validation errors become `MalformedFile` naming the JSON path (`meshes[0].primitives[0].mode`).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from renderer.ingest.errors import MalformedFile

Index = int  # checked against the referenced list where it is used
ComponentType = Literal[5120, 5121, 5122, 5123, 5125, 5126]
AccessorType = Literal["SCALAR", "VEC2", "VEC3", "VEC4", "MAT2", "MAT3", "MAT4"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow")


class Buffer(_Model):
    uri: str | None = None
    byteLength: int = Field(ge=0)


class BufferView(_Model):
    buffer: Index = Field(ge=0)
    byteOffset: int = Field(0, ge=0)
    byteLength: int = Field(ge=1)
    byteStride: int | None = Field(None, ge=4, le=252)


class SparseIndices(_Model):
    bufferView: Index = Field(ge=0)
    byteOffset: int = Field(0, ge=0)
    componentType: Literal[5121, 5123, 5125]


class SparseValues(_Model):
    bufferView: Index = Field(ge=0)
    byteOffset: int = Field(0, ge=0)


class Sparse(_Model):
    count: int = Field(ge=1)
    indices: SparseIndices
    values: SparseValues


class Accessor(_Model):
    bufferView: Index | None = Field(None, ge=0)
    byteOffset: int = Field(0, ge=0)
    componentType: ComponentType
    normalized: bool = False
    count: int = Field(ge=1)
    type: AccessorType
    sparse: Sparse | None = None


class Primitive(_Model):
    attributes: dict[str, Index]
    indices: Index | None = Field(None, ge=0)
    material: Index | None = Field(None, ge=0)
    mode: int = Field(4, ge=0, le=6)
    targets: list[dict] | None = None


class Mesh(_Model):
    primitives: list[Primitive] = Field(min_length=1)
    name: str = ""


class Node(_Model):
    children: list[Index] = []
    mesh: Index | None = Field(None, ge=0)
    camera: Index | None = Field(None, ge=0)
    skin: Index | None = None
    matrix: list[float] | None = Field(None, min_length=16, max_length=16)
    translation: list[float] = Field([0.0, 0.0, 0.0], min_length=3, max_length=3)
    rotation: list[float] = Field([0.0, 0.0, 0.0, 1.0], min_length=4, max_length=4)
    scale: list[float] = Field([1.0, 1.0, 1.0], min_length=3, max_length=3)
    name: str = ""
    extensions: dict = {}


class Perspective(_Model):
    yfov: float = Field(gt=0)
    aspectRatio: float | None = Field(None, gt=0)
    znear: float = Field(gt=0)
    zfar: float | None = Field(None, gt=0)


class Camera(_Model):
    type: str
    perspective: Perspective | None = None
    name: str = ""


class Pbr(_Model):
    baseColorFactor: list[float] = Field([1.0, 1.0, 1.0, 1.0], min_length=4, max_length=4)


class Material(_Model):
    pbrMetallicRoughness: Pbr = Pbr()
    doubleSided: bool = False
    name: str = ""


class Target(_Model):
    node: Index | None = Field(None, ge=0)
    path: str


class Channel(_Model):
    sampler: Index = Field(ge=0)
    target: Target


class AnimationSampler(_Model):
    input: Index = Field(ge=0)
    output: Index = Field(ge=0)
    interpolation: Literal["LINEAR", "STEP", "CUBICSPLINE"] = "LINEAR"


class Animation(_Model):
    channels: list[Channel] = []
    samplers: list[AnimationSampler] = []
    name: str = ""


class SceneDef(_Model):
    nodes: list[Index] = []


class Gltf(_Model):
    asset: dict
    scene: Index | None = Field(None, ge=0)
    scenes: list[SceneDef] = []
    nodes: list[Node] = []
    meshes: list[Mesh] = []
    accessors: list[Accessor] = []
    bufferViews: list[BufferView] = []
    buffers: list[Buffer] = []
    materials: list[Material] = []
    cameras: list[Camera] = []
    animations: list[Animation] = []
    extensionsRequired: list[str] = []
    images: list[dict] = []


def parse_gltf_json(document: object, name: str) -> Gltf:
    try:
        return Gltf.model_validate(document)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"])
        raise MalformedFile(f"{name}: glTF field {where.lstrip('.') or '(root)'}: {first['msg']}"
                            f" ({exc.error_count()} problem(s)); re-export the file") from None
