"""docker-compose.yml as Docker Compose itself resolves it (`docker compose config`)."""

from __future__ import annotations

import re
import subprocess

import pytest

from tests.deploy.conftest import (
    COMPOSE_FILE,
    ROOT,
    compose_binary,
    compose_config,
    settings_from_env,
)
from tests.deploy.redis_args import farm_persistence, redis_with_args
from worker.workerproc import RedisPolicyError, check_redis_policy

SECRET_WORDS = ("PASSWORD", "SECRET", "TOKEN", "KEY", "OPTIONS")


def test_services_and_profiles(compose_default):
    assert set(compose_default["services"]) == {"redis", "api", "worker"}
    with_minio = compose_config(
        "--profile",
        "minio",
        env={"MINIO_ROOT_USER": "farm-admin", "MINIO_ROOT_PASSWORD": "not-a-default-1"},
    )
    assert set(with_minio["services"]) == {"redis", "api", "worker", "minio", "minio-bucket"}
    minio = with_minio["services"]["minio"]
    assert minio["environment"]["MINIO_ROOT_PASSWORD"] == "not-a-default-1"
    assert "healthcheck" in minio
    bucket = with_minio["services"]["minio-bucket"]
    assert bucket["depends_on"]["minio"]["condition"] == "service_healthy"
    # Farm services wait for the bucket when the profile is on and ignore it when it is off.
    for name in ("api", "worker"):
        dep = with_minio["services"][name]["depends_on"]["minio-bucket"]
        assert dep["condition"] == "service_completed_successfully"
        assert dep["required"] is False


def test_redis_persistence_and_policy_are_what_redis_runs_with(compose_default, tmp_path):
    svc = compose_default["services"]["redis"]
    command = svc["command"]
    assert command[0] == "redis-server"
    with redis_with_args(command[1:], tmp_path / "redis") as client:
        cfg = farm_persistence(client)
        assert cfg["appendonly"] == "yes"
        assert cfg["appendfsync"] == "everysec"
        assert cfg["maxmemory-policy"] == "noeviction"
        check_redis_policy(client)  # the workers' own start-up check accepts it
    mounts = {v["target"]: v for v in svc["volumes"]}
    assert mounts["/data"]["type"] == "volume" and mounts["/data"]["source"] == "redis-data"
    assert svc["healthcheck"]["test"][:2] == ["CMD", "redis-cli"]
    assert "ports" not in svc, "Redis has no password here: it must not be published"


def test_api_waits_for_a_healthy_redis_and_checks_readyz(compose_default):
    api = compose_default["services"]["api"]
    assert api["depends_on"]["redis"]["condition"] == "service_healthy"
    assert any("/readyz" in part for part in api["healthcheck"]["test"])
    assert [(p["target"], p["published"]) for p in api["ports"]] == [(8000, "8000")]
    assert api["build"]["target"] == "api"
    assert (ROOT / api["build"]["dockerfile"]).is_file()


def test_worker_scales_and_shares_results_with_the_api(compose_default):
    services = compose_default["services"]
    worker, api = services["worker"], services["api"]
    # `--scale worker=N` needs no fixed name and no host port.
    assert "container_name" not in worker and "ports" not in worker
    assert worker["build"]["target"] == "worker"
    assert worker["depends_on"]["redis"]["condition"] == "service_healthy"
    assert worker["stop_signal"] == "SIGTERM"

    def mount_of(svc, target):
        return next(v for v in svc["volumes"] if v["target"] == target)

    storage = worker["environment"]["HIVIZ_STORAGE_URL"]
    assert storage == api["environment"]["HIVIZ_STORAGE_URL"] == "file:///data"
    assert mount_of(worker, "/data")["source"] == mount_of(api, "/data")["source"] == "results"
    assert mount_of(worker, "/data")["type"] == "volume"
    assert set(compose_default["volumes"]) >= {"results", "redis-data", "scene-cache"}


def test_env_names_are_settings_fields_and_values_parse(compose_default, hiviz_env_names):
    for name, svc in compose_default["services"].items():
        env = svc.get("environment") or {}
        unknown = {k for k in env if k.startswith("HIVIZ_")} - hiviz_env_names
        assert not unknown, f"{name}: {unknown} are not fields of any settings model"
        # Unset pass-through names stay unset, so the farm's own defaults apply.
        settings_from_env(env)
    # Variables interpolated by Compose itself follow the same rule.
    interpolated = set(re.findall(r"\$\{(HIVIZ_[A-Z0-9_]+)", COMPOSE_FILE.read_text()))
    assert interpolated <= hiviz_env_names


def test_every_setting_reaches_the_farm_containers_and_the_memory_cap_fits(compose_default, hiviz_env_names):
    """Only 8 settings were listed, so the rest (HIVIZ_RETRY_BACKOFF, which must match on the API
    and the workers; HIVIZ_MAX_UPLOAD_BYTES; ...) set in the shell or .env reached no container,
    and the work horse's memory cap was left at its 4096 MiB default in a 3g container, so jobs
    the workers could not hold were accepted (found by the deployment helper)."""
    not_for_containers = {"HIVIZ_HOST", "HIVIZ_PORT", "HIVIZ_NO_AUTH"}
    for name in ("api", "worker"):
        env = compose_default["services"][name]["environment"]
        assert set(env) >= hiviz_env_names - not_for_containers, name
        assert not set(env) & not_for_containers
    worker = compose_default["services"]["worker"]
    cap = settings_from_env(worker["environment"]).task_memory_mb * 2**20
    limit = int(worker["deploy"]["resources"]["limits"]["memory"])
    assert cap + 512 * 2**20 <= limit, (cap, limit)  # room for the worker beside its horse
    # The grace period outlasts the longest task: a stop hands the task back, it never kills it.
    grace = worker["stop_grace_period"]
    seconds = sum(int(n) * {"h": 3600, "m": 60, "s": 1}[u] for n, u in re.findall(r"(\d+)([hms])", grace))
    assert seconds > settings_from_env(worker["environment"]).task_timeout, grace


def test_settings_from_the_shell_reach_every_farm_container():
    options = '{"client_kwargs": {"endpoint_url": "http://minio:9000"}, "key": "k", "secret": "s"}'
    config = compose_config(
        env={
            "HIVIZ_STORAGE_URL": "s3://hiviz/farm",
            "HIVIZ_STORAGE_OPTIONS": options,
            "HIVIZ_TASK_TIMEOUT": "600",
        }
    )
    for name in ("api", "worker"):
        env = config["services"][name]["environment"]
        assert env["HIVIZ_STORAGE_URL"] == "s3://hiviz/farm"
        assert env["HIVIZ_STORAGE_OPTIONS"] == options
        settings = settings_from_env(env)
        assert settings.storage_options["client_kwargs"]["endpoint_url"] == "http://minio:9000"
        assert settings.task_timeout == 600


def test_no_secret_is_defaulted():
    text = COMPOSE_FILE.read_text()
    for match in re.finditer(r"\$\{([A-Z0-9_]+)(:?[-?+][^}]*)?\}", text):
        name, modifier = match[1], match[2] or ""
        if any(word in name for word in SECRET_WORDS):
            assert not modifier.startswith((":-", "-")), f"{name} has a default: {match[0]}"
    config = compose_config("--profile", "minio")  # nothing set: the secrets come out empty
    for svc in config["services"].values():
        for key, value in (svc.get("environment") or {}).items():
            if any(word in key for word in SECRET_WORDS):
                assert value in (None, ""), f"{key} defaults to {value!r}"


def test_compose_validation_is_not_vacuous(tmp_path):
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(COMPOSE_FILE.read_text().replace("interval: 5s", "intervall: 5s", 1))
    proc = subprocess.run(
        [str(compose_binary()), "-f", str(broken), "config", "-q"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0 and "intervall" in proc.stderr


def test_redis_refusal_is_real(tmp_path):
    # The same start-up check on a Redis without noeviction refuses it.
    with (
        redis_with_args(["--maxmemory-policy", "allkeys-lru"], tmp_path / "r") as client,
        pytest.raises(RedisPolicyError, match="noeviction"),
    ):
        check_redis_policy(client)
