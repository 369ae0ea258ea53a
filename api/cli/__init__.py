"""The `hiviz` command. Each subcommand module registers its own commands on the one app."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, help="hiviz: hierarchical-visibility render farm")


def _register_all() -> None:
    import importlib

    for name in ("render", "scenes", "farm", "service"):
        importlib.import_module(f"api.cli.{name}").register(app)


def main() -> None:
    _register_all()
    app()
