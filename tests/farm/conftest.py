"""Fixtures of the farm tests: a real redis-server for the session, fresh storage per test."""

from __future__ import annotations

import pytest
import redis

from worker.redis_server import RedisServer


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server
    server.stop()


@pytest.fixture
def redis_url(redis_server):
    client = redis.Redis.from_url(redis_server.url)
    client.flushall()
    client.close()
    return redis_server.url


@pytest.fixture
def storage_url(tmp_path):
    return (tmp_path / "storage").as_uri()
