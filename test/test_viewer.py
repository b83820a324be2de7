"""The viewer seen by a real Foxglove client: a short recorded fleet with --view, then play.py --view on
its bag, each watched by the Foxglove app's own protocol library (@foxglove/ws-protocol) and CDR
decoder (@foxglove/rosmsg2-serialization), test/foxglove_client/client.mjs. The client subscribes to
every channel; each message must decode with the schema its channel advertised, and what it carries
must be what the bag of the same run holds. A second client that breaks the protocol is answered as
the protocol says while the first goes on receiving."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
from pathlib import Path

import pytest

from ros_testing import free_port, listening, wait_until
from test_fleet_orchestrator import SHORT, _children_of

ROOT = Path(__file__).resolve().parents[1]
CLIENT = ROOT / "test" / "foxglove_client"
ROBOTS = 2
LAPS = 1.3          # past the model update at the end of lap 1 (t = 19 s), so the slip map is drawn


def _client_missing() -> str | None:
    if shutil.which("node") is None or shutil.which("npm") is None:
        return "node and npm are needed for the viewer tests (the Foxglove client runs on node)"
    if not (CLIENT / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        return "the Foxglove client is not installed: ./scripts/setup.sh installs it when npm is on PATH"
    return None


pytestmark = [pytest.mark.slow, pytest.mark.skipif(_client_missing() is not None, reason=_client_missing() or "")]


def watch(port: int, out: Path, proc: subprocess.Popen, *extra: str, timeout: float = 240) -> dict:
    """Run the client against ws://127.0.0.1:port once the port listens; its summary."""
    wait_until(lambda: listening(port) or proc.poll() is not None, 120, f"the viewer listening on {port}")
    assert proc.poll() is None, f"exited with {proc.returncode} before the viewer listened"
    done = subprocess.run(["node", str(CLIENT / "client.mjs"), f"ws://127.0.0.1:{port}", "--out", str(out),
                           "--timeout", str(timeout), *extra], capture_output=True, text=True,
                          timeout=timeout + 60)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def received(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line]


def field_names(definition: str) -> list[str]:
    """The top-level fields of a ROS 2 message definition (before the first nested type), in order."""
    names = []
    for line in definition.split("=" * 80)[0].splitlines():
        line = line.split("#", 1)[0].strip()
        if line and "=" not in line:        # (constants are no fields)
            names.append(line.split()[1])
    return names


def conforms(value, schema: dict) -> bool:
    """A small JSON-schema check (types, required keys, items): what the ring's schema uses."""
    kinds = {"object": dict, "array": list, "integer": int, "number": (int, float), "string": str, "boolean": bool}
    if not isinstance(value, kinds[schema["type"]]) or (schema["type"] in ("integer", "number")
                                                        and isinstance(value, bool)):
        return False
    if schema["type"] == "object":
        return all(k in value for k in schema.get("required", [])) and all(
            conforms(value[k], sub) for k, sub in schema.get("properties", {}).items() if k in value)
    if schema["type"] == "array":
        return all(conforms(v, schema["items"]) for v in value)
    return True


def bag_truth(bag: Path) -> dict[tuple[str, int], tuple[float, float, float, float]]:
    """(topic, header stamp ns) -> (x, y, qz, qw) of every ground-truth message in the bag."""
    from slip_recording.bag_reader import iter_messages
    out = {}
    for topic, _, msg in iter_messages(bag, lambda t: t.endswith("/ground_truth")):
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        out[(topic, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)] = (p.x, p.y, q.z, q.w)
    return out


def bag_models(bag: Path) -> list:
    from slip_recording.bag_reader import iter_messages
    return [msg for _, _, msg in iter_messages(bag, lambda t: t.endswith("/slip_model"))]


def stamp_ns(message: dict) -> int:
    stamp = message["header"]["stamp"]
    return int(stamp["sec"]) * 1_000_000_000 + int(stamp["nanosec"])


def check_against_the_bag(summary: dict, messages: list[dict], bag: Path, *, to_the_end: bool) -> None:
    """Every channel advertised and delivered, each message decoded with its channel's schema, the
    ground truth and the robots' scene equal to the bag's poses, the slip map a model of the bag
    (``to_the_end``: the client watched the whole run, so the last map is of the bag's last model)."""
    from slip_view.channels import all_channels
    specs = {s.topic: s for s in all_channels(ROBOTS)}
    channels = {c["topic"]: c for c in summary["channels"]}
    assert summary["subprotocol"] == "foxglove.sdk.v1"
    assert set(channels) == set(specs), sorted(set(channels) ^ set(specs))
    for topic, c in channels.items():
        spec = specs[topic]
        assert (c["schema"], c["schemaEncoding"], c["encoding"]) == (
            spec.schema_name, spec.schema_encoding, spec.message_encoding), topic
        assert c["count"] > 0 and c["errors"] == 0, c
    assert not [m for m in messages if "error" in m], [m for m in messages if "error" in m][:3]
    # each decoded message has exactly the fields its advertised definition names, in order
    fields = {t: field_names(s.schema) for t, s in specs.items() if s.schema_encoding == "ros2msg"}
    ring_schema = json.loads(specs["/view/ring"].schema)
    for m in messages:
        if m["topic"] in fields:
            assert list(m["message"]) == fields[m["topic"]], m["topic"]
        else:
            assert conforms(m["message"], ring_schema), m["message"]
    truth = bag_truth(bag)
    poses = [m for m in messages if m["topic"].endswith("/ground_truth")]
    assert len(poses) > 100
    for m in poses:
        p, q = m["message"]["pose"]["pose"]["position"], m["message"]["pose"]["pose"]["orientation"]
        assert (p["x"], p["y"], q["z"], q["w"]) == pytest.approx(truth[(m["topic"], stamp_ns(m["message"]))],
                                                                  abs=1e-12), m["topic"]
    # the robots' scene: every box stands on a pose of the bag's ground truth
    bag_poses = {(round(x, 9), round(y, 9)) for (x, y, _, _) in truth.values()}
    boxes = [mk for m in messages if m["topic"] == "/view/robots" for mk in m["message"]["markers"] if mk["type"] == 1]
    assert boxes
    for box in boxes:
        position = box["pose"]["position"]
        assert (round(position["x"], 9), round(position["y"], 9)) in bag_poses
    # the slip map: one cube per valid patch of the model of the bag it names, in each of three panels
    models = bag_models(bag)
    last_map = [m for m in messages if m["topic"] == "/view/slip_map"][-1]["message"]["markers"]
    titles = [mk["text"] for mk in last_map if mk["type"] == 9]
    assert len(titles) == 3 and "learned beta_l" in titles[0], titles
    drawn = [m for m in models if f"update {m.update}, round {m.round}," in titles[0]]
    assert drawn, (titles[0], [(m.update, m.round) for m in models])
    newest = max(models, key=lambda m: (m.update, m.irls_iteration, m.round))
    assert not to_the_end or (drawn[0].update, drawn[0].round) == (newest.update, newest.round)
    valid = [int(p.patch) for p in drawn[0].patches if p.valid]
    cube_lists = [mk for mk in last_map if mk["type"] == 6]
    assert len(cube_lists) == 3 and all(len(c["points"]) == len(valid) for c in cube_lists), (valid, cube_lists)
    # the ring's state: a token was seen going round, and the robots' models were seen
    ring = [m["message"] for m in messages if m["topic"] == "/view/ring"]
    assert any(r["holder"] in range(ROBOTS) and r["pass"] in ("collect", "distribute") for r in ring)
    assert any(all(robot["model_update"] >= 0 for robot in r["robots"]) for r in ring), ring[-1]


@pytest.fixture(scope="module")
def viewed_run(tmp_path_factory):
    """A short recorded fleet with --view, watched by a good client, one that breaks the protocol and
    one that stops reading (the run must end as without them: the fleet never waits for a client)."""
    out = tmp_path_factory.mktemp("viewer") / "run"
    port = free_port()
    args = [str(ROOT / "scripts" / "fleet.py"), "--strategy", "irls", "--laps", str(LAPS), "--out", str(out),
            *SHORT, "--view", str(port)]
    args.remove("--no-record")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stalled = None
    try:
        wait_until(lambda: listening(port) or proc.poll() is not None, 120, f"the viewer listening on {port}")
        # a client that subscribes to everything and then reads nothing, for the whole run
        stalled = subprocess.Popen(["node", str(CLIENT / "client.mjs"), f"ws://127.0.0.1:{port}", "--stall",
                                    "--timeout", "600"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        summary = watch(port, out / "client.jsonl", proc, "--abuse", "--linger", "600")
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
        if stalled is not None:
            stalled.kill()
            stalled.wait()
    print(output[-2500:])
    return out, proc.returncode, output, summary


def test_a_fleet_with_the_viewer_serves_what_the_bag_records(viewed_run):
    out, status, output, summary = viewed_run
    assert status == 0, output[-3000:]
    assert "viewer: Foxglove WebSocket on ws://localhost:" in output
    assert summary["reason"] == "server closed", summary["reason"]       # the viewer stopped with the fleet
    assert _children_of(out) == [], "node processes (the viewer among them) left behind"
    check_against_the_bag(summary, received(out / "client.jsonl"), out / "bag", to_the_end=True)
    # the server's time is the fleet's sim time, up to the run's end
    duration = json.loads((out / "run.json").read_text())["sim_time_s"]
    assert summary["server_time_messages"] > 10
    assert int(summary["last_server_time"]) * 1e-9 == pytest.approx(duration, abs=0.5)
    print(f"\nclient received {summary['bytes_received']} bytes in {summary['listen_wall_s']:.1f} s "
          f"({summary['bytes_received'] / max(summary['listen_wall_s'], 1e-9) / 1e3:.0f} kB/s), "
          f"{sum(c['count'] for c in summary['channels'])} messages on {len(summary['channels'])} channels")


def test_a_client_that_breaks_the_protocol_is_answered_and_the_others_are_served_on(viewed_run):
    _, status, output, summary = viewed_run
    assert status == 0, output[-3000:]
    abuse = summary["abuse"]
    assert abuse is not None and abuse["open_before_drop"], "the server closed the misbehaving client at once"
    statuses = abuse["statuses"]
    assert all(s["level"] == 2 for s in statuses), statuses            # 2: error
    said = " | ".join(s["message"] for s in statuses)
    assert said.count("Invalid message") >= 3 and "Unknown channel ID: 987654321" in said, said
    assert summary["after_abuse"] > 50, "the good client stopped receiving after the other one misbehaved"


def test_play_with_the_viewer_serves_the_bag_with_its_time(viewed_run, tmp_path):
    out, status, output, _ = viewed_run
    assert status == 0, output[-3000:]
    port = free_port()
    proc = subprocess.Popen([str(ROOT / "scripts" / "play.py"), str(out / "bag"), "--view", str(port), "--rate",
                             "2", "--loop"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        summary = watch(port, tmp_path / "client.jsonl", proc, "--linger", "3")
        assert proc.poll() is None, "the player ended while it looped"
        proc.send_signal(signal.SIGINT)
        played, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, played[-3000:]
    assert "play: viewer: Foxglove WebSocket on ws://localhost:" in played, played[-3000:]
    check_against_the_bag(summary, received(tmp_path / "client.jsonl"), out / "bag", to_the_end=False)
    # the server's time is the bag's
    meta = (out / "bag" / "metadata.yaml").read_text()
    assert "nanoseconds_since_epoch" in meta
    duration = json.loads((out / "run.json").read_text())["sim_time_s"]
    assert 0 < int(summary["last_server_time"]) * 1e-9 <= duration + 0.05
    leftover = subprocess.run(["pgrep", "-f", "slip-play-"], capture_output=True, text=True).stdout
    assert not leftover.strip(), f"the viewer outlived the player: {leftover}"
    assert math.isfinite(summary["listen_wall_s"])


def _viewer_of(out: Path) -> list[int]:
    return [int(line.split()[0]) for line in _children_of(out) if "viewer.yaml" in line]


def test_a_viewer_that_ends_leaves_the_run_going(tmp_path, clock_watcher):
    out, port = tmp_path / "run", free_port()
    proc = subprocess.Popen([str(ROOT / "scripts" / "fleet.py"), "--strategy", "none", "--laps", "0.4", "--out",
                             str(out), *SHORT, "--robots", "1", "--view", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(lambda: listening(port) or proc.poll() is not None, 120, f"the viewer listening on {port}")
        clock_watcher.wait_sim_time(1.0, proc)
        for pid in _viewer_of(out):
            os.kill(pid, signal.SIGKILL)
        output, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    assert proc.returncode == 0, output[-3000:]
    assert "fleet: the viewer ended (exit code -9); the run goes on without it" in output, output[-3000:]
    assert json.loads((out / "run.json").read_text())["completed"] is True
    assert _children_of(out) == []


def test_a_port_in_use_stops_the_run_before_anything_starts(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run([str(ROOT / "scripts" / "fleet.py"), "--out", str(tmp_path / "run"), *SHORT,
                               "--view", f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"fleet.py: --view 127.0.0.1:{port}: cannot listen there (Address already in use); choose another port "
        "with --view [HOST:]PORT"], done.stderr
    assert not (tmp_path / "run").exists()
