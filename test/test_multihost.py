"""Robots on separate hosts, on hosts emulated with network namespaces: A runs the
world part (world, recorder, monitor), B robots 0-1, C robots 2-4; each host has its own address
and its own /dev/shm, so the parts can only talk UDP (test/netns_hosts.py).

Runs use the small ellipse of test_fleet_orchestrator (18 s laps, quadratic features) with an
early first model update, so the ring crosses hosts within a few seconds of sim time. Every wait
is on a condition (a line a part prints, a log line, an exit) with a generous timeout."""
from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from netns_hosts import FLEET, FleetParts, emulated_hosts, host_env
from ros_testing import wait_until

ROOT = Path(__file__).resolve().parents[1]
ELLIPSE = [[round(2.0 * math.cos(2 * math.pi * k / 8), 4), round(1.2 * math.sin(2 * math.pi * k / 8), 4)]
           for k in range(8)]
SMALL = ["--seed", "3", "--set", f"trajectory.via_points={json.dumps(ELLIPSE)}",
         "--set", "trajectory.lap_time=18.0", "--set", "trajectory.ramp_time=2.0", "--set", "estimator.degree=2",
         "--set", "trajectory.start_gap=[3.0, 3.5]", "--set", "estimator.irls_rounds=2"]
# first model update at 10 s of sim time (half a lap), then every 3.6 s
IRLS = ["--strategy", "irls", "--set", "estimator.first_update_laps=0.5", "--set", "estimator.update_laps=0.2"]
FIVE = ["--robots", "5", *SMALL]
THREE = ["--robots", "3", *SMALL]
TWO = ["--robots", "2", *SMALL]
PARTS = (("A", "world"), ("B", "robots=0,1"), ("C", "robots=2"))
PARTS_OF_FIVE = (("A", "world"), ("B", "robots=0,1"), ("C", "robots=2-4"))
PARTS_OF_TWO = (("A", "world"), ("B", "robots=0"), ("C", "robots=1"))
ROBOT_TOPICS = ("encoders", "gps", "imu", "ground_truth", "wheel_cmd", "tracking_status", "actual_path",
                "model_ack", "slip_samples", "local_information", "ring_inbox", "slip_model", "consensus_status")


@pytest.fixture
def three_hosts():
    """Hosts A, B, C on one bridge with multicast (DDS's default discovery works)."""
    yield from emulated_hosts()


@pytest.fixture
def three_hosts_no_multicast():
    """Hosts A, B, C on a network that carries no multicast (static peers or a discovery server)."""
    yield from emulated_hosts(multicast=False)


def printed_table(output: str) -> list[str]:
    """The lap rows of the per-lap tracking-error table a world part (or a single-host fleet.py)
    printed (not those of the course-error table after it)."""
    rows: list[str] = []
    inside = False
    for line in output.splitlines():
        if line.startswith("per-lap mean tracking error"):
            inside, rows = True, []
        elif inside and re.match(r"^\| \d+ \|", line):
            rows.append(line)
        elif inside and not line.startswith("|"):
            inside = False
    return rows


def start_all(parts: FleetParts, layout=PARTS, extra: dict[str, list[str]] | None = None) -> None:
    for host, part in layout:
        parts.start(host, part, *(extra or {}).get(host, []))


def assert_no_node_left(hosts) -> None:
    for name in hosts.names:
        wait_until(lambda name=name: hosts.pids(name) == [], 30, f"no process left on host {name}")


# ------------------------------------------------------------------------------------------------
# the emulated hosts themselves
# ------------------------------------------------------------------------------------------------
UDP_ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
if sys.argv[1] == "listen":
    s.bind(("0.0.0.0", 17999)); s.settimeout(20)
    data, peer = s.recvfrom(100); s.sendto(data, peer)
else:
    s.settimeout(float(sys.argv[3]))
    for _ in range(int(sys.argv[4])):
        s.sendto(b"ping", (sys.argv[2], 17999))
        try:
            print(s.recvfrom(100)[0].decode()); break
        except socket.timeout:
            pass
"""


def test_emulated_hosts_are_separate_hosts_and_always_torn_down(tmp_path):
    from netns import PREFIX, Hosts, cleanup_stale, namespaces_unavailable
    if namespaces_unavailable():
        pytest.skip(f"cannot emulate hosts: {namespaces_unavailable()}")
    script = tmp_path / "echo.py"
    script.write_text(UDP_ECHO)

    def ping(hosts, src: str, dst: str, tries: int = 10) -> str:
        listener = hosts.popen(dst, ["python3", str(script), "listen"], stdout=subprocess.DEVNULL)
        try:
            return hosts.run(src, ["python3", str(script), "send", hosts.address(dst), "0.3", str(tries)],
                             capture_output=True, text=True, timeout=30).stdout.strip()
        finally:
            listener.kill()
            listener.wait()

    with Hosts(("A", "B", "C")) as hosts:
        names = set(hosts.ns.values()) | {hosts.switch}
        assert len({hosts.address(h) for h in "ABC"}) == 3
        assert ping(hosts, "A", "B") == "ping"
        # each host its own /dev/shm: a file made on A is on no other host and not on this machine
        hosts.run("A", ["touch", "/dev/shm/slip_netns_probe"], check=True)
        assert "slip_netns_probe" in hosts.shm_files("A")
        assert "slip_netns_probe" not in hosts.shm_files("B") and not Path("/dev/shm/slip_netns_probe").exists()
        hosts.cut("B")
        assert ping(hosts, "A", "B", tries=3) == "", "B is still reachable with its link cut"
        hosts.restore("B")
        wait_until(lambda: ping(hosts, "C", "B", tries=3) == "ping", 30, "B reachable again")
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names), listed
    # what a crashed run left behind (its pid is gone) is removed by the next one
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = f"{PREFIX}-{dead.pid}-abcdef-A"
    subprocess.run(["ip", "netns", "add", stale], check=True)
    assert stale in cleanup_stale()
    assert stale not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


# ------------------------------------------------------------------------------------------------
# the split run equals the single-host run; the bag on A holds every robot's topics
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_split_run_equals_the_single_host_run_and_records_every_robot(tmp_path, three_hosts):
    from rosbags.highlevel import AnyReader

    from slip_common.typestore import fleet_typestore
    args = [*THREE, *IRLS, "--laps", "0.6"]         # 12.8 s of sim time, one model update
    # the same run on one host (this suite's localhost discovery and domain)
    single = subprocess.run([FLEET, "--out", str(tmp_path / "single"), "--quiet", *args],
                            capture_output=True, text=True, timeout=600,
                            env={k: v for k, v in os.environ.items() if k != "SLIP_FLEET_KEY"})
    assert single.returncode == 0, single.stdout[-3000:] + single.stderr[-3000:]
    parts = FleetParts(three_hosts, tmp_path / "split", [*args, "--quiet"], host_env(three_hosts, 7))
    try:
        before = {h: three_hosts.link_bytes(h) for h in "ABC"}
        start_all(parts)
        codes = parts.wait_exit(300)
        after = {h: three_hosts.link_bytes(h) for h in "ABC"}
    finally:
        parts.stop()
    assert codes == {"A": 0, "B": 0, "C": 0}, parts.outputs()
    ref, got = printed_table(single.stdout), printed_table(parts.output("A"))
    print("\nsingle host:\n" + "\n".join(ref) + "\nthree hosts:\n" + "\n".join(got))
    assert ref and got == ref
    # (the numbers behind the table: the monitor sums poses in batches whose boundaries depend on
    # the order messages arrive in, so the last bits may differ)
    ref_laps = json.loads((tmp_path / "single" / "tracking_errors.json").read_text())["laps"]
    got_laps = json.loads((tmp_path / "split" / "A" / "tracking_errors.json").read_text())["laps"]
    for a, b in zip(ref_laps, got_laps, strict=True):
        for key in ("xy_error_m", "theta_error_rad", "course_error_rad"):
            assert math.isclose(a[key], b[key], rel_tol=1e-9), (key, a, b)
    # the ring crossed the hosts: every robot's model has all three contributors
    for host, robots in (("B", (0, 1)), ("C", (2,))):
        for r in robots:
            assert "contributors [0, 1, 2]" in parts.log(host, f"robot_{r}_controller")
    # B and C spoke over their links (UDP: they share no /dev/shm with A or each other)
    traffic = {h: (after[h]["tx_bytes"] - before[h]["tx_bytes"]) for h in "ABC"}
    print(f"bytes sent per host: {traffic}")
    assert all(v > 100_000 for v in traffic.values()), traffic
    # the bag on A holds every topic of every robot, each with messages
    counts: dict[str, int] = {}
    with AnyReader([tmp_path / "split" / "A" / "bag"], default_typestore=fleet_typestore()) as reader:
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
    wanted = {f"/robot_{r}/{t}" for r in range(3) for t in ROBOT_TOPICS} | {"/clock", "/lockstep/tick", "/world/events"}
    assert wanted <= set(counts), sorted(wanted - set(counts))
    assert all(counts[t] > 0 for t in wanted), {t: counts[t] for t in wanted if not counts[t]}
    assert_no_node_left(three_hosts)


# ------------------------------------------------------------------------------------------------
# B's link is cut mid-run and comes back
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_cut_link_dead_nodes_ring_closes_and_rejoins(tmp_path, three_hosts):
    # step_timeout 10 s: B is declared dead 10 s after the cut. Robot 2 takes the ring's lead from
    # the silent robot 0 after 2 x (round_period 2 s + round_timeout 2 s) = 8 s, before that, and
    # an update gives up after 8 s (update_timeout), so no estimator holds the clock long enough
    # to be declared dead itself (the first update after the link is back may wait for the two
    # halves of the ring to merge).
    args = [*FIVE, *IRLS, "--laps", "1.3", "--no-record", "--keep-going", "--set", "world.step_timeout=10.0",
            "--set", "consensus.round_timeout=2.0", "--set", "estimator.update_timeout=8.0"]
    parts = FleetParts(three_hosts, tmp_path, args, host_env(three_hosts, 8))
    try:
        start_all(parts, PARTS_OF_FIVE)
        parts.wait_output("A", "the world starts the clock", 180, "READY of every node")
        parts.wait_sim_time(1.0)
        three_hosts.cut("B")
        t_cut = time.monotonic()
        b_nodes = [f"robot_{r}/{k}" for r in (0, 1) for k in ("simulator", "estimator")]
        for node in b_nodes:
            parts.wait_output("A", rf"world reported {node} dead", 120, f"{node} declared dead")
        dead_after = time.monotonic() - t_cut
        # the ring closes around robots 0 and 1: C's robots agree on models of their own
        for r in (2, 3, 4):
            wait_until(lambda r=r: "contributors [2, 3, 4]" in parts.log("C", f"robot_{r}_controller"), 180,
                       f"robot {r} adopting a model of robots 2-4 only")
        three_hosts.restore("B")
        t_back = time.monotonic()
        before_restore = parts.output("A")
        for node in b_nodes:
            parts.wait_output("A", rf"world reported {node} rejoined", 120, f"{node} rejoining")
        rejoined_after = time.monotonic() - t_back
        codes = parts.wait_exit(300)
    finally:
        parts.stop()
    print(f"\ncut B: its nodes declared dead {dead_after:.1f} s later; rejoined {rejoined_after:.1f} s after "
          f"the link came back\n{parts.output('A')[-1500:]}")
    assert codes == {"A": 0, "B": 0, "C": 0}, parts.outputs()
    dead = re.findall(r"world reported (\S+) dead", before_restore)
    assert sorted(dead) == sorted(b_nodes), dead
    events = re.findall(r"world reported (\S+) (dead|rejoined)", parts.output("A"))
    last = {node: kind for node, kind in events}
    assert all(kind == "rejoined" for kind in last.values()), events
    run = json.loads((tmp_path / "A" / "run.json").read_text())
    assert run["completed"]
    # back in the ring: after the rejoin, models of all five robots again on both hosts (B was
    # cut before the first update, at 10 s of sim time, so each of its models is from after it)
    dead_at = [float(t) for t in re.findall(r"dead at t = ([\d.]+) s", before_restore)]
    assert max(dead_at) < 10.0, dead_at
    for host, r in (("B", 0), ("C", 2)):
        log = parts.log(host, f"robot_{r}_controller")
        after = log[log.rfind("contributors [2, 3, 4]"):] if host == "C" else log
        assert "contributors [0, 1, 2, 3, 4]" in after, log[-2000:]
    assert_no_node_left(three_hosts)


# ------------------------------------------------------------------------------------------------
# Ctrl-C on one host; a host with the wrong fleet key
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_wrong_key_is_refused_and_ctrl_c_on_a_host_stops_the_run(tmp_path, three_hosts):
    """A and B hold the fleet key, C another one: the ring refuses C's tokens and C refuses
    B's, both say so. Then Ctrl-C on B: B stops its nodes (130), the world's part stops the run
    (1, without --keep-going) and tells C, which stops too (1)."""
    good, bad = tmp_path / "fleet.key", tmp_path / "other.key"
    good.write_text("c2xpcC1mbGVldC10ZXN0LWtleS1vbmU=\n")
    bad.write_text("c2xpcC1mbGVldC10ZXN0LWtleS10d28=\n")
    args = [*TWO, "--strategy", "none", "--laps", "3", "--no-record"]
    parts = FleetParts(three_hosts, tmp_path, args, host_env(three_hosts, 9))
    try:
        start_all(parts, PARTS_OF_TWO, {"A": ["--set", f"key_file={good}"],
                                        "B": ["--set", f"key_file={good}"],
                                        "C": ["--set", f"key_file={bad}"]})
        parts.wait_output("A", "the world starts the clock", 180, "READY of every node")
        for host, r in (("B", 0), ("C", 1)):
            wait_until(lambda host=host, r=r: "rejected a ring token: bad_signature"
                       in parts.log(host, f"robot_{r}_consensus"),
                       60, f"robot {r}'s consensus node on {host} refusing the other host's tokens")
        parts.procs["B"].send_signal(signal.SIGINT)
        codes = parts.wait_exit(120)
    finally:
        parts.stop()
    print("\n" + parts.outputs())
    assert codes == {"A": 1, "B": 130, "C": 1}, parts.outputs()
    assert "part robots=0 stopped (interrupted)" in parts.output("A")
    assert "the world's part stopped the run" in parts.output("C")
    assert "did not stop" not in parts.outputs()
    for host, r in (("B", 0), ("C", 1)):
        log = parts.log(host, f"robot_{r}_consensus")
        assert "another fleet key" in log, log
        assert "signed with the fleet key" in log
    for host in "ABC":
        for path in (tmp_path / host / "logs").iterdir():
            text = path.read_text(errors="replace")
            assert "c2xpcC1mbGVldC10ZXN0LWtleS" not in text, f"a key in {path}"
    assert_no_node_left(three_hosts)


# ------------------------------------------------------------------------------------------------
# discovery without multicast: parts that cannot find each other give up; static peers; a server
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_without_multicast_parts_give_up_naming_what_they_wait_for(tmp_path, three_hosts_no_multicast):
    hosts = three_hosts_no_multicast
    parts = FleetParts(hosts, tmp_path, [*TWO, "--strategy", "none", "--laps", "0.2", "--no-record",
                                         "--peer-timeout", "12"], host_env(hosts, 10))
    try:
        start_all(parts, PARTS_OF_TWO)
        codes = parts.wait_exit(180)
    finally:
        parts.stop()
    assert codes == {"A": 1, "B": 1, "C": 1}, parts.outputs()
    a = parts.output("A")
    # (the monitor waits for the robots' ground truth before it reports READY itself)
    assert "waiting for READY from monitor, robot_0 (all 4 nodes), robot_1 (all 4 nodes)" in a, a
    assert "gave up after 12 s waiting for READY from monitor, robot_0 (all 4 nodes), robot_1 (all 4 nodes)" in a, a
    b = [line for line in parts.output("B").splitlines() if "gave up" in line]
    assert len(b) == 1 and "waiting for world, monitor" in b[0] and "robot_1 (all 4 nodes)" in b[0], b


def _run_small_split(hosts, out: Path, env: dict[str, str], extra: list[str] | None = None) -> str:
    """3 robots, 0.2 laps, unrecorded; returns the world part's output (asserts all exit 0)."""
    return _run_split(hosts, out, env, ["--laps", "0.2", "--peer-timeout", "90", *(extra or [])]).output("A")


def _run_split(hosts, out: Path, env: dict[str, str], args: list[str]) -> FleetParts:
    """3 robots (B: 0 and 1, C: 2), strategy none, unrecorded, with ``args``; the parts once all
    exited 0 (asserted)."""
    parts = FleetParts(hosts, out, [*THREE, "--strategy", "none", "--no-record", *args], env)
    try:
        start_all(parts)
        codes = parts.wait_exit(300)
    finally:
        parts.stop()
    assert codes == {"A": 0, "B": 0, "C": 0}, parts.outputs()
    return parts


@pytest.mark.slow
def test_static_peers_without_multicast(tmp_path, three_hosts_no_multicast):
    """ROS_STATIC_PEERS on a network without multicast; fleet.py enters the environment itself
    and scripts/env.sh picks the static-peers profile (B runs 9 processes, C 5: more than the 4
    that Fast DDS's default transport looks for per peer)."""
    hosts = three_hosts_no_multicast
    env = host_env(hosts, 11, ROS_STATIC_PEERS=";".join(hosts.address(h) for h in "ABC"))
    for key in ("FASTRTPS_DEFAULT_PROFILES_FILE", "SLIP_FLEET_ENV"):
        env.pop(key, None)
    out = _run_small_split(hosts, tmp_path, env)
    assert "all 13 nodes READY" in out, out
    assert printed_table(out), out


@pytest.mark.slow
def test_discovery_server_without_multicast(tmp_path, three_hosts_no_multicast):
    hosts = three_hosts_no_multicast
    server = f"{hosts.address('A')}:11811"
    env = host_env(hosts, 12, ROS_DISCOVERY_SERVER=server)
    with open(tmp_path / "server.out", "w") as log:
        # the `fastdds` tool of the Fast DDS install (the Python wheels ship it too)
        srv = hosts.popen("A", ["fastdds", "discovery", "--server-id", "0", "--udp-address", hosts.address("A"),
                                "--udp-port", "11811"], stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        wait_until(lambda: "Server is running" in (tmp_path / "server.out").read_text(), 60,
                   "the discovery server to start")
        out = _run_small_split(hosts, tmp_path / "run", env)
    finally:
        srv.send_signal(signal.SIGINT)
        try:
            srv.wait(15)
        except subprocess.TimeoutExpired:
            srv.kill()
    assert "all 13 nodes READY" in out, out


# ------------------------------------------------------------------------------------------------
# two fleets on one network, different domains; realtime across hosts
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_two_fleets_in_different_domains_never_meet(tmp_path, three_hosts):
    """Fleet 2 starts and runs to its end on the same hosts while fleet 1 runs. Had they met, fleet
    2's world part would refuse to start (another /clock on its domain) and fleet 1's world would
    have been given READY and step signals of fleet 2's robots.

    Fleet 1 is stopped (Ctrl-C) once fleet 2 is done: it runs in realtime for far longer than
    that takes, so the two overlap whatever the machine's load (a fleet 1 that ran for a fixed
    time once ended before a loaded machine had started fleet 2)."""
    first = FleetParts(three_hosts, tmp_path / "one", [*TWO, "--strategy", "none", "--laps", "20", "--no-record",
                                                      "--realtime"], host_env(three_hosts, 21))
    second = FleetParts(three_hosts, tmp_path / "two", [*TWO, "--strategy", "none", "--laps", "0.2", "--no-record",
                                                       "--seed", "4"], host_env(three_hosts, 22))
    try:
        start_all(first, PARTS_OF_TWO)
        first.wait_output("A", "the world starts the clock", 180, "fleet 1's clock")
        start_all(second, PARTS_OF_TWO)
        second.wait_output("A", "the world starts the clock", 180, "fleet 2's clock")
        codes2 = second.wait_exit(300)
        still_running = {h: p.poll() is None for h, p in first.procs.items()}
        first.stop()
        codes1 = {h: p.returncode for h, p in first.procs.items()}
    finally:
        second.stop()
        first.stop()
    assert all(still_running.values()), f"fleet 1 ended before fleet 2 did: {still_running}\n{first.outputs()}"
    assert codes2 == {"A": 0, "B": 0, "C": 0}, second.outputs()
    # fleet 1 was interrupted: its world's part by the Ctrl-C (130), each robot part by it or by
    # the world's part stopping the run (1), whichever came first
    assert codes1["A"] == 130 and {codes1["B"], codes1["C"]} <= {1, 130}, first.outputs()
    for parts in (first, second):
        assert "all 9 nodes READY" in parts.output("A")      # 2 x 4 robot nodes and the monitor
    run = json.loads((second.out / "A" / "run.json").read_text())
    starts = [e for e in run["events"] if e.get("event") == "started"]
    assert len(starts) == 1 and starts[0]["missing"] == [], run["events"]
    for parts in (first, second):
        assert "another fleet" not in parts.outputs() and "dead" not in parts.output("A"), parts.outputs()


@pytest.mark.slow
def test_realtime_across_hosts(tmp_path, three_hosts):
    """Realtime across hosts: the run ends with its table, the real-time factor and the lag it
    had. How well it tracks is not asserted: in realtime the control lags as far as the machine
    is slow (5 robots on 2 cores under 35-40 % CPU steal once averaged 0.94 m off the path), and
    the lockstep tests above check tracking across hosts."""
    parts = _run_split(three_hosts, tmp_path, host_env(three_hosts, 13), ["--laps", "0.3", "--realtime", "--quiet"])
    out = parts.output("A")
    rows = printed_table(out)
    assert len(rows) == 1, out
    xy = float(rows[0].split("|")[2])
    assert math.isfinite(xy) and xy > 0.0, rows     # the ground truth of every robot reached the table
    assert "real-time factor" in out and "tracking_status lagged /clock" in out
    for host in "BC":
        assert re.search(r"realtime: \d+ of [1-9]\d* robot steps of this part ran on a late command",
                         parts.output(host)), parts.output(host)
