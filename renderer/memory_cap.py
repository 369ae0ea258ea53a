"""A process's private-memory cap, for the processes that run on untrusted or unbounded input: a
farm work horse (worker/tasks.py) and the ingest parser's child (renderer/ingest/sandbox.py)."""

from __future__ import annotations

import resource


def cap_private_memory(extra_bytes: int) -> None:
    """Cap this process's data segment at its current size plus `extra_bytes`. RLIMIT_DATA
    counts private writable memory (heap and anonymous maps, not memory-mapped files such as a
    scene pack), so what the process inherited is not charged to it; an allocation past the cap
    raises MemoryError, in Python and in the core (std::bad_alloc)."""
    with open("/proc/self/status") as f:
        data = next((int(line.split()[1]) * 1024 for line in f if line.startswith("VmData:")), 0)
    hard = resource.getrlimit(resource.RLIMIT_DATA)[1]
    limit = data + extra_bytes
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (limit, hard))
