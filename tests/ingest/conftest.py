"""Fixtures for ingest tests: the copied assets, a canary that reports any open, hostile files.

The canary: tests run as root here, so file permissions cannot stop a read, and the disk is
mounted `relatime`, so atime is not reliable either. Instead the canary is watched with Linux
inotify (IN_OPEN | IN_ACCESS) on its inode: the kernel reports every open or read of it by any
process (the sandbox child included), through any path or symlink. lstat/stat are not opens, so
the check is exactly "was the file opened", which is what "never read" needs.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import struct
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent.parent / "data" / "ingest"
IN_ACCESS, IN_OPEN = 0x001, 0x020
_libc = ctypes.CDLL(None, use_errno=True)


class Canary:
    """A file outside the bundle; `opened()` says whether anything opened or read it."""

    def __init__(self, path: Path, content: bytes):
        self.path = path
        path.write_bytes(content)
        self.fd = _libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        assert self.fd >= 0, ctypes.get_errno()
        wd = _libc.inotify_add_watch(self.fd, str(path).encode(), IN_OPEN | IN_ACCESS)
        assert wd >= 0, ctypes.get_errno()

    def opened(self) -> bool:
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return False
        masks = [struct.unpack_from("iIII", data, i)[1] for i in range(0, len(data), 16)
                 if len(data) - i >= 16]
        return any(m & (IN_OPEN | IN_ACCESS) for m in masks)

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def data() -> Path:
    return DATA


@pytest.fixture
def bundle_dir(tmp_path) -> Path:
    """An empty bundle folder; the canary lives next to it (in its parent)."""
    path = tmp_path / "bundle"
    path.mkdir()
    return path


@pytest.fixture
def canary(tmp_path):
    """A canary next to the bundle folder, with content that would load if it were read."""
    c = Canary(tmp_path / "canary.bin", b"\x00" * 4096)
    assert not c.opened()
    with open(c.path, "rb") as probe:  # prove the watch works before trusting a silence
        probe.read(1)
    assert c.opened()
    yield c
    c.close()


@pytest.fixture
def asset(tmp_path):
    """Copy an asset folder from tests/data/ingest into tmp (so tests can add files next to it)."""
    def copy(relative: str) -> Path:
        src = DATA / relative
        dest = tmp_path / "assets" / src.parent.name
        shutil.copytree(src.parent, dest, dirs_exist_ok=True)
        return dest / src.name
    return copy
