"""What the commands that read a user's scene file share: the `--root` option and its hint."""

from __future__ import annotations

import typer

ROOT_OPTION = typer.Option(
    "--root", file_okay=False, exists=True,
    help="folder a glTF or USD file's references may reach (default: the file's own folder), "
    "e.g. an asset library whose layers share ../_common/")


def root_hint(exc: BaseException) -> str:
    """For a reference refused as leaving the scene's folder: how to allow it from here."""
    from renderer.ingest.errors import UnsafeReference

    cause = exc if isinstance(exc, UnsafeReference) else exc.__cause__
    if isinstance(cause, UnsafeReference) and "outside the bundle" in str(cause):
        return "; or, for files of your own, give --root with a folder that holds them all"
    return ""

