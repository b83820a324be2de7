"""Emulated hosts for the multi-host tests: hosts for pytest fixtures over
netns (test_multihost defines the fixtures), and the parts of one fleet run on them.

Three hosts on one bridge: A (world + recorder + monitor), B (robots 0-1), C
(robots 2-4), each with its own address and its own /dev/shm, so the parts can only talk UDP.
emulated_hosts() skips (one line) only where namespaces cannot be created (not root, no `ip`);
it always tears the hosts down, also when a test fails or is interrupted, and remove what a crashed
earlier run left behind.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from netns import Hosts, namespaces_unavailable
from ros_testing import wait_until

ROOT = Path(__file__).resolve().parents[1]
FLEET = str(ROOT / "scripts" / "fleet.py")


def emulated_hosts(**kw) -> Iterator[Hosts]:
    """Hosts A, B, C for a fixture (`yield from emulated_hosts()`), or a one-line skip."""
    reason = namespaces_unavailable()
    if reason:
        pytest.skip(f"cannot emulate hosts: {reason}")
    with Hosts(("A", "B", "C"), **kw) as hosts:
        yield hosts


class FleetParts:
    """The parts of one fleet run on emulated hosts: one fleet.py per host, output in OUT/<host>.out.
    Every part gets the same fleet key (OUT/fleet.key, as a user copies one to each host); a
    part's own --set key_file=... comes later on its command line and wins."""

    def __init__(self, hosts: Hosts, out: Path, args: list[str], env: dict[str, str]) -> None:
        from slip_common.fleet_key import make_key_file

        out.mkdir(parents=True, exist_ok=True)
        self.key_file = out / "fleet.key"
        if not self.key_file.exists():
            make_key_file(self.key_file)
        self.hosts, self.out, self.env = hosts, out, dict(env)
        self.args = ["--set", f"key_file={self.key_file}", *args]
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, host: str, part: str, *extra: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        with open(self.out / f"{host}.out", "w") as log:
            proc = self.hosts.popen(host, [FLEET, "--part", part, "--out", str(self.out / host), *self.args, *extra],
                                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env={**self.env, **(env or {})})
        self.procs[host] = proc
        return proc

    def output(self, host: str) -> str:
        try:
            return (self.out / f"{host}.out").read_text(errors="replace")
        except OSError:
            return ""

    def log(self, host: str, node: str) -> str:
        """A node's log on its host, e.g. log("C", "robot_2_controller")."""
        try:
            return (self.out / host / "logs" / f"{node}.log").read_text(errors="replace")
        except OSError:
            return ""

    def wait_output(self, host: str, pattern: str, timeout: float, what: str) -> re.Match:
        """Until the host's output matches pattern (a regex); fails early if every part exited."""
        found: list[re.Match] = []

        def seen() -> bool:
            m = re.search(pattern, self.output(host))
            if m:
                found.append(m)
                return True
            if self.procs and all(p.poll() is not None for p in self.procs.values()):
                raise AssertionError(f"every part exited before {what}:\n{self.outputs()}")
            return False
        wait_until(seen, timeout, what)
        return found[0]

    def wait_sim_time(self, seconds: float, timeout: float = 180.0) -> None:
        """Until the world's part prints progress at or past `seconds` of sim time."""
        def reached() -> bool:
            times = [float(t) for t in re.findall(r"^\s+t =\s+([\d.]+) /", self.output("A"), re.M)]
            if self.procs["A"].poll() is not None:
                raise AssertionError(f"the world's part exited before t = {seconds:g} s:\n{self.outputs()}")
            return bool(times) and max(times) >= seconds
        wait_until(reached, timeout, f"sim time {seconds:g} s in the world part's progress")

    def wait_exit(self, timeout: float) -> dict[str, int]:
        wait_until(lambda: all(p.poll() is not None for p in self.procs.values()), timeout,
                   f"every part to exit:\n{self.outputs()}", poll=0.2)
        return {h: p.returncode for h, p in self.procs.items()}

    def outputs(self) -> str:
        return "\n".join(f"===== {h}\n{self.output(h)[-3000:]}" for h in self.procs)

    def stop(self) -> None:
        """Ctrl-C to every part still running, then kill (teardown; the hosts' teardown kills the rest)."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def host_env(hosts: Hosts, domain: int, **extra: str) -> dict[str, str]:
    """The environment of a part: discovery on the subnet, its own ROS domain (any: inside the
    namespaces nothing else is on the network), no fleet key unless given."""
    base = {k: v for k, v in os.environ.items() if k != "SLIP_FLEET_KEY"}
    return hosts.env({"ROS_DOMAIN_ID": str(domain), **extra}, base=base)
