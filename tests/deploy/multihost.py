"""A farm spread over hosts of a `Lab`: Redis and a moto S3 server on `store`, the client on
`client`, workers on hosts of their own. Shared by tests/deploy/test_multihost.py and
bench/multihost.py."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from tests.deploy.netns import Host, Lab
from worker.redis_server import redis_server_binary

ROOT = Path(__file__).resolve().parents[2]
REDIS_PORT, S3_PORT, API_PORT = 6379, 5000, 8000
BUCKET = "hiviz-farm"


def hiviz_binary() -> str:
    return str(Path(sys.executable).parent / "hiviz")


@dataclass
class MultiHostFarm:
    lab: Lab
    store: Host
    client: Host
    env: dict[str, str]
    workers: dict[str, list[str]] = field(default_factory=dict)  # host -> worker names
    client_env: dict[str, str] | None = None  # set by add_api_host: the client uses the API

    @classmethod
    def start(cls, workdir: Path, extra_env: dict[str, str] | None = None) -> MultiHostFarm:
        lab = Lab(workdir).start()
        try:
            store, client = lab.add_host("store"), lab.add_host("client")
            endpoint = f"http://{store.address}:{S3_PORT}"
            base = {k: v for k, v in os.environ.items() if not k.startswith(("HIVIZ_", "AWS_"))}
            env = {
                **base,
                "PYTHONPATH": str(ROOT),
                "HIVIZ_REDIS_URL": f"redis://{store.address}:{REDIS_PORT}/0",
                "HIVIZ_STORAGE_URL": f"s3://{BUCKET}/farm",
                "HIVIZ_STORAGE_OPTIONS": json.dumps(
                    {
                        "key": "farm-test",
                        "secret": "farm-test-secret",
                        "client_kwargs": {"endpoint_url": endpoint, "region_name": "us-east-1"},
                    }
                ),
                # Nothing may look for credentials or regions anywhere but in the options above.
                "AWS_EC2_METADATA_DISABLED": "true",
                **(extra_env or {}),
            }
            data = workdir / "store"
            data.mkdir(parents=True, exist_ok=True)
            lab.run(
                store,
                [
                    redis_server_binary(),
                    "--bind",
                    store.address,
                    "--port",
                    str(REDIS_PORT),
                    "--protected-mode",
                    "no",
                    "--dir",
                    str(data),
                    "--appendonly",
                    "yes",
                    "--appendfsync",
                    "everysec",
                    "--maxmemory-policy",
                    "noeviction",
                    "--save",
                    "",
                ],
                env,
                "redis",
            )
            lab.run(
                store,
                [sys.executable, "-m", "moto.server", "-H", store.address, "-p", str(S3_PORT)],
                env,
                "moto",
            )
            lab.wait_port(client, store.address, REDIS_PORT)
            lab.wait_port(client, store.address, S3_PORT)
            make_bucket = (
                "import boto3, json, os; o = json.loads(os.environ['HIVIZ_STORAGE_OPTIONS']); "
                "boto3.client('s3', aws_access_key_id=o['key'], aws_secret_access_key=o['secret'],"
                f" **o['client_kwargs']).create_bucket(Bucket={BUCKET!r})"
            )
            if env["HIVIZ_STORAGE_URL"].startswith("s3://"):  # else a shared folder (bench)
                made = lab.call(client, [sys.executable, "-c", make_bucket], env)
                assert made.returncode == 0, made.stderr
            return cls(lab, store, client, env)
        except BaseException:
            lab.close()
            raise

    def add_api_host(self, name: str = "api") -> Host:
        """`hiviz serve` on a host of its own; the client then talks only to it (with a token)."""
        host = self.lab.add_host(name)
        self.lab.run(
            host,
            [hiviz_binary(), "serve", "--host", host.address, "--port", str(API_PORT)],
            self.env,
            "api",
        )
        self.lab.wait_port(self.client, host.address, API_PORT, timeout=60)
        made = self.lab.call(
            self.client, [hiviz_binary(), "token", "create", "--tenant", "deploy-test"], self.env
        )
        assert made.returncode == 0, made.stderr
        self.client_env = {
            **self.env,
            "HIVIZ_API_URL": f"http://{host.address}:{API_PORT}",
            "HIVIZ_TOKEN": made.stdout.strip().splitlines()[-1],
        }
        return host

    def add_worker_host(self, name: str, processes: int = 1) -> Host:
        host = self.lab.add_host(name)
        cache = self.lab.workdir / name / "cache"
        cache.mkdir(parents=True, exist_ok=True)
        names = []
        for i in range(processes):
            worker = f"{name}-w{i + 1}"
            env = {**self.env, "HIVIZ_CACHE_DIR": str(cache)}
            self.lab.run(
                host,
                [hiviz_binary(), "worker", "--name", worker],
                env,
                worker,
                start_new_session=True,
            )
            names.append(worker)
        self.workers[name] = names
        return host

    def live_workers(self) -> list[str]:
        code = (
            "import json; from worker.dispatch import Farm; "
            "print(json.dumps(sorted(Farm().state.live_workers())))"
        )
        out = self.lab.call(self.client, [sys.executable, "-c", code], self.env)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    def submit(
        self,
        spec_json: str,
        out_dir: Path,
        timeout: float = 300,
        planned_workers: int | None = None,
    ) -> subprocess.Popen:
        """Start the client: it prints JSON lines (see tests/deploy/farm_client.py)."""
        argv = [
            sys.executable,
            "-m",
            "tests.deploy.farm_client",
            spec_json,
            str(out_dir),
            str(timeout),
        ]
        if planned_workers:
            argv.append(str(planned_workers))
        return self.lab.run(
            self.client,
            argv,
            self.client_env or self.env,
            "client-err",
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )

    def close(self) -> None:
        self.lab.close()
        shutil.rmtree(self.lab.workdir / "store", ignore_errors=True)
