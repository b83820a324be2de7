"""Emulated hosts on one machine: Linux network namespaces, veth pairs and a bridge.

Pure Python (stdlib; `ip`, `unshare` and `nsenter` from iproute2/util-linux; needs root). Used by
the multi-host tests (test/netns_hosts.py) and bench/bench_multihost.py.

    with Hosts(("A", "B", "C")) as hosts:
        world = hosts.popen("A", ["scripts/fleet.py", "--part", "world", ...], env=hosts.env())
        hosts.cut("B"); hosts.restore("B")          # unplug / replug B's cable at the switch

Each host is a network namespace with one interface `eth0` (its own address on 10.77.0.0/24,
and a multicast route) whose other end is a port of a bridge in a namespace of its own (the
"switch"), so nothing is added to the machine's own network. With multicast=False the hosts have
no multicast route and the switch forwards no multicast (a network where DDS's default discovery
cannot work: static peers or a discovery server must do it). Each host
also gets its own /dev/shm: a tmpfs in a mount namespace held open by a small holder process,
and every command of that host is entered into both namespaces (nsenter). So two processes on one
host can use Fast DDS shared memory as on a real machine, and processes on different hosts
cannot: they must talk UDP over the bridge.

Names carry this process's pid and a random tag, so parallel runs cannot clash, and
`cleanup_stale()` (called on every setup) removes the namespaces of runs whose process is gone
(a crashed or killed test run). Teardown kills every process left in the namespaces and deletes
them, also on failures and KeyboardInterrupt (a context manager; an atexit hook as a last resort).
"""
from __future__ import annotations

import atexit
import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import time
from typing import Mapping, Sequence

PREFIX = "slipns"
_NAME = re.compile(rf"^{PREFIX}-(\d+)-([0-9a-f]+)-(\w+)$")
SUBNET = "10.77.0"          # host i gets SUBNET.(11 + i)/24
SHM_SIZE = "512m"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def namespaces_unavailable() -> str | None:
    """Why emulated hosts cannot be made here (one line), or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    for tool in ("ip", "unshare", "nsenter", "mount"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed (iproute2 / util-linux)"
    name = f"{PREFIX}-{os.getpid()}-{secrets.token_hex(3)}-probe"
    res = _ip("netns", "add", name, check=False)
    if res.returncode != 0:
        return f"cannot create a network namespace: {res.stderr.strip() or res.returncode}"
    _ip("netns", "del", name, check=False)
    return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _kill_namespace(name: str) -> None:
    """SIGKILL every process in the network namespace, then delete it."""
    res = _ip("netns", "pids", name, check=False)
    for pid in res.stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    _ip("netns", "del", name, check=False)


def cleanup_stale() -> list[str]:
    """Delete the namespaces left by runs whose process no longer exists; returns their names."""
    res = _ip("netns", "list", check=False)
    gone = []
    for line in res.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = _NAME.match(name)
        if m and not _pid_alive(int(m.group(1))):
            _kill_namespace(name)
            gone.append(name)
    return gone


class Hosts:
    """Emulated hosts on one bridge; a context manager that always tears down."""

    def __init__(self, names: Sequence[str] = ("A", "B", "C"), *, multicast: bool = True) -> None:
        if len(set(names)) != len(names) or not all(re.fullmatch(r"[A-Za-z0-9]{1,8}", n) for n in names):
            raise ValueError(f"host names must be distinct, 1-8 letters or digits: {list(names)}")
        self.names = list(names)
        self.multicast = multicast
        self.tag = f"{PREFIX}-{os.getpid()}-{secrets.token_hex(3)}"
        self.switch = f"{self.tag}-sw"
        self.ns = {n: f"{self.tag}-{n}" for n in self.names}
        self.holders: dict[str, subprocess.Popen] = {}
        self._up = False

    # ---- lifecycle ------------------------------------------------------------------------
    def __enter__(self) -> "Hosts":
        self.up()
        return self

    def __exit__(self, *exc) -> None:
        self.down()

    def address(self, name: str) -> str:
        return f"{SUBNET}.{11 + self.names.index(name)}"

    def up(self) -> None:
        cleanup_stale()
        atexit.register(self.down)
        self._up = True
        try:
            _ip("netns", "add", self.switch)
            _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
            # no IGMP snooping: without a querier a snooping bridge may stop flooding the DDS
            # discovery group once memberships age out
            _ip("-n", self.switch, "link", "set", "br0", "type", "bridge", "mcast_snooping", "0")
            _ip("-n", self.switch, "link", "set", "br0", "up")
            _ip("-n", self.switch, "link", "set", "lo", "up")
            for i, name in enumerate(self.names):
                ns = self.ns[name]
                _ip("netns", "add", ns)
                tmp_host, tmp_port = f"sh{self.tag[-6:]}{i}", f"sp{self.tag[-6:]}{i}"
                _ip("link", "add", tmp_host, "type", "veth", "peer", "name", tmp_port)
                _ip("link", "set", tmp_host, "netns", ns)
                _ip("link", "set", tmp_port, "netns", self.switch)
                _ip("-n", ns, "link", "set", tmp_host, "name", "eth0")
                _ip("-n", self.switch, "link", "set", tmp_port, "name", f"port{name}")
                _ip("-n", self.switch, "link", "set", f"port{name}", "master", "br0")
                if not self.multicast:
                    # A network without multicast: the switch forwards none between its ports. (No
                    # multicast route on the host is not enough: Fast DDS picks the interface of
                    # each send itself, IP_MULTICAST_IF, and the kernel needs no route then.)
                    _ip("-n", self.switch, "link", "set", f"port{name}", "type", "bridge_slave", "mcast_flood", "off")
                _ip("-n", self.switch, "link", "set", f"port{name}", "up")
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "addr", "add", f"{self.address(name)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                if self.multicast:
                    _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", "eth0")
                self.holders[name] = self._start_holder(ns)
        except BaseException:
            self.down()
            raise

    def _start_holder(self, ns: str) -> subprocess.Popen:
        """A process that owns the host's mount namespace with a private tmpfs on /dev/shm."""
        script = (f"mount -t tmpfs -o size={SHM_SIZE},mode=1777 slipshm /dev/shm && echo ready && "
                  "exec sleep infinity")
        holder = subprocess.Popen(["ip", "netns", "exec", ns, "unshare", "--mount", "--propagation", "private",
                                   "sh", "-c", script], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, text=True, start_new_session=True)
        line = holder.stdout.readline().strip()
        if line != "ready":
            holder.kill()
            raise RuntimeError(f"could not give host {ns} its own /dev/shm: {line or holder.wait()}")
        holder.stdout.close()
        return holder

    def down(self) -> None:
        if not self._up:
            return
        self._up = False
        for ns in [*self.ns.values(), self.switch]:
            _kill_namespace(ns)
        for holder in self.holders.values():
            try:
                holder.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self.holders.clear()
        atexit.unregister(self.down)

    # ---- running things on a host ------------------------------------------------------------
    def command(self, name: str, argv: Sequence[str]) -> list[str]:
        """argv entered into the host's network and mount namespaces."""
        holder = self.holders[name]
        return ["nsenter", "--target", str(holder.pid), "--net", "--mount", "--", *argv]

    def popen(self, name: str, argv: Sequence[str], **kw) -> subprocess.Popen:
        return subprocess.Popen(self.command(name, argv), **kw)

    def run(self, name: str, argv: Sequence[str], **kw) -> subprocess.CompletedProcess:
        return subprocess.run(self.command(name, argv), **kw)

    @staticmethod
    def env(extra: Mapping[str, str] | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """The environment of a process on an emulated host: discovery over the subnet (the test
        suite keeps its own graph on localhost), no discovery settings inherited unless given."""
        env = {k: v for k, v in (base if base is not None else os.environ).items()
               if k not in ("ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER", "ROS_LOCALHOST_ONLY",
                            "FASTDDS_BUILTIN_TRANSPORTS")}
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        env.update(extra or {})
        return env

    # ---- the network -------------------------------------------------------------------------
    def cut(self, name: str) -> None:
        """Unplug the host: its switch port goes down (the host keeps its address and routes)."""
        _ip("-n", self.switch, "link", "set", f"port{name}", "down")

    def restore(self, name: str) -> None:
        _ip("-n", self.switch, "link", "set", f"port{name}", "up")

    def link_bytes(self, name: str) -> dict[str, int]:
        """Bytes and packets through the host's eth0 so far (its side of the link)."""
        res = _ip("-n", self.ns[name], "-s", "-j", "link", "show", "eth0")
        stats = json.loads(res.stdout)[0]["stats64"]
        return {"rx_bytes": int(stats["rx"]["bytes"]), "tx_bytes": int(stats["tx"]["bytes"]),
                "rx_packets": int(stats["rx"]["packets"]), "tx_packets": int(stats["tx"]["packets"])}

    def pids(self, name: str) -> list[int]:
        """Processes on the host (its network namespace), the /dev/shm holder excluded."""
        res = _ip("netns", "pids", self.ns[name], check=False)
        holder = self.holders.get(name)
        return [int(p) for p in res.stdout.split() if holder is None or int(p) != holder.pid]

    def shm_files(self, name: str) -> list[str]:
        """What is in the host's /dev/shm (Fast DDS segments of its processes)."""
        res = self.run(name, ["ls", "/dev/shm"], capture_output=True, text=True)
        return res.stdout.split()


def wait_for(condition, timeout: float, what: str, poll: float = 0.1) -> None:
    """Poll condition() until it holds; after timeout wall seconds fail saying what was awaited."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"gave up after {timeout:g} s waiting for {what}")
        time.sleep(poll)

