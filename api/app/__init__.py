"""The hiviz REST API and dashboard (FastAPI).

`create_app(settings)` builds an app; `api.app:app` (what `hiviz up` and `uvicorn api.app:app`
load) is one built from the environment on first access. Importing this package loads neither
FastAPI nor the compiled core, so the report figures live in `worker.report.figures`.
"""

from __future__ import annotations

from typing import Any

__all__ = ["app", "create_app"]


def create_app(settings: Any = None):
    from api.app.main import create_app as factory

    return factory(settings)


_app = None


def __getattr__(name: str):
    global _app
    if name == "app":
        if _app is None:
            _app = create_app()
        return _app
    raise AttributeError(name)
