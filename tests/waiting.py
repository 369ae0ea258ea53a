"""Polling for a condition with a deadline, shared by the farm's and the API's tests."""

from __future__ import annotations

import time


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1, logs=lambda: ""):
    """`predicate()`'s first truthy value within `timeout` seconds; else an AssertionError that
    says what was awaited, followed by `logs()` (the processes' output)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{logs()}")
