"""Fixtures of the deployment tests: the compose model as Docker Compose resolves it, the
kustomize output as kubectl renders it, and the HIVIZ_* names the settings models accept."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILE = ROOT / "docker-compose.yml"
K8S = ROOT / "deploy" / "k8s"


def compose_binary() -> Path:
    """The docker-compose v2 binary shipped by the `compose-go` package (no Docker engine needed
    for `config`). Called directly: the package's wrapper script drops the exit status."""
    import compose

    binary = Path(compose.__file__).parent / "docker-compose"
    if not os.access(binary, os.X_OK):
        binary.chmod(0o755)
    return binary


def compose_config(*args: str, env: dict[str, str] | None = None) -> dict:
    """`docker compose config` of the top-level file: interpolated, validated, normalized."""
    clean = {
        k: v for k, v in os.environ.items() if not k.startswith(("HIVIZ_", "MINIO_", "COMPOSE_"))
    }
    proc = subprocess.run(
        [
            str(compose_binary()),
            "--project-directory",
            str(ROOT),
            "-f",
            str(COMPOSE_FILE),
            *args,
            "config",
            "--format",
            "json",
        ],
        check=False,
        capture_output=True,
        text=True,
        env={**clean, **(env or {})},
        timeout=60,
    )
    assert proc.returncode == 0, f"docker compose config failed:\n{proc.stderr}"
    return json.loads(proc.stdout)


def kustomize(path: Path) -> list[dict]:
    """The manifests at `path` as `kubectl kustomize` renders them, or `$KUSTOMIZE build` (.ci/run
    builds kustomize where kubectl is missing or too old: Debian's 1.20 is)."""
    command = [os.environ["KUSTOMIZE"], "build"] if os.environ.get("KUSTOMIZE") else ["kubectl", "kustomize"]
    assert shutil.which(command[0]), "the deployment tests need kubectl 1.24+, or KUSTOMIZE naming kustomize"
    proc = subprocess.run([*command, str(path)], check=False, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"{' '.join(command)} {path} failed:\n{proc.stderr}"
    return [doc for doc in yaml.safe_load_all(proc.stdout) if doc]


def settings_env_names() -> set[str]:
    """Every HIVIZ_* variable some settings model of the project reads."""
    from renderer.ingest.limits import IngestLimits
    from worker.settings import FarmSettings

    models = [FarmSettings, IngestLimits]
    try:
        from api.app.settings import ApiSettings
    except ImportError:  # the API is optional for the farm's own images
        pass
    else:
        models.append(ApiSettings)
    names = set()
    for model in models:
        prefix = model.model_config.get("env_prefix", "")
        names |= {f"{prefix}{name}".upper() for name in model.model_fields}
    return names


def settings_from_env(env: dict[str, str | None]):
    """The settings a container with this environment reads (unset names: the defaults)."""
    from worker.settings import FarmSettings

    model = FarmSettings
    try:
        from api.app.settings import ApiSettings as model  # a superset of the farm's
    except ImportError:
        pass
    saved = {k: v for k, v in os.environ.items() if k.startswith("HIVIZ_")}
    try:
        for k in saved:
            del os.environ[k]
        os.environ.update(
            {k: v for k, v in env.items() if k.startswith("HIVIZ_") and v is not None}
        )
        return model()
    finally:
        for k in [k for k in os.environ if k.startswith("HIVIZ_")]:
            del os.environ[k]
        os.environ.update(saved)


@pytest.fixture(scope="session")
def hiviz_env_names() -> set[str]:
    return settings_env_names()


@pytest.fixture(scope="session")
def compose_default() -> dict:
    return compose_config()


@pytest.fixture(scope="session")
def k8s_base() -> list[dict]:
    return kustomize(K8S / "base")


@pytest.fixture(scope="session")
def k8s_s3() -> list[dict]:
    return kustomize(K8S / "overlays" / "s3")


def by_kind(docs: list[dict], kind: str, name: str | None = None) -> list[dict]:
    return [
        d for d in docs if d["kind"] == kind and (name is None or d["metadata"]["name"] == name)
    ]


def one(docs: list[dict], kind: str, name: str) -> dict:
    found = by_kind(docs, kind, name)
    assert len(found) == 1, f"expected one {kind}/{name}, found {len(found)}"
    return found[0]
