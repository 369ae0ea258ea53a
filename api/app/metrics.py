"""Prometheus metrics, read from Redis at scrape time (the API does not see tasks run).

Gauges come straight from RQ and the farm state (queue depths, running and failed tasks, live
workers, jobs by state). Counters and the window-time histogram come from tailing the event
streams of jobs: active ones, and every job created since the process started (so a job that
starts and ends between two scrapes is counted too). Each scrape reads only events after the
last one it saw, so every window, frame and failure counts once per API process (Prometheus
handles the reset when the process restarts).
"""

from __future__ import annotations

import threading
import time
from collections import deque

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily
from rq import Queue
from rq.registry import FailedJobRegistry, StartedJobRegistry

from worker.dispatch import ALL_QUEUES
from worker.state import PREFIX, TERMINAL, FarmState

RATE_WINDOW_S = 60.0
MAX_TRACKED = 20_000


class FarmMetrics:
    def __init__(self, ctx):
        self.ctx = ctx
        self.registry = CollectorRegistry(auto_describe=True)
        self.windows = Counter("hiviz_windows_rendered", "windows rendered and stored",
                               registry=self.registry)
        self.frames = Counter("hiviz_frames_assembled", "frames stitched", registry=self.registry)
        self.failures = Counter("hiviz_task_failures", "failed task attempts by outcome",
                                ["outcome"], registry=self.registry)
        self.window_seconds = Histogram(
            "hiviz_window_render_seconds", "render time of one window of one frame",
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30),
            registry=self.registry)
        self.registry.register(_Gauges(self))
        self._cursors: dict[str, str] = {}
        self._since = time.time()  # jobs created after this are new to us
        self._ended: deque[str] = deque(maxlen=20_000)  # read to their end: never again
        self._ended_set: set[str] = set()
        self._recent: deque[float] = deque()
        self._lock = threading.Lock()

    def tail(self) -> None:
        state = self.ctx.state
        with self._lock:
            active = set(state.active_jobs())
            now = time.time()
            new = set(state.r.zrangebyscore(f"{PREFIX}:jobs", self._since - 5.0, "+inf"))
            self._since = now
            for job_id in active | (new - self._ended_set):
                cursor = self._cursors.get(job_id, "0-0")
                while True:
                    got = state.events(job_id, after=cursor, count=5000)
                    if not got:
                        break
                    for eid, kind, data in got:
                        self._count(eid, kind, data)
                    cursor = got[-1][0]
                self._cursors[job_id] = cursor  # kept: a retried job continues from here
                if job_id not in active and job_id not in self._ended_set:
                    self._ended.append(job_id)
                    self._ended_set.add(job_id)
                elif job_id in active:
                    self._ended_set.discard(job_id)
            while len(self._cursors) > MAX_TRACKED:
                self._cursors.pop(next(iter(self._cursors)))
            self._ended_set &= set(self._ended)
            cutoff = time.time() - RATE_WINDOW_S
            while self._recent and self._recent[0] < cutoff:
                self._recent.popleft()

    def _count(self, eid: str, kind: str, data: dict) -> None:
        if kind == "window":
            self.windows.inc()
            self.window_seconds.observe(float(data.get("ms") or 0.0) / 1000.0)
            self._recent.append(int(eid.split("-")[0]) / 1000.0)  # stream ids are ms stamps
        elif kind == "frame":
            self.frames.inc()
        elif kind == "task" and data.get("outcome") in ("retry", "requeued", "failed"):
            self.failures.labels(data["outcome"]).inc()

    def windows_per_second(self) -> float:
        cutoff = time.time() - RATE_WINDOW_S
        return sum(1 for t in self._recent if t >= cutoff) / RATE_WINDOW_S


class _Gauges:
    def __init__(self, metrics: FarmMetrics):
        self.m = metrics

    def describe(self):
        return []

    def collect(self):
        ctx = self.m.ctx
        depth = GaugeMetricFamily("hiviz_queue_depth", "tasks waiting in a queue", labels=["queue"])
        running = GaugeMetricFamily("hiviz_tasks_running", "tasks being run", labels=["queue"])
        failed = GaugeMetricFamily("hiviz_tasks_failed_registry",
                                   "tasks in RQ's failed registry", labels=["queue"])
        outstanding = 0
        for name in ALL_QUEUES:
            q = Queue(name, connection=ctx.rq)
            queued, started = q.count, StartedJobRegistry(queue=q).count
            outstanding += queued + started
            depth.add_metric([name], queued)
            running.add_metric([name], started)
            failed.add_metric([name], FailedJobRegistry(queue=q).count)
        yield from (depth, running, failed)
        # One unlabelled sample for autoscalers (KEDA reads a metric by name): queued plus
        # running, since queue length alone scales late and scales down under running tasks.
        yield GaugeMetricFamily("hiviz_tasks_outstanding", "tasks queued or running, all queues",
                                value=outstanding)
        yield GaugeMetricFamily("hiviz_workers_live", "workers with a fresh heartbeat",
                                value=len(ctx.state.live_workers()))
        jobs = GaugeMetricFamily("hiviz_jobs", "jobs not yet ended, by state", labels=["state"])
        active = ctx.state.active_jobs()
        p = ctx.r.pipeline(transaction=False)
        for job_id in active:
            p.hget(FarmState.job_key(job_id), "state")
        counts: dict[str, int] = {s: 0 for s in ("queued", "running", "paused")}
        for st in p.execute():
            if st and st not in TERMINAL:
                counts[st] = counts.get(st, 0) + 1
        for st, n in sorted(counts.items()):
            jobs.add_metric([st], n)
        yield jobs
        yield GaugeMetricFamily("hiviz_jobs_recorded", "jobs in the farm state",
                                value=ctx.r.zcard(f"{PREFIX}:jobs"))
        yield GaugeMetricFamily("hiviz_windows_per_second",
                                f"windows stored per second over the last {RATE_WINDOW_S:g} s",
                                value=self.m.windows_per_second())
