"""One frame's camera: position, orientation, lens and resolution (DESIGN.md "Conventions").

The camera looks down its local -Z with +Y up; `rotation` maps camera axes to world axes (its
columns are the camera's right, up and backward directions in world space).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    position: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...]  # 3x3, world-from-camera, row-major
    fov_y: float  # vertical field of view in degrees, in (0, 180)
    near: float
    far: float
    width: int  # full-frame resolution in pixels
    height: int

    @staticmethod
    def look_at(position, target, up=(0.0, 1.0, 0.0), *, fov_y: float = 50.0, near: float = 0.1,
                far: float = 1000.0, width: int = 512, height: int = 512) -> Camera:
        eye = np.asarray(position, dtype=np.float64)
        back = eye - np.asarray(target, dtype=np.float64)
        n = np.linalg.norm(back)
        if n == 0:
            raise ValueError("camera target equals its position")
        back /= n
        right = np.cross(np.asarray(up, dtype=np.float64), back)
        if np.linalg.norm(right) < 1e-12:  # looking along `up`: pick any perpendicular
            right = np.cross([1.0, 0.0, 0.0] if abs(back[0]) < 0.9 else [0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        true_up = np.cross(back, right)
        rot = np.stack([right, true_up, back], axis=1)
        return Camera(tuple(eye.tolist()), tuple(map(tuple, rot.tolist())), float(fov_y),
                      float(near), float(far), int(width), int(height))

    def with_size(self, width: int, height: int) -> Camera:
        return Camera(self.position, self.rotation, self.fov_y, self.near, self.far, width, height)

    def to_core(self):
        """The core's camera (cached: every window of a frame shares one)."""
        return _core_camera(self)


@functools.lru_cache(maxsize=256)
def _core_camera(camera: Camera):
    from renderer import _core

    self = camera
    return _core.Camera(
            position=np.asarray(self.position, dtype=np.float64),
            rotation=np.asarray(self.rotation, dtype=np.float64).reshape(3, 3),
            fov_y=float(self.fov_y), near=float(self.near), far=float(self.far),
            width=int(self.width), height=int(self.height),
        )
