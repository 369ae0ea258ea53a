"""A private network of hosts on one machine: network namespaces on a bridge of their own.

Each host is a network namespace with one interface (`eth0`, an address in a private /24) and
loopback. The bridge lives in a further namespace, the *switch*, so the machine's own network
namespace has neither an address in that range nor a route to it: traffic between the hosts
stays inside the namespaces this module made, and a host has no route anywhere else. Cutting a
host off is pulling its cable at the switch (`ip link set ... down` on the switch's port).

Names carry a random tag, so concurrent runs never collide, and `close()` kills every process
left in the namespaces and deletes them (which takes the veth pairs and the bridge along); it is
safe to call more than once and after a failed setup.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

SUBNET = "10.231.7"  # a /24; every address of it lives inside this lab's namespaces


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True, timeout=30)


@dataclass
class Host:
    name: str
    netns: str
    address: str
    switch_port: str
    procs: list[subprocess.Popen] = field(default_factory=list)

    def pids(self) -> list[int]:
        out = ip("netns", "pids", self.netns, check=False).stdout
        return [int(p) for p in out.split()]


class Lab:
    def __init__(self, workdir: Path):
        self.tag = uuid.uuid4().hex[:6]
        self.workdir = workdir
        self.switch = f"hvz-{self.tag}-switch"
        self.hosts: dict[str, Host] = {}
        self._made: list[str] = []  # namespaces, for close()
        self._next = 2

    # -- topology --------------------------------------------------------------------------
    def start(self) -> Lab:
        self._add_netns(self.switch)
        ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        ip("-n", self.switch, "link", "set", "br0", "up")
        return self

    def _add_netns(self, name: str) -> None:
        ip("netns", "add", name)
        self._made.append(name)
        ip("-n", name, "link", "set", "lo", "up")

    def add_host(self, name: str) -> Host:
        netns = f"hvz-{self.tag}-{name}"
        self._add_netns(netns)
        index = self._next
        self._next += 1
        # Interface names are at most 15 bytes: tag (6) + side + index.
        inner, port = f"h{self.tag}{index}", f"s{self.tag}{index}"
        ip("link", "add", inner, "type", "veth", "peer", "name", port)
        ip("link", "set", inner, "netns", netns)
        ip("link", "set", port, "netns", self.switch)
        ip("-n", netns, "link", "set", inner, "name", "eth0")
        address = f"{SUBNET}.{index}"
        ip("-n", netns, "addr", "add", f"{address}/24", "dev", "eth0")
        ip("-n", netns, "link", "set", "eth0", "up")
        ip("-n", self.switch, "link", "set", port, "master", "br0")
        ip("-n", self.switch, "link", "set", port, "up")
        host = Host(name, netns, address, port)
        self.hosts[name] = host
        return host

    def cut(self, host: Host) -> None:
        """Pull the host's cable: its processes live on, unable to reach anyone."""
        ip("-n", self.switch, "link", "set", host.switch_port, "down")

    # -- processes -------------------------------------------------------------------------
    def run(
        self, host: Host, argv: list[str], env: dict[str, str], log_name: str, **popen
    ) -> subprocess.Popen:
        log = open(self.workdir / f"{log_name}.log", "w")  # noqa: SIM115 (lives with the process)
        proc = subprocess.Popen(
            ["ip", "netns", "exec", host.netns, *argv],
            env=env,
            stdout=popen.pop("stdout", log),
            stderr=log,
            stdin=subprocess.DEVNULL,
            **popen,
        )
        host.procs.append(proc)
        return proc

    def call(
        self, host: Host, argv: list[str], env: dict[str, str] | None = None, timeout: float = 60
    ) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["ip", "netns", "exec", host.netns, *argv],
            env=env,
            check=False,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def kill_all(self, host: Host) -> int:
        """SIGKILL every process in the host, as a power cut would; returns how many."""
        pids = host.pids()
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for proc in host.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
        return len(pids)

    def wait_port(self, from_host: Host, address: str, port: int, timeout: float = 30) -> None:
        code = f"import socket; socket.create_connection(({address!r}, {port}), timeout=1).close()"
        deadline = time.monotonic() + timeout
        while True:
            import sys

            if self.call(from_host, [sys.executable, "-c", code], timeout=10).returncode == 0:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"{address}:{port} not reachable from {from_host.name}")
            time.sleep(0.2)

    def logs(self) -> str:
        parts = []
        for path in sorted(self.workdir.glob("*.log")):
            parts.append(f"--- {path.name}\n{path.read_text(errors='replace')[-3000:]}")
        return "\n".join(parts)

    # -- teardown --------------------------------------------------------------------------
    def close(self) -> None:
        for host in self.hosts.values():
            self.kill_all(host)
        for name in reversed(self._made):
            ip("netns", "del", name, check=False)
        self._made.clear()

    def leftovers(self) -> list[str]:
        """Namespaces or links of this lab that still exist (should be none after close)."""
        found = [n for n in ip("netns", "list").stdout.split() if self.tag in n]
        found += [line for line in ip("-o", "link").stdout.splitlines() if self.tag in line]
        return found
