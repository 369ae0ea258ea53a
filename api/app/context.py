"""Everything a request handler needs, made once per app in its lifespan: Redis clients, the farm
handle, the API's records, and small in-process caches of immutable farm data."""

from __future__ import annotations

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


class Context:
    def __init__(self, settings: ApiSettings):
        self.settings = settings
        self.rq = redis.Redis.from_url(settings.redis, health_check_interval=30)
        self.state = FarmState(self.rq)
        self.r = self.state.r  # str responses
        self._farm: Farm | None = None
        self.records = Records(self.r)
        self.aio = aioredis.Redis.from_url(settings.redis, decode_responses=True)
        self._plans = _Lru(512)
        self._window_times = _Lru(512)
        self._workers: tuple[float, dict] = (0.0, {})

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
        wt = self._window_times.get(job_id)
        if wt is None:
            wt = WindowTimes()
            self._window_times.put(job_id, wt)
        with wt.lock:
            while True:
                got = self.state.events(job_id, after=wt.cursor, count=5000)
                if not got:
                    break
                for eid, kind, data in got:
                    if kind == "window":
                        wt.count += 1
                        wt.total_ms += float(data.get("ms") or 0.0)
                wt.cursor = got[-1][0]
        return wt

    async def aclose(self) -> None:
        await self.aio.aclose()
        self.rq.close()
