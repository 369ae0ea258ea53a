"""What the API keeps in Redis beside the farm state: tenants and tokens, scenes, job ownership,
idempotency keys and the per-tenant in-flight set. The farm's job hash (worker.state) stays the
truth about a job; this only says who owns what.

Keys, under `hiviz:api:`:
  token:<sha256 of token>      hash: tenant, label, created_at (the token itself is never stored)
  tenant:<t>:tokens            set of token hashes
  tenants                      set of tenant names
  blob:<sha256>                hash: one uploaded bundle, stored and ingested once: state
                               (ingesting, ready, failed), code, reason, summary, ext, bytes,
                               rq_id (its ingest's), content_sha (the bundle's key: of its
                               content, or for a zip whose name picks its scene of content and
                               name, uploads.precheck); keyed by tenant and that key
                               (scenes.tenant_blob; blobs from before, by the key alone)
  blob:<sha256>:refs           set of scene ids that use the blob
  scene:<id>                   hash: id, tenant, sha, filename, created_at
  tenant:<t>:scenes            sorted set of scene ids by creation time
  tenant:<t>:scene-by-sha      hash sha -> scene id (the same bundle twice is one scene)
  job:<id>                     hash: tenant, scene (as the client named it)
  tenant:<t>:jobs              sorted set of job ids by creation time
  tenant:<t>:inflight          sorted set of jobs not finished, failed or cancelled (score: since)
  idem:<t>:<sha256 of key>     JSON {job, body}: an Idempotency-Key's job, expires
"""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from typing import Any

import redis

P = "hiviz:api"
TOKEN_PREFIX = "hvz_"

# Atomically take a place among a tenant's jobs in flight, or say how many there are.
_RESERVE = """
local n = redis.call('ZCARD', KEYS[1])
if n >= tonumber(ARGV[1]) then return -n end
redis.call('ZADD', KEYS[1], ARGV[3], ARGV[2])
return n + 1
"""


def token_hash(token: str) -> str:
    # Tokens carry 256 random bits, so a plain SHA-256 is enough (no password stretching needed).
    return hashlib.sha256(token.encode()).hexdigest()


def new_id() -> str:
    """128 random bits as 32 hex digits: unguessable, and valid in RQ job ids."""
    return secrets.token_hex(16)


class Records:
    def __init__(self, r: redis.Redis):
        self.r = r  # decode_responses=True
        self._reserve = r.register_script(_RESERVE)

    # -- tenants and tokens ------------------------------------------------------------------
    def create_token(self, tenant: str, label: str = "") -> str:
        token = TOKEN_PREFIX + secrets.token_urlsafe(32)
        h = token_hash(token)
        p = self.r.pipeline()
        p.hset(f"{P}:token:{h}", mapping={"tenant": tenant, "label": label,
                                          "created_at": time.time()})
        p.sadd(f"{P}:tenant:{tenant}:tokens", h)
        p.sadd(f"{P}:tenants", tenant)
        p.execute()
        return token

    def tenant_has_tokens(self, tenant: str) -> bool:
        """Whether any token acts for `tenant` now (none once all are revoked)."""
        return self.r.scard(f"{P}:tenant:{tenant}:tokens") > 0

    def tenant_of(self, token: str) -> str | None:
        return self.r.hget(f"{P}:token:{token_hash(token)}", "tenant")

    def revoke_token(self, token: str) -> str | None:
        """Revoke one token; the tenant it acted for, or None if it was unknown."""
        h = token_hash(token)
        tenant = self.r.hget(f"{P}:token:{h}", "tenant")
        if tenant is None:
            return None
        p = self.r.pipeline()
        p.delete(f"{P}:token:{h}")
        p.srem(f"{P}:tenant:{tenant}:tokens", h)
        p.execute()
        return tenant

    def revoke_tokens(self, tenant: str) -> int:
        """Revoke every token of `tenant`; how many there were."""
        hashes = self.r.smembers(f"{P}:tenant:{tenant}:tokens")
        p = self.r.pipeline()
        for h in hashes:
            p.delete(f"{P}:token:{h}")
        p.delete(f"{P}:tenant:{tenant}:tokens")
        p.execute()
        return len(hashes)

    # -- blobs (content-addressed bundles) ---------------------------------------------------
    def blob(self, sha: str) -> dict[str, str]:
        return self.r.hgetall(f"{P}:blob:{sha}")

    def claim_blob(self, sha: str, ext: str, size: int, content_sha: str = "") -> bool:
        """True if this call created the blob's record (so it must store and ingest it)."""
        key = f"{P}:blob:{sha}"
        created = self.r.hsetnx(key, "state", "ingesting")
        if created:
            self.r.hset(key, mapping={"sha": sha, "content_sha": content_sha or sha, "ext": ext, "bytes": size,
                                      "created_at": time.time(), "code": "", "reason": ""})
        return bool(created)

    def retry_failed_blob(self, sha: str, codes: tuple[str, ...], filename: str = "") -> bool:
        """True if the blob had failed with one of `codes`, or under another file name than
        `filename` (an archive's name picks its scene file), and this call set it ingesting
        again (so it must queue the ingest); atomic, so two uploads queue one ingest."""
        script = """
        local state = redis.call('HGET', KEYS[1], 'state')
        local code = redis.call('HGET', KEYS[1], 'code')
        local named = redis.call('HGET', KEYS[1], 'filename') or ''
        if state ~= 'failed' then return 0 end
        local again = ARGV[1] ~= '' and ARGV[1] ~= named
        for i = 2, #ARGV do
          if ARGV[i] == code then again = true end
        end
        if not again then return 0 end
        redis.call('HSET', KEYS[1], 'state', 'ingesting', 'code', '', 'reason', '', 'attempts', 1)
        return 1"""
        return bool(self.r.eval(script, 1, f"{P}:blob:{sha}", filename, *codes))

    def finish_ingest(self, sha: str, rq_id: str | None, **fields: Any) -> bool:
        """Record an ingest's outcome, unless the blob was dropped (its last scene deleted) or
        handed to a later ingest meanwhile: a stale outcome must not bring back a record whose
        bytes are gone. `rq_id` None (an ingest run by hand) records unconditionally."""
        if not fields:
            raise ValueError("finish_ingest records an outcome: give its fields")
        if rq_id is None:
            self.set_blob(sha, **fields)
            return True
        flat = [x for k, v in fields.items() for x in (k, json.dumps(v) if isinstance(v, (dict, list)) else v)]
        script = """
        if redis.call('HGET', KEYS[1], 'rq_id') ~= ARGV[1] then return 0 end
        redis.call('HSET', KEYS[1], unpack(ARGV, 2))
        return 1"""
        return bool(self.r.eval(script, 1, f"{P}:blob:{sha}", rq_id, *flat))

    def rename_scene(self, scene_id: str, filename: str) -> None:
        self.r.hset(f"{P}:scene:{scene_id}", "filename", filename)

    def set_blob(self, sha: str, **fields: Any) -> None:
        self.r.hset(f"{P}:blob:{sha}", mapping={
            k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in fields.items()})

    def drop_blob(self, sha: str) -> None:
        self.r.delete(f"{P}:blob:{sha}", f"{P}:blob:{sha}:refs")

    # -- scenes ------------------------------------------------------------------------------
    def scene_for_sha(self, tenant: str, sha: str) -> str | None:
        return self.r.hget(f"{P}:tenant:{tenant}:scene-by-sha", sha)

    def add_scene(self, tenant: str, sha: str, filename: str) -> tuple[str, bool]:
        """The tenant's scene for this bundle: (id, created). Racing uploads get one id."""
        scene_id = new_id()
        if not self.r.hsetnx(f"{P}:tenant:{tenant}:scene-by-sha", sha, scene_id):
            return self.scene_for_sha(tenant, sha), False
        now = time.time()
        p = self.r.pipeline()
        p.hset(f"{P}:scene:{scene_id}", mapping={"id": scene_id, "tenant": tenant, "sha": sha,
                                                 "filename": filename, "created_at": now})
        p.zadd(f"{P}:tenant:{tenant}:scenes", {scene_id: now})
        p.sadd(f"{P}:blob:{sha}:refs", scene_id)
        p.execute()
        return scene_id, True

    def scene_filenames(self, scene_ids: list[str]) -> list[str | None]:
        p = self.r.pipeline(transaction=False)
        for scene_id in scene_ids:
            p.hget(f"{P}:scene:{scene_id}", "filename")
        return p.execute() if scene_ids else []

    def scene(self, tenant: str, scene_id: str) -> dict[str, str] | None:
        data = self.r.hgetall(f"{P}:scene:{scene_id}")
        return data if data and data.get("tenant") == tenant else None

    def scenes(self, tenant: str) -> list[dict[str, str]]:
        ids = self.r.zrange(f"{P}:tenant:{tenant}:scenes", 0, -1)
        p = self.r.pipeline(transaction=False)
        for i in ids:
            p.hgetall(f"{P}:scene:{i}")
        return [s for s in p.execute() if s]

    def remove_scene(self, tenant: str, scene: dict[str, str]) -> int:
        """Forget the tenant's scene; returns how many scenes still use its blob."""
        sid, sha = scene["id"], scene["sha"]
        p = self.r.pipeline()
        p.delete(f"{P}:scene:{sid}")
        p.zrem(f"{P}:tenant:{tenant}:scenes", sid)
        p.hdel(f"{P}:tenant:{tenant}:scene-by-sha", sha)
        p.srem(f"{P}:blob:{sha}:refs", sid)
        p.scard(f"{P}:blob:{sha}:refs")
        return int(p.execute()[-1])

    # -- jobs --------------------------------------------------------------------------------
    def add_job(self, tenant: str, job_id: str, created: float, scene: str) -> None:
        p = self.r.pipeline()
        p.hset(f"{P}:job:{job_id}", mapping={"tenant": tenant, "scene": scene})
        p.zadd(f"{P}:tenant:{tenant}:jobs", {job_id: created})
        p.execute()

    def job_scene(self, job_id: str) -> str | None:
        return self.r.hget(f"{P}:job:{job_id}", "scene")

    def job_ids(self, tenant: str) -> list[str]:
        return self.r.zrevrange(f"{P}:tenant:{tenant}:jobs", 0, -1)

    def remove_job(self, tenant: str, job_id: str) -> None:
        p = self.r.pipeline()
        p.delete(f"{P}:job:{job_id}")
        p.zrem(f"{P}:tenant:{tenant}:jobs", job_id)
        p.zrem(f"{P}:tenant:{tenant}:inflight", job_id)
        p.execute()

    # -- jobs in flight ----------------------------------------------------------------------
    def reserve_inflight(self, tenant: str, job_id: str, limit: int) -> int:
        """Take a place for a new job: its rank (> 0), or minus the count when full."""
        return int(self._reserve(keys=[f"{P}:tenant:{tenant}:inflight"],
                                 args=[limit, job_id, time.time()]))

    def release_inflight(self, tenant: str, job_ids: list[str]) -> None:
        if job_ids:
            self.r.zrem(f"{P}:tenant:{tenant}:inflight", *job_ids)

    def inflight(self, tenant: str) -> list[tuple[str, float]]:
        return self.r.zrange(f"{P}:tenant:{tenant}:inflight", 0, -1, withscores=True)

    # -- idempotency keys --------------------------------------------------------------------
    def _idem_key(self, tenant: str, key: str) -> str:
        return f"{P}:idem:{tenant}:{hashlib.sha256(key.encode()).hexdigest()}"

    def idempotent_claim(self, tenant: str, key: str, job_id: str, body_hash: str,
                         ttl: int) -> dict | None:
        """Bind the key to `job_id`; None if bound now, else what the key was bound to before."""
        k = self._idem_key(tenant, key)
        if self.r.set(k, json.dumps({"job": job_id, "body": body_hash}), nx=True, ex=ttl):
            return None
        raw = self.r.get(k)
        return json.loads(raw) if raw else {"job": "", "body": ""}

    def idempotent_release(self, tenant: str, key: str) -> None:
        self.r.delete(self._idem_key(tenant, key))
