"""deploy/docker/Dockerfile and .dockerignore, read as Docker reads them (no engine runs here):
stages and targets, what reaches the build context, and the commands the images run."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from docker.utils.build import exclude_paths

from tests.deploy.conftest import ROOT

DOCKERFILE = ROOT / "deploy" / "docker" / "Dockerfile"
COMPILERS = re.compile(r"\b(g\+\+|gcc|clang|cmake|build-essential|ninja-build|make)\b")


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    text = re.sub(r"\\\n", " ", DOCKERFILE.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def stages() -> dict[str, dict]:
    found: dict[str, dict] = {}
    current = None
    for word, rest in instructions():
        if word == "FROM":
            m = re.fullmatch(r"(?:--\S+\s+)*(\S+)\s+AS\s+(\S+)", rest, re.IGNORECASE)
            assert m, f"every stage is named: FROM {rest}"
            current = found[m[2]] = {"from": m[1], "steps": []}
        elif current is not None:
            current["steps"].append((word, rest))
    return found


def steps(stage: dict, word: str) -> list[str]:
    return [rest for w, rest in stage["steps"] if w == word]


def exec_form(rest: str) -> list[str]:
    value = json.loads(rest)
    assert isinstance(value, list), f"exec form, so the process is PID 1 and gets SIGTERM: {rest}"
    return value


def test_stages_and_targets():
    s = stages()
    assert list(s) == ["build", "runtime", "worker", "api"]
    assert s["build"]["from"] == s["runtime"]["from"] == "${PYTHON_IMAGE}"
    assert s["worker"]["from"] == s["api"]["from"] == "runtime"


def test_build_stage_makes_the_wheel_with_the_projects_backend():
    build = stages()["build"]
    runs = " ".join(steps(build, "RUN"))
    assert COMPILERS.search(runs), "the build stage installs the C++ toolchain"
    wheel = re.search(r"pip wheel (.*?)(?:&&|$)", runs)
    assert wheel and shlex.split(wheel[1])[-1] == "."
    import tomllib

    backend = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]
    assert backend["build-backend"] == "scikit_build_core.build"


def test_runtime_is_slim_unprivileged_and_has_no_compiler():
    s = stages()
    assert "slim" in re.search(r"ARG PYTHON_IMAGE=(\S+)", DOCKERFILE.read_text())[1]
    for name in ("runtime", "worker", "api"):
        for run in steps(s[name], "RUN"):
            assert "apt-get install" not in run and not COMPILERS.search(run), run
    runtime_runs = " ".join(steps(s["runtime"], "RUN"))
    assert "--mount=type=bind,from=build" in runtime_runs
    assert "--no-index" in runtime_runs, "nothing is downloaded into the runtime image"
    users = steps(s["runtime"], "USER") + steps(s["worker"], "USER") + steps(s["api"], "USER")
    assert users and all(u.split(":")[0].isdigit() and u.split(":")[0] != "0" for u in users)


def test_targets_run_real_commands():
    s = stages()
    worker_cmd = exec_form(steps(s["worker"], "CMD")[-1])
    assert worker_cmd == ["hiviz", "worker"]
    help_out = subprocess.run(
        [str(Path(sys.executable).parent / "hiviz"), "worker", "--help"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert help_out.returncode == 0, help_out.stderr
    api_cmd = exec_form(steps(s["api"], "CMD")[-1])
    assert api_cmd[0] == "uvicorn" and "8000" in api_cmd
    # The same caps on a request's head as `hiviz serve` (bytes, and time: api/app/http_protocol.py).
    from api.cli.service import GRACEFUL_SHUTDOWN_S, HTTP_PROTOCOL, MAX_REQUEST_HEAD_BYTES

    assert api_cmd[api_cmd.index("--http") + 1] == HTTP_PROTOCOL
    assert api_cmd[api_cmd.index("--h11-max-incomplete-event-size") + 1] == str(MAX_REQUEST_HEAD_BYTES)
    # Requests get a while to end (uploads during a rollout), within the API pod's grace period.
    import yaml

    graceful = int(api_cmd[api_cmd.index("--timeout-graceful-shutdown") + 1])
    api_pod = next(d for d in yaml.safe_load_all((ROOT / "deploy" / "k8s" / "base" / "api.yaml").read_text())
                   if d and d["kind"] == "Deployment")
    pod = api_pod["spec"]["template"]["spec"]
    pre_stop = pod["containers"][0]["lifecycle"]["preStop"]["exec"]["command"]
    pre_stop_s = int(pre_stop[1]) if pre_stop[0] == "sleep" else 0
    # The pod's grace counts preStop's sleep too (it was 5 + 25 of 30 s: no margin).
    assert GRACEFUL_SHUTDOWN_S <= graceful and pre_stop_s + graceful + 5 <= pod["terminationGracePeriodSeconds"]
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    grace = compose["services"]["api"].get("stop_grace_period", "10s")  # Docker's default
    assert graceful < int(grace.removesuffix("s")), grace  # compose gave the API Docker's 10 s
    assert steps(s["api"], "EXPOSE") == ["8000"]


def test_build_context_holds_the_sources_and_nothing_else():
    patterns = [
        line.strip()
        for line in (ROOT / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    context = set(exclude_paths(str(ROOT), patterns, dockerfile="deploy/docker/Dockerfile"))
    needed = {"pyproject.toml", "CMakeLists.txt", "README.md"}
    for package in ("renderer", "worker", "api"):
        needed |= {
            p.relative_to(ROOT).as_posix()
            for p in (ROOT / package).rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".so")
        }
    assert needed <= context, sorted(needed - context)[:10]
    unwanted = [p for p in context if p.split("/")[0] in (".venv", "build", "tests", "out", ".git")]
    assert not unwanted, unwanted[:10]
    for src in re.findall(r"^COPY (?!--from)(.+)$", DOCKERFILE.read_text(), re.MULTILINE):
        for path in src.split()[:-1]:
            assert path in context or any(c.startswith(path + "/") for c in context), path


class _Readyz(BaseHTTPRequestHandler):
    status = 200

    def do_GET(self):
        self.send_response(self.status if self.path == "/readyz" else 404)
        self.end_headers()

    def log_message(self, *args):
        pass


@pytest.mark.parametrize("status, healthy", [(200, True), (503, False)])
def test_api_healthcheck_command_reads_readyz(status, healthy, compose_default):
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Readyz)
    _Readyz.status = status
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        healthcheck = steps(stages()["api"], "HEALTHCHECK")[-1]
        image_check = exec_form(healthcheck.split(" CMD ", 1)[1])
        compose_check = compose_default["services"]["api"]["healthcheck"]["test"][1:]
        for command in (image_check, compose_check):
            assert command[0] == "python"
            code = command[-1].replace(":8000/", f":{server.server_port}/")
            proc = subprocess.run(
                [sys.executable, *command[1:-1], code],
                check=False,
                capture_output=True,
                timeout=30,
            )
            assert (proc.returncode == 0) is healthy
    finally:
        server.shutdown()
