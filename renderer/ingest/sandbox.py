"""Run a parse in a child process with a memory cap and a time limit.

Parsers of untrusted files can crash (usd-core segfaults on deeply nested layers), hang, or
allocate without bound. The child sets RLIMIT_DATA (private writable memory: heap and anonymous
maps, as a farm work horse is capped) and RLIMIT_CPU, parses, and writes the scene as a pack
file (no octrees) that the parent maps; only a small (code, message) tuple crosses the pipe.
The parent waits at most `time_seconds`, then kills the child. Whatever happens in the child,
the caller gets a `Scene` or a typed `IngestError`.

Children are forked from a forkserver that has already imported numpy, pxr and trimesh, so a
parse costs a fork rather than a fresh interpreter, and the caller's threads are never forked.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import signal
import tempfile
import traceback
from pathlib import Path
from typing import Any

from renderer.ingest.errors import (
    IngestError,
    ParserCrashed,
    ParserOutOfMemory,
    ParserTimeout,
    rebuild,
)
from renderer.ingest.limits import IngestLimits
from renderer.memory_cap import cap_private_memory

_PRELOAD = ["renderer.ingest.loaders"]
_context = None


def _get_context():
    global _context
    if _context is None:
        if "forkserver" in mp.get_all_start_methods():
            _context = mp.get_context("forkserver")
            _context.set_forkserver_preload(_PRELOAD)
            # Started now with one BLAS thread: OpenBLAS starts a thread per visible core, each
            # with private memory every parse child inherits (41 MiB a thread; over a GiB on a
            # 32-core host), and a parse needs none of them.
            saved = os.environ.get("OPENBLAS_NUM_THREADS")
            os.environ["OPENBLAS_NUM_THREADS"] = "1"
            try:
                from multiprocessing import forkserver

                forkserver.ensure_running()
            finally:
                if saved is None:
                    os.environ.pop("OPENBLAS_NUM_THREADS", None)
                else:
                    os.environ["OPENBLAS_NUM_THREADS"] = saved
        else:
            _context = mp.get_context("spawn")
    return _context


def parse_in_sandbox(path: str | os.PathLike, limits: IngestLimits, options: dict[str, Any]):
    """`loaders.parse_bundle(path, ...)` in a capped child; returns the Scene (mapped)."""
    from renderer.pack import open_pack

    ctx = _get_context()
    with tempfile.TemporaryDirectory(prefix="hiviz-ingest-") as work:
        out = Path(work) / "scene.pack"
        receiver, sender = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_child_main, daemon=True, name="hiviz-ingest",
                            args=(sender, str(path), work, str(out), limits.model_dump(), options))
        child.start()
        sender.close()
        try:
            message = _wait(receiver, child, limits.time_seconds)
        finally:
            receiver.close()
            if child.is_alive():
                child.kill()
            child.join()
        if message is None:
            raise _death(child.exitcode, Path(path).name, limits)
        if message[0] != "ok":
            raise rebuild(message[1], message[2])
        scene, _ = open_pack(out)  # the mapping outlives the file's name being deleted
        return scene


def _wait(receiver, child, seconds: float):
    if not receiver.poll(seconds):
        child.kill()
        raise ParserTimeout(f"parsing took longer than {seconds:g} s and was stopped; the file "
                            "may be hostile or too complex: simplify it or raise the time limit")
    try:
        return receiver.recv()
    except (EOFError, OSError):
        return None  # the child died before answering


def _death(exitcode: int | None, name: str, limits: IngestLimits) -> IngestError:
    if exitcode is not None and exitcode < 0:
        sig = signal.Signals(-exitcode)
        if sig == signal.SIGXCPU:
            return ParserTimeout(f"parsing {name} used more than its CPU time limit")
        hint = (" (likely out of memory under the "
                f"{limits.parser_memory_cap() / 2**30:.1f} GiB cap)") if sig == signal.SIGABRT else ""
        return ParserCrashed(f"the parser crashed on {name} with {sig.name}{hint}; the file is "
                             "malformed or hostile: re-export it from its authoring tool")
    return ParserCrashed(f"the parser exited (code {exitcode}) on {name} without a result")


def _child_main(sender, path: str, work: str, out: str, limits: dict, options: dict) -> None:
    limits_obj = IngestLimits(**limits)
    # Private memory past what the child inherits from the forkserver: an absolute cap would
    # count the preloaded libraries too.
    cap = limits_obj.parser_memory_cap()
    cap_private_memory(cap)
    cpu = int(limits_obj.time_seconds) + 2
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))
    try:
        from renderer.ingest.loaders import parse_bundle
        from renderer.pack import write_pack

        scene = parse_bundle(path, Path(work), limits_obj, **options)
        write_pack(scene, out)
        sender.send(("ok",))
    except IngestError as exc:
        sender.send(("error", exc.code, exc.message))
    except MemoryError:
        sender.send(("error", ParserOutOfMemory.code,
                     (f"parsing {Path(path).name} ran out of its "
                      f"{cap / 2**30:.1f} GiB memory cap; simplify the scene or raise the cap")))
    except RecursionError:
        sender.send(("error", "malformed", f"{Path(path).name} is nested too deeply to parse"))
    except Exception as exc:  # noqa: BLE001 (a parser bug on this input: report it, never crash the caller)
        last = traceback.extract_tb(exc.__traceback__)[-1]
        private = os.path.realpath(work) + os.sep  # (an OSError names the extracted files)
        text = str(exc).replace(private + "bundle" + os.sep, "").replace(private, "")
        sender.send(("error", "malformed",
                     (f"{Path(path).name} could not be parsed: {type(exc).__name__}: {text} "
                      f"(at {Path(last.filename).name}:{last.lineno})")))
    finally:
        sender.close()
