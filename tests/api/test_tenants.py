"""Auth and tenant isolation: no token, a bad token, and tenant B seeing 404 for every id of
tenant A (as for an id that does not exist) and nothing of A's in its lists."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx

from tests.api import bundles
from tests.api.conftest import SMALL_JOB, wait_job


def test_requests_need_a_known_token(api):
    for headers in ({}, {"Authorization": "Bearer hvz_not-a-real-token"},
                    {"Authorization": "Basic dXNlcjpwYXNz"}):
        response = httpx.get(api.url + "/v1/jobs", headers=headers)
        assert response.status_code == 401, headers
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.json()["type"] == "/problems/unauthorized"
        assert response.headers["www-authenticate"].startswith("Bearer")


def test_token_create_prints_the_token_last(api, farm_env):
    run = subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "token",
                          "create", "--tenant", "cli-made"], check=False, env=farm_env, capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    token = run.stdout.strip().splitlines()[-1]
    assert token.startswith("hvz_") and len(token) > 40
    response = httpx.get(api.url + "/v1/jobs", headers={"Authorization": f"Bearer {token}"})
    assert response.status_code == 200 and response.json() == {"jobs": [], "total": 0}
    # Stored hashed: the token itself is nowhere in Redis.
    import redis

    r = redis.Redis.from_url(farm_env["HIVIZ_REDIS_URL"])
    assert not any(token.encode() in (r.dump(k) or b"") for k in r.scan_iter("hiviz:api:*"))
    assert os.environ.get("HIVIZ_TOKEN") != token


def test_token_revoke_shuts_a_token_out_at_once(api, farm_env):
    def hiviz(*args):
        return subprocess.run([sys.executable, "-c", "from api.cli import main; main()", "token", *args],
                              check=False, env=farm_env, capture_output=True, text=True, timeout=60)

    def jobs(token):
        return httpx.get(api.url + "/v1/jobs", headers={"Authorization": f"Bearer {token}"}).status_code

    first, second, other = (hiviz("create", "--tenant", t).stdout.split()[-1]
                            for t in ("revoked", "revoked", "kept"))
    assert jobs(first) == jobs(second) == jobs(other) == 200
    run = hiviz("revoke", first)
    assert run.returncode == 0 and "'revoked'" in run.stdout, run.stderr
    assert jobs(first) == 401 and jobs(second) == 200
    again = hiviz("revoke", first)
    assert again.returncode == 2 and "no such token" in again.stderr
    run = hiviz("revoke", "--tenant", "revoked")
    assert run.returncode == 0 and "revoked 1 token(s)" in run.stdout, run.stdout
    assert jobs(second) == 401 and jobs(other) == 200
    assert hiviz("revoke").returncode == 2  # a token or --tenant, one of them


def test_other_tenants_see_nothing(make_tenant, workers):
    _, a = make_tenant("a")
    _, b = make_tenant("b")
    scene = a.post("/v1/scenes", content=bundles.cube_glb(size=3.0),
                   params={"filename": "mine.glb", "wait": 60},
                   headers={"Content-Type": "application/octet-stream"}).json()
    job = a.post("/v1/jobs", json=SMALL_JOB).json()
    assert wait_job(a, job["id"])["state"] == "finished"
    jid, sid = job["id"], scene["id"]
    unknown = "f" * 32
    for path in ("", "/events", "/windows.json", "/archive.zip", "/frames/0.png",
                 "/frames/0.exr", "/work/0.png", "/stats/0.json", "/windows/0.json"):
        for target in (jid, unknown):
            response = b.get(f"/v1/jobs/{target}{path}")
            assert response.status_code == 404, (path, response.status_code)
            assert response.json()["type"] == "/problems/not-found"
    for verb in ("cancel", "pause", "resume", "retry"):
        assert b.post(f"/v1/jobs/{jid}/{verb}").status_code == 404
    assert b.delete(f"/v1/jobs/{jid}").status_code == 404
    assert b.get(f"/v1/scenes/{sid}").status_code == 404
    assert b.delete(f"/v1/scenes/{sid}").status_code == 404
    assert b.get("/v1/jobs").json() == {"jobs": [], "total": 0}
    assert b.get("/v1/scenes").json() == {"scenes": []}
    # B cannot render A's scene by naming its id.
    response = b.post("/v1/jobs", json={"scene": sid, "frames": [0, 0]})
    assert response.status_code == 422 and f"no scene {sid}" in response.json()["detail"]
    # The same bytes uploaded by B make B's own scene, ingested as if no one had sent them: it
    # was ready at once, which told B that another tenant had (the existence oracle).
    def upload_as_b(wait):
        return b.post("/v1/scenes", content=bundles.cube_glb(size=3.0),
                      params={"filename": "same.glb", "wait": wait},
                      headers={"Content-Type": "application/octet-stream"})

    first = upload_as_b(0)
    assert first.status_code == 202 and first.json()["state"] == "ingesting", first.json()
    mine = upload_as_b(60)  # B's own upload again: B's scene, once it is ready
    assert mine.status_code == 200 and mine.json()["state"] == "ready", mine.json()
    assert mine.json()["id"] == first.json()["id"] != sid
    assert mine.json()["sha256"] == scene["sha256"]  # the bundle's own hash, for both
    # The dashboard, too.
    b.cookies.set("hiviz_token", b.token)
    page = httpx.get(f"{b.base_url}/jobs/{jid}", cookies={"hiviz_token": b.token})
    assert page.status_code == 404
    # A still has everything.
    assert a.get(f"/v1/jobs/{jid}").status_code == 200
    assert a.get(f"/v1/scenes/{sid}").json()["state"] == "ready"


def test_workers_show_only_own_jobs(make_tenant, workers):
    _, a = make_tenant("wa")
    _, b = make_tenant("wb")
    job = a.post("/v1/jobs", json={**SMALL_JOB, "frames": [0, 15], "chunk": 1}).json()
    seen_a, seen_b, busy_for_b = set(), set(), False
    deadline = time.monotonic() + 60
    while not seen_a and time.monotonic() < deadline:
        seen_a |= {w["job"] for w in a.get("/v1/workers").json()["workers"] if w["job"]}
        listing = b.get("/v1/workers").json()["workers"]
        seen_b |= {w["job"] for w in listing if w["job"]}
        busy_for_b |= any(w["busy"] for w in listing)
        time.sleep(0.05)
    assert seen_a == {job["id"]}
    assert seen_b == set()
    wait_job(a, job["id"])
