"""A tiny scene and camera path on disk, and a way to run the real `hiviz` command."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HIVIZ = Path(sys.executable).with_name("hiviz")


def quad(x0, y0, x1, y1, z):
    return [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]


@pytest.fixture(scope="session")
def scene_npz(tmp_path_factory) -> Path:
    """Two overlapping squares facing +Z at different depths and a triangle in front of both."""
    positions = np.array(
        quad(-1, -1, 1, 1, 0)
        + quad(-0.5, -0.5, 1.5, 1.5, -1)
        + [[-1.2, -0.2, 0.5], [0.2, -0.2, 0.5], [-0.5, 0.9, 0.5]],
        dtype=np.float32,
    )
    indices = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10]], dtype=np.uint32)
    path = tmp_path_factory.mktemp("scene") / "squares.npz"
    np.savez(path, positions=positions, indices=indices)
    return path


@pytest.fixture(scope="session")
def camera_json(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("camera") / "camera.json"
    path.write_text(
        json.dumps(
            {
                "version": 1,
                "fps": 24,
                "frames": [0, 2],
                "interpolation": "catmull-rom",
                "keys": [
                    {
                        "time": 0,
                        "position": [0.3, 0.2, 4],
                        "look_at": [0, 0, 0],
                        "fov_y": 45,
                        "near": 0.1,
                        "far": 50,
                    },
                    {
                        "time": 1 / 24,
                        "position": [0.6, 0.1, 4],
                        "look_at": [0, 0, 0],
                        "fov_y": 45,
                        "near": 0.1,
                        "far": 50,
                    },
                    {
                        "time": 2 / 24,
                        "position": [0.9, 0.0, 3.8],
                        "look_at": [0.1, 0, 0],
                        "fov_y": 45,
                        "near": 0.1,
                        "far": 50,
                    },
                ],
            }
        )
    )
    return path


def _hiviz(*args, check=True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [str(HIVIZ), *map(str, args)], capture_output=True, text=True, timeout=120, check=False
    )
    if check and result.returncode != 0:
        raise AssertionError(
            f"hiviz {' '.join(map(str, args))} exited {result.returncode}:\n"
            f"{result.stdout}\n{result.stderr}"
        )
    return result


@pytest.fixture(scope="session")
def hiviz():
    """Run the installed `hiviz` command; fail with its output unless check=False."""
    return _hiviz
