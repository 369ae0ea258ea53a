"""Everything a request handler needs, made once per app in its lifespan: Redis clients, the farm
handle, the API's records, and small in-process caches of immutable farm data."""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import redis
import redis.asyncio as aioredis

from api.app.records import Records
from api.app.settings import ApiSettings
from worker.dispatch import Farm
from worker.planner import Plan
from worker.state import FarmState


class _Lru:
    def __init__(self, capacity: int):
        self.capacity = capacity
        self.items: OrderedDict = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key):
        with self.lock:
            value = self.items.get(key)
            if value is not None:
                self.items.move_to_end(key)
            return value

    def put(self, key, value) -> None:
        with self.lock:
            self.items[key] = value
            self.items.move_to_end(key)
            while len(self.items) > self.capacity:
                self.items.popitem(last=False)


@dataclass
class WindowTimes:
    """Running sum of the window times a job's event stream reported, read incrementally."""

    cursor: str = "0-0"
    count: int = 0
    total_ms: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)


# A job's windows stored per frame and its assembled frames, in one round trip. A pipeline of
# one SCARD per frame (or one key argument per frame) costs more to pack and parse in Python than
# the work it asks of Redis, so the script builds the keys from the job's prefix itself (one
# Redis server holds the farm state; under Redis Cluster the job's keys would need a hash tag).
_FRAME_COUNTS = """
local out = {}
for f in string.gmatch(ARGV[2], '[^,]+') do
  out[#out + 1] = redis.call('SCARD', ARGV[1] .. ':frame:' .. f)
end
return {table.concat(out, ','), table.concat(redis.call('SMEMBERS', ARGV[1] .. ':assembled'), ',')}
"""


class Context:
    def __init__(self, settings: ApiSettings):
        self.settings = settings
        self.rq = redis.Redis.from_url(settings.redis, health_check_interval=30)
        self.state = FarmState(self.rq)
        self.r = self.state.r  # str responses
        self._farm: Farm | None = None
        self.records = Records(self.r)
        # Short commands (token lookups, reads) and the event streams' blocking XREADs use two
        # pools: a hundred open streams took every connection of a shared one, and every other
        # request, of any tenant, then failed with "Too many connections". The streams' sockets
        # wait longer than a poll (redis-py's default 5 s read timeout broke idle streams at 5 s).
        self.aio = aioredis.Redis.from_url(settings.redis, decode_responses=True,
                                           socket_timeout=settings.sse_poll_ms / 1000 + 10)
        self.aio_streams = aioredis.Redis.from_url(
            settings.redis, decode_responses=True, socket_timeout=settings.sse_poll_ms / 1000 + 10,
            max_connections=settings.max_streams + 8)
        self.open_streams: dict[str, int] = {}  # tenant -> event streams open in this process
        self._plans = _Lru(512)
        self._window_times = _Lru(512)
        self._workers: tuple[float, dict] = (0.0, {})
        self._scenes = _Lru(4096)
        self.job_json = _Lru(1024)  # job id -> (version, JSON, monotonic time built) of the last answer
        self._frame_counts = self.r.register_script(_FRAME_COUNTS)

    def frame_counts(self, job_id: str, frames) -> tuple[list[int], set[int]]:
        key = FarmState.job_key(job_id)
        counts, assembled = self._frame_counts(keys=[], args=[key, ",".join(map(str, frames))])
        return ([int(c) for c in counts.split(",")] if counts else [],
                {int(f) for f in assembled.split(",")} if assembled else set())

    def scene_name(self, job_id: str) -> str | None:
        """The scene as the client named it (it never changes for a job)."""
        name = self._scenes.get(job_id)
        if name is None:
            name = self.records.job_scene(job_id)
            if name is not None:
                self._scenes.put(job_id, name)
        return name

    def live_workers(self, max_age_s: float = 1.0) -> dict[str, dict]:
        """The farm's live workers, re-read at most once a second (every GET asks for them)."""
        at, workers = self._workers
        if time.monotonic() - at > max_age_s:
            workers = self.state.live_workers()
            self._workers = (time.monotonic(), workers)
        return workers

    def live_worker_count(self) -> int:
        return len(self.live_workers())

    @property
    def farm(self) -> Farm:
        """The farm handle, made on first use: it asks Redis for the farm's storage, and the
        API must start (and say it is not ready) while Redis is down."""
        if self._farm is None:
            self._farm = Farm(self.settings.redis, self.settings)
            self._farm.state = self.state
        return self._farm

    @property
    def storage_url(self) -> str:
        return self.farm.settings.storage_url

    def storage(self):
        from worker.storage import Storage

        return Storage(self.storage_url, self.farm.settings.storage_options)

    def plan(self, job_id: str) -> Plan:
        plan = self._plans.get(job_id)
        if plan is None:
            plan = self.state.plan(job_id)
            self._plans.put(job_id, plan)
        return plan

    def window_times(self, job_id: str) -> WindowTimes:
        """The job's measured window times so far (reads only events not seen before)."""
        wt = self.window_times_entry(job_id)
        with wt.lock:
            while True:
                got = self.state.events(job_id, after=wt.cursor, count=5000)
                if not got:
                    break
                for eid, kind, data in got:
                    if _stream_id(eid) <= _stream_id(wt.cursor):
                        continue
                    if kind == "window":
                        wt.count += 1
                        wt.total_ms += float(data.get("ms") or 0.0)
                wt.cursor = max(wt.cursor, got[-1][0], key=_stream_id)
        return wt

    def window_times_entry(self, job_id: str) -> WindowTimes:
        """The job's running sums, made empty on first use (not read up to date)."""
        wt = self._window_times.get(job_id)
        if wt is None:
            wt = WindowTimes()
            self._window_times.put(job_id, wt)
        return wt

    @staticmethod
    def count_window_events(wt: WindowTimes, entries: list) -> None:
        """Add raw stream entries (id, fields) past the cursor to the running sums."""
        with wt.lock:  # a thread may be reading the same job's events
            for eid, fields in entries:
                if _stream_id(eid) <= _stream_id(wt.cursor):
                    continue
                if fields.get("type") == "window":
                    data = json.loads(fields.get("data") or "{}")
                    wt.count += 1
                    wt.total_ms += float(data.get("ms") or 0.0)
                wt.cursor = eid

    async def awindow_times(self, job_id: str) -> WindowTimes:
        """`window_times` on the event loop (the event stream is read without a thread)."""
        wt = self.window_times_entry(job_id)
        key = f"{FarmState.job_key(job_id)}:events"
        while True:
            got = await self.aio.xread({key: wt.cursor}, count=5000)
            entries = [e for _stream, es in got or [] for e in es]
            if not entries:
                return wt
            self.count_window_events(wt, entries)

    async def aclose(self) -> None:
        await self.aio.aclose()
        await self.aio_streams.aclose()
        self.rq.close()


def _stream_id(eid: str) -> tuple[int, int]:
    ms, _, seq = eid.partition("-")
    return int(ms), int(seq or 0)
