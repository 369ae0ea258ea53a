# syntax=docker/dockerfile:1.7
# hiviz images. Build from the repository root (the context must hold pyproject.toml):
#   docker build -f deploy/docker/Dockerfile --target worker -t hiviz-worker .
#   docker build -f deploy/docker/Dockerfile --target api    -t hiviz-api .
# Stage `build` compiles the C++ core into a wheel with scikit-build-core and collects wheels of
# every dependency; stage `runtime` installs them from that folder only (no compiler, no network)
# and runs as an unprivileged user. `api` and `worker` differ only in what they start.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${PYTHON_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends g++ cmake ninja-build \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Only what the wheel is made of (see .dockerignore): editing tests or docs keeps this cache.
COPY pyproject.toml CMakeLists.txt README.md constraints.txt ./
COPY renderer ./renderer
COPY worker ./worker
COPY api ./api
# `pip wheel .` builds hiviz itself through its build backend (scikit-build-core + nanobind, in
# an isolated build environment) and downloads wheels of all its dependencies next to it, at
# the versions the tests passed with (constraints.txt, as `make build` installs them).
RUN --mount=type=cache,target=/root/.cache/pip \
    PIP_CONSTRAINT=/src/constraints.txt pip wheel --wheel-dir /wheels . \
 && ls /wheels/hiviz-*.whl

FROM ${PYTHON_IMAGE} AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    HIVIZ_STORAGE_URL=file:///data \
    HIVIZ_CACHE_DIR=/cache
# A fixed uid, so volumes and Kubernetes' runAsUser/fsGroup can name it.
RUN groupadd --gid 10001 hiviz \
 && useradd --uid 10001 --gid 10001 --create-home --home-dir /home/hiviz --shell /usr/sbin/nologin hiviz \
 && mkdir -p /data /cache \
 && chown hiviz:hiviz /data /cache
# The wheels are bind-mounted from the build stage: they never become a layer of this image.
RUN --mount=type=bind,from=build,source=/wheels,target=/wheels \
    pip install --no-index --find-links /wheels hiviz \
 && python -c "import renderer._core, worker.workerproc"
USER 10001:10001
WORKDIR /home/hiviz
VOLUME ["/data", "/cache"]

FROM runtime AS worker
# rq's warm shutdown: the current task is handed back at its next frame boundary, frames already
# rendered are kept; the process is PID 1 (exec form), so it receives the signal itself.
STOPSIGNAL SIGTERM
CMD ["hiviz", "worker"]

FROM runtime AS api
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=4s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3).status != 200)"]
# h11 with caps on a request's head in bytes (httptools has none: 256 MiB of headers were
# accepted) and in time (HIVIZ_REQUEST_HEAD_TIMEOUT: api/app/http_protocol.py), as `hiviz serve`.
# A stopping API gives its requests 25 s (uploads in flight during a rollout), within the pod's
# 40 s grace after its 5 s preStop and compose's 30 s stop_grace_period, then closes what is
# left: event streams never end on their own (they reconnect).
CMD ["uvicorn", "--factory", "api.app:create_app", "--host", "0.0.0.0", "--port", "8000", "--proxy-headers", \
     "--http", "api.app.http_protocol:H11HeadTimeoutProtocol", "--h11-max-incomplete-event-size", "65536", \
     "--timeout-graceful-shutdown", "25"]
