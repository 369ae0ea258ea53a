# hiviz farm on one Docker host: Redis, the API and N workers sharing one results volume.
#
#   docker compose up -d --build                 # results on the named volume `results` (file://)
#   docker compose up -d --scale worker=8        # more workers; each renders one task at a time
#   docker compose --profile minio up -d         # plus a MinIO server for s3:// results
#
# Configuration is only through HIVIZ_* variables (pydantic-settings in the containers), taken
# from the shell or an .env file next to this one; README.md ("Running a farm", "Settings") says
# what each does.
# Every setting is listed (tests/deploy checks it): one without a value is passed through when
# set and otherwise left to the farm's default. (HIVIZ_HOST, _PORT and _NO_AUTH are not: the API
# image binds 0.0.0.0:8000, and single-user mode is for loopback only.) No secret has a default:
# S3 credentials come only from HIVIZ_STORAGE_OPTIONS, and MinIO's root login only from MINIO_ROOT_USER / MINIO_ROOT_PASSWORD (MinIO refuses to start
# without them). Redis has no published port: only the farm's own containers reach it.

x-hiviz-env: &hiviz-env
  HIVIZ_REDIS_URL: redis://redis:6379/0
  HIVIZ_STORAGE_URL: ${HIVIZ_STORAGE_URL:-file:///data}
  HIVIZ_STORAGE_OPTIONS:
  HIVIZ_CACHE_DIR: /cache
  HIVIZ_CACHE_MAX_BYTES:
  HIVIZ_HEARTBEAT_INTERVAL:
  HIVIZ_HEARTBEAT_TTL:
  HIVIZ_REAPER_INTERVAL:
  HIVIZ_RECONCILE_INTERVAL:
  HIVIZ_HORSE_NICE:
  HIVIZ_TASK_TIMEOUT:
  # Under the worker's memory limit (3g, below) with room for the worker itself, so a task
  # past it fails with that reason instead of the kernel killing the whole container.
  HIVIZ_TASK_MEMORY_MB: ${HIVIZ_TASK_MEMORY_MB:-2048}
  HIVIZ_PLAN_WORKERS:
  HIVIZ_REDIS_START_WAIT:
  HIVIZ_MAX_ATTEMPTS:
  HIVIZ_RETRY_BACKOFF:
  HIVIZ_WORKER_FAILURE_LIMIT:
  HIVIZ_MAX_UPLOAD_BYTES:
  HIVIZ_MAX_JSON_BYTES:
  HIVIZ_TENANT_MAX_INFLIGHT:
  HIVIZ_CORS_ORIGINS:
  HIVIZ_MAX_TASKS_PER_JOB:
  HIVIZ_INGEST_TIMEOUT:
  HIVIZ_IDEMPOTENCY_TTL:
  HIVIZ_SSE_POLL_MS:
  HIVIZ_MAX_STREAMS_PER_TENANT:
  HIVIZ_MAX_STREAMS:
  HIVIZ_REQUEST_HEAD_TIMEOUT:
  HIVIZ_INGEST_MAX_BUNDLE_BYTES:
  HIVIZ_INGEST_MAX_ZIP_ENTRIES:
  HIVIZ_INGEST_MAX_ZIP_RATIO:
  HIVIZ_INGEST_MAX_TRIANGLES:
  HIVIZ_INGEST_MAX_PROTOTYPE_TRIANGLES:
  HIVIZ_INGEST_MAX_INSTANCES:
  HIVIZ_INGEST_MAX_PROTOTYPES:
  HIVIZ_INGEST_MAX_NODE_DEPTH:
  HIVIZ_INGEST_MAX_DATA_URI_BYTES:
  HIVIZ_INGEST_MAX_CAMERA_FRAMES:
  HIVIZ_INGEST_MEMORY_BYTES:
  HIVIZ_INGEST_TIME_SECONDS:

x-hiviz-build: &hiviz-build
  context: .
  dockerfile: deploy/docker/Dockerfile

services:
  redis:
    image: redis:7.4-alpine
    # The farm's requirements: an append-only file fsynced every second (a restart loses at most
    # a second of farm state; the reconciler rebuilds the rest from the job manifests in storage)
    # and noeviction (the workers refuse a Redis that may drop keys). No RDB snapshots.
    command:
      - redis-server
      - --appendonly
      - "yes"
      - --appendfsync
      - everysec
      - --maxmemory-policy
      - noeviction
      - --save
      - ""
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s
    restart: unless-stopped

  api:
    build:
      <<: *hiviz-build
      target: api
    image: hiviz-api
    environment:
      <<: *hiviz-env
    ports:
      - "8000:8000"
    volumes:
      - results:/data
    depends_on:
      redis:
        condition: service_healthy
      minio-bucket:
        condition: service_completed_successfully
        required: false
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3).status != 200)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s
    # Above the 25 s the API gives requests in flight on a stop (Dockerfile); Docker's 10 s
    # default killed uploads mid-drain.
    stop_grace_period: 30s
    restart: unless-stopped

  worker:
    build:
      <<: *hiviz-build
      target: worker
    image: hiviz-worker
    # No container_name and no published port, so `--scale worker=N` can start N of these.
    environment:
      <<: *hiviz-env
    volumes:
      - results:/data
      - scene-cache:/cache
    depends_on:
      redis:
        condition: service_healthy
      minio-bucket:
        condition: service_completed_successfully
        required: false
    init: true
    # SIGTERM is the worker's warm shutdown: it takes no new task and hands the current one back
    # at its next frame boundary (rendered frames are kept), then exits.
    # The grace period is above the longest task (HIVIZ_TASK_TIMEOUT, 1800 s), as on Kubernetes, so
    # a stop never kills a render; it usually takes seconds (the next frame boundary).
    stop_signal: SIGTERM
    stop_grace_period: 31m
    restart: unless-stopped
    deploy:
      resources:
        limits:
          memory: 3g

  minio:
    profiles: ["minio"]
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: ["server", "/export", "--console-address", ":9001"]
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD}
    volumes:
      - minio-data:/export
    ports:
      - "9001:9001"
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  # One-shot: creates the bucket that HIVIZ_STORAGE_URL=s3://hiviz/... points at.
  minio-bucket:
    profiles: ["minio"]
    image: minio/mc:RELEASE.2025-04-16T18-13-26Z
    depends_on:
      minio:
        condition: service_healthy
    environment:
      MINIO_ROOT_USER: ${MINIO_ROOT_USER}
      MINIO_ROOT_PASSWORD: ${MINIO_ROOT_PASSWORD}
    entrypoint: ["/bin/sh", "-c", "mc alias set farm http://minio:9000 \"$$MINIO_ROOT_USER\" \"$$MINIO_ROOT_PASSWORD\" && mc mb --ignore-existing farm/hiviz"]
    restart: "no"

volumes:
  redis-data:
  results:
  scene-cache:
  minio-data:
