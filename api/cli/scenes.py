"""`hiviz inspect SCENE [--json]` and `hiviz ingest BUNDLE -o scene.pack`.

inspect reads any scene spec `hiviz render` takes (glTF, USD, .zip, .pack, office:N, .npz); a
.pack is inspected from its header alone. ingest parses an untrusted bundle in the sandbox,
builds the core's octrees once and writes the memory-mappable pack. Refusals exit with status 2
and the reason on stderr.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape

from api.cli.scene_files import ROOT_OPTION, root_hint

console = Console(stderr=True, soft_wrap=True)  # messages name paths: never broken mid-line
out = Console()


def _fail(message: str) -> None:
    console.print(f"[red]error:[/red] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _summary_of(spec: str, root: Path | None = None) -> dict[str, Any]:
    from renderer.ingest import IngestError, scene_summary
    from renderer.pack import PackFormatError, read_pack_header

    if spec.lower().endswith(".pack"):
        try:
            header = read_pack_header(spec)
        except (PackFormatError, OSError) as exc:
            _fail(str(exc))
        counts = header["counts"]
        cameras = {name: {"frames": p.get("frames"), "fps": p.get("fps"),
                          "count": len(p.get("cameras", p.get("keys", [])))}
                   for name, p in header["cameras"].items()}
        bounds = header.get("bounds")
        return {"name": header["name"], "triangles": counts["triangles"],
                "stored_triangles": counts["stored_triangles"], "prototypes": counts["prototypes"],
                "instances": counts["instances"], "materials": counts["materials"],
                "bounds": bounds, "cameras": cameras, "warnings": header["warnings"],
                "pack": {"format_version": header["format_version"],
                         "octrees": header.get("has_octrees", False),
                         "source": header.get("source")}}
    from renderer.scenes import load_scene_spec

    try:
        return scene_summary(load_scene_spec(spec, root=root))
    except (IngestError, ValueError) as exc:
        _fail(str(exc) + root_hint(exc))


def inspect(scene: Annotated[str, typer.Argument(help="scene file, .pack, or office:N")],
            as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
            root: Annotated[Path | None, ROOT_OPTION] = None) -> None:
    """Triangles, prototypes, instances, materials, bounds, cameras and warnings of a scene."""
    summary = _summary_of(scene, root)
    if as_json:
        out.print_json(json.dumps(summary))
        return
    out.print(f"[bold]{summary['name'] or scene}[/bold]")
    out.print(f"  triangles   {summary['triangles']:,} rendered, "
              f"{summary['stored_triangles']:,} stored")
    out.print(f"  prototypes  {summary['prototypes']:,}")
    out.print(f"  instances   {summary['instances']:,}")
    out.print(f"  materials   {summary['materials']:,}")
    if summary.get("bounds") is not None:
        lo, hi = summary["bounds"]
        out.print(f"  bounds      [{', '.join(f'{v:.4g}' for v in lo)}] .. "
                  f"[{', '.join(f'{v:.4g}' for v in hi)}] m")
    for name, cam in summary["cameras"].items():
        frames = cam["frames"]
        out.print(f"  camera      {name}: frames {frames[0]}-{frames[1]} at {cam['fps']:g} fps"
                  if frames else f"  camera      {name}")
    for warning in summary["warnings"]:
        out.print(f"  [yellow]warning[/yellow]     {escape(warning)}", highlight=False,
                  soft_wrap=True)


def ingest(bundle: Annotated[Path, typer.Argument(help=".glb .gltf .usd* .zip bundle")],
           output: Annotated[Path, typer.Option("-o", "--output", help="scene pack to write")],
           fps: Annotated[float, typer.Option(help="fps to sample glTF camera animations")] = 24.0,
           as_json: Annotated[bool, typer.Option("--json", help="print the summary as JSON")]
           = False,
           root: Annotated[Path | None, ROOT_OPTION] = None) -> None:
    """Parse an (untrusted) bundle in a sandbox, build its octrees, write a scene pack."""
    from renderer.ingest import IngestError, ingest_bundle

    # Checked before parsing: the pack is written last, and a failed write left its temp file.
    if output.is_dir():
        _fail(f"{output} is a folder; give the scene pack's file name, e.g. "
              f"{output / (bundle.stem + '.pack')}")
    if not output.parent.is_dir():
        _fail(f"cannot write {output}: the folder {output.parent} does not exist")
    try:
        summary = ingest_bundle(bundle, output, fps=fps, **({} if root is None else {"root": root}))
    except IngestError as exc:
        _fail(f"{exc} [{exc.code}]{root_hint(exc)}")
    except OSError as exc:  # writing the pack (permissions, a full disk)
        _fail(f"cannot write {output}: {exc.strerror or exc}")
    if as_json:
        out.print_json(json.dumps(summary, default=str))
        return
    out.print(f"wrote {output} ({summary['pack_bytes']:,} bytes): {summary['triangles']:,} "
              f"triangles, {summary['instances']:,} instances, {summary['prototypes']:,} "
              f"prototypes, {len(summary['cameras'])} camera(s), {len(summary['warnings'])} "
              f"warning(s); parse {summary['parse_seconds']} s, octrees "
              f"{summary['build_seconds']} s")


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
    app.command("ingest")(ingest)
