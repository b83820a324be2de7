"""The viewer's pure core: the channels it advertises, the markers it draws, the learned slip map
at a fixed turn, the ring's state, the address it listens on and the shipped layout. Messages are
built and read back with rclpy's own serializer, independent of the rosbags one the core uses."""
from __future__ import annotations

import json
import math
import socket

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from slip_common.topics import FLEET_TOPICS, ROBOT_TOPICS, TOPICS
from slip_domain.terrain import TerrainMap
from slip_estimator.features import FeatureMap
from slip_estimator.msg_conversions import patch_models_to_msg
from slip_estimator.slip_map import PatchModel
from slip_msgs.msg import ConsensusStatus
from slip_view.address import check_free, layout_path, parse_view
from slip_view.bag_view import bag_robots, run_terrain
from slip_view.channels import RING_SCHEMA, all_channels, topic_channels
from slip_view.fleet_view import FleetView
from slip_view.markers import MarkerSpec, marker_array_cdr, viridis
from slip_view.ring import RingView
from slip_view.scene import GAP, slip_grid

TURN = (4.4, 7.6)


def test_every_topic_of_the_table_is_a_channel_with_its_full_definition():
    specs = topic_channels(3)
    assert len(specs) == len(FLEET_TOPICS) + 3 * len(ROBOT_TOPICS)
    names = {s.topic for s in specs}
    assert {"/clock", "/world/terrain_markers", "/robot_2/ground_truth", "/robot_0/ring_inbox"} <= names
    assert "/robot_3/gps" not in names
    odom = next(s for s in specs if s.topic == "/robot_1/ground_truth")
    assert (odom.schema_name, odom.schema_encoding, odom.message_encoding) == ("nav_msgs/msg/Odometry", "ros2msg",
                                                                               "cdr")
    # its own fields first, then every nested type after a separator line
    assert odom.schema.splitlines()[0] == "std_msgs/Header header"
    for nested in ("MSG: std_msgs/Header", "MSG: geometry_msgs/PoseWithCovariance", "MSG: builtin_interfaces/Time"):
        assert nested in odom.schema
    latched = {s.topic for s in specs if s.latched}
    assert {"/world/terrain_markers", "/world/reference_path", "/world/events", "/robot_0/slip_model",
            "/robot_0/actual_path"} <= latched
    assert not latched & {"/clock", "/robot_0/ground_truth", "/robot_0/ring_inbox", "/lockstep/tick"}
    assert len(all_channels(3)) == len(specs) + 3 and len(all_channels(3, slip_map=False)) == len(specs) + 2
    with pytest.raises(ValueError):
        topic_channels(-1)


def test_markers_serialize_to_the_bytes_rclpy_reads():
    specs = [MarkerSpec("a", 0, "delete_all"),
             MarkerSpec("a", 1, "cube", (1.0, -2.0, 0.15), math.pi / 2, (0.7, 0.6, 0.3), (0.1, 0.2, 0.3, 1.0)),
             MarkerSpec("a", 2, "cube_list", scale=(0.5, 0.5, 0.02), points=[(0.0, 0.0, 0.0), (1.0, 2.0, 0.0)],
                        colors=[(1.0, 0.0, 0.0, 1.0), (0.0, 1.0, 0.0, 0.5)]),
             MarkerSpec("b", 3, "text", (0.0, 0.0, 1.0), scale=(0.0, 0.0, 0.3), text="robot_0\nupdate 1")]
    msg = deserialize_message(marker_array_cdr(specs, stamp_ns=12_340_000_000), MarkerArray)
    m = msg.markers
    assert [x.action for x in m] == [3, 0, 0, 0] and [x.type for x in m[1:]] == [1, 6, 9]
    assert m[1].header.frame_id == "map" and (m[1].header.stamp.sec, m[1].header.stamp.nanosec) == (12, 340_000_000)
    assert (m[1].pose.position.x, m[1].pose.position.y, m[1].pose.position.z) == (1.0, -2.0, 0.15)
    assert m[1].pose.orientation.z == pytest.approx(math.sqrt(0.5)) and m[1].pose.orientation.w == pytest.approx(
        math.sqrt(0.5))
    assert [(p.x, p.y) for p in m[2].points] == [(0.0, 0.0), (1.0, 2.0)]
    assert (m[2].colors[1].g, m[2].colors[1].a) == (1.0, 0.5)
    assert m[3].text == "robot_0\nupdate 1" and m[3].ns == "b"
    with pytest.raises(ValueError):
        MarkerSpec("a", 0, "teapot")
    with pytest.raises(ValueError):
        MarkerSpec("a", 0, "cube", (math.nan, 0.0, 0.0))


def test_viridis_runs_from_dark_blue_to_yellow():
    lo, hi = viridis(0.0), viridis(1.0)
    assert lo[2] > lo[0] and lo[2] > lo[1] and hi[0] > 0.9 and hi[1] > 0.85 and hi[2] < 0.2
    assert viridis(-3.0) == lo and viridis(7.0) == hi and viridis(math.nan) == viridis(0.5)


def _linear_model_msg(terrain: TerrainMap, patches, *, update=2, round_id=7):
    """Per patch p: beta_l = 0.01 p + 0.002 wl - 0.001 wr, beta_r = 0.02, alpha = -0.001 wl (seed features,
    degree 1: [1, wl, wr])."""
    features = FeatureMap.seed(1)
    models = {p: PatchModel(p, np.array([[0.01 * p, 0.002, -0.001], [0.02, 0.0, 0.0], [0.0, -0.001, 0.0]]),
                            features, np.array([[0.0, 11.0], [0.0, 11.0]]), 100) for p in patches}
    msg = patch_models_to_msg(models, features, robot=1, round_id=round_id, update=update, irls_iteration=3,
                              contributors=[0, 1], skipped=[])
    # rclpy's serialize_message aligns an empty float64 sequence to 8 bytes, which the fleet's publishers
    # (and rosbags) do not: a non-empty one is laid out alike by all three
    msg.instantaneous_coefficients = [0.0]
    return msg


def test_the_learned_per_patch_map_is_its_slip_at_the_turn_on_each_patch():
    terrain = TerrainMap.seed_default()
    msg = _linear_model_msg(terrain, [0, 4, 8])
    grid = slip_grid(msg, terrain, TURN, 0.25)
    assert grid is not None and grid.size == (3.0, 3.0)
    # patch 0 is the south-west one, 4 the centre, 8 the north-east (row-major from the south)
    assert grid.centres.tolist() == [[-3.0, -3.0], [0.0, 0.0], [3.0, 3.0]]
    expected_l = [0.01 * p + 0.002 * 4.4 - 0.001 * 7.6 for p in (0, 4, 8)]
    assert grid.values[0] == pytest.approx(expected_l, abs=1e-12)
    assert grid.values[1] == pytest.approx([0.02] * 3, abs=1e-12)
    assert grid.values[2] == pytest.approx([-0.0044] * 3, abs=1e-12)
    assert slip_grid(_linear_model_msg(terrain, []), terrain, TURN, 0.25) is None


def test_the_fleet_view_draws_the_newest_model_beside_the_terrain():
    terrain = TerrainMap.seed_default()
    view = FleetView(2, terrain, TURN)
    view.feed("/robot_0/slip_model", serialize_message(_linear_model_msg(terrain, [0, 4, 8], update=2)))
    first = deserialize_message(view.slip_map(), MarkerArray).markers
    assert view.slip_map() is None, "the same model is drawn once"
    view.feed("/robot_1/slip_model", serialize_message(_linear_model_msg(terrain, [4], update=1)))
    assert view.slip_map() is None, "an older model does not replace the newer one"
    assert first[0].action == 3
    cubes = [m for m in first if m.type == 6]
    texts = [m for m in first if m.type == 9]
    assert len(cubes) == 3 and len(texts) == 3
    width = 9.0
    for k, cube in enumerate(cubes):      # beta_l, beta_r, alpha panels east of the 9 m terrain
        assert [p.x for p in cube.points] == pytest.approx([c + (k + 1) * (width + GAP) for c in (-3.0, 0.0, 3.0)])
        assert (cube.scale.x, cube.scale.y) == (3.0, 3.0)
    lo, hi = cubes[0].colors[0], cubes[0].colors[2]
    assert (lo.r, lo.g, lo.b) == pytest.approx(viridis(0.0)[:3]) and (hi.r, hi.g, hi.b) == pytest.approx(
        viridis(1.0)[:3])
    assert "learned beta_l" in texts[0].text and "update 2, round 7, robots [0, 1]" in texts[0].text
    # the robots' state follows the models
    ring = view.ring()
    assert [r["model_update"] for r in ring["robots"]] == [2, 1]
    assert FleetView(2, None).slip_map(force=True) is None


def _token(kind, to, *, key=3, round_id=5, origin=0, hop=1):
    body = {"key": key, "contributors": [0]}
    return json.dumps({"schema": "slip-token", "version": 3, "kind": kind, "round": round_id, "origin": origin,
                       "hop": hop, "to": to, "sender": origin, "ring": [0, 1, 2], "skipped": [],
                       "sum" if kind == "collect" else "result": body})


def _check(value, schema):
    """A small JSON-schema check: types, required keys, items (what RING_SCHEMA uses)."""
    kinds = {"object": dict, "array": list, "integer": int, "number": (int, float), "string": str, "boolean": bool}
    assert isinstance(value, kinds[schema["type"]]), (value, schema)
    if schema["type"] in ("integer", "number"):
        assert not isinstance(value, bool)
    for key in schema.get("required", []):
        assert key in value, key
    for key, sub in schema.get("properties", {}).items():
        if key in value:
            _check(value[key], sub)
    for item in value if schema["type"] == "array" else []:
        _check(item, schema["items"])


def test_the_ring_follows_the_token_and_skips_what_it_cannot_read():
    ring = RingView(3)
    assert ring.summary(0)["holder"] == -1
    ring.on_ring_message(1, _token("collect", 1, hop=1))
    ring.on_ring_message(0, json.dumps({"schema": "slip-token", "kind": "ack", "to": 0, "of": "collect"}))
    state = ring.summary(2_500_000_000)
    assert (state["holder"], state["pass"], state["round"], state["key"], state["hop"]) == (1, "collect", 5, 3, 1)
    assert state["stamp_s"] == pytest.approx(2.5) and state["tokens"] == 2
    assert [r["holds_token"] for r in state["robots"]] == [False, True, False]
    ring.on_ring_message(2, _token("distribute", 2, key=3, hop=4))
    for garbage in ("not json", "[1, 2]", json.dumps({"schema": "other"}), json.dumps(
            {"schema": "slip-token", "kind": "collect", "round": "five"})):
        ring.on_ring_message(0, garbage)
    state = ring.summary(0)
    assert (state["holder"], state["pass"], state["hop"]) == (2, "distribute", 4)
    assert ring.unreadable == 4
    _check(state, RING_SCHEMA)
    ring.on_pose(2, 1.0, 2.0, 0.5)
    markers = ring.robot_markers()
    kinds = [(m.kind, m.id) for m in markers]
    assert kinds == [("delete_all", 0), ("cube", 7), ("text", 8), ("sphere", 9)], kinds
    assert markers[1].position[:2] == (1.0, 2.0) and markers[1].yaw == 0.5


def test_the_fleet_view_reads_the_ring_and_the_status_from_cdr():
    view = FleetView(2)
    view.feed("/robot_1/ring_inbox", serialize_message(String(data=_token("collect", 1))))
    status = ConsensusStatus(robot=0, rounds_completed=4, bytes_sent=1234, retransmissions=2)
    view.feed("/robot_0/consensus_status", serialize_message(status))
    view.feed("/robot_0/slip_model", b"\x00\x01\x00\x00garbage")
    view.feed("/clock", b"\x00\x01\x00\x00" + (7).to_bytes(4, "little") + (5).to_bytes(4, "little"))
    state = view.ring()
    assert state["holder"] == 1 and state["stamp_s"] == pytest.approx(7.000000005)
    assert (state["robots"][0]["rounds_completed"], state["robots"][0]["bytes_sent"],
            state["robots"][0]["retransmissions"]) == (4, 1234, 2)
    assert view.malformed == 1
    _check(state, RING_SCHEMA)


@pytest.mark.parametrize("text, expected", [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                            ("localhost:1", ("localhost", 1)), ("[::1]:8765", ("::1", 8765))])
def test_the_view_address(text, expected):
    assert parse_view(text) == expected


@pytest.mark.parametrize("text", ["port", "127.0.0.1:", "0", "70000", "a b:80"])
def test_a_bad_view_address_is_refused_in_one_line(text):
    with pytest.raises(ValueError, match=r"^--view "):
        parse_view(text)


def test_an_address_in_use_is_refused_before_anything_starts():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(ValueError, match="cannot listen there"):
            check_free("127.0.0.1", s.getsockname()[1])


def test_the_layout_shows_only_what_the_viewer_serves():
    layout = json.loads(layout_path().read_text())
    config = layout["configById"]

    def panels(node):
        return [node] if isinstance(node, str) else panels(node["first"]) + panels(node["second"])
    shown = panels(layout["layout"])
    assert sorted(shown) == sorted(config), "every panel laid out has a configuration and the reverse"
    assert {p.split("!")[0] for p in shown} == {"3D", "Plot", "Table", "RawMessages"}
    served = {s.topic: s for s in all_channels(5)}
    used = set(config["3D!fleet"]["topics"])
    for panel in config.values():
        used |= {p["value"].split(".")[0] for p in panel.get("paths", [])}
        if "topicPath" in panel:
            used.add(panel["topicPath"].split(".")[0])
    assert used <= set(served), sorted(used - set(served))
    assert {"/world/terrain_markers", "/world/reference_path", "/view/slip_map", "/view/robots", "/view/ring",
            "/robot_4/actual_path", "/robot_0/tracking_status"} <= used
    # the fields the panels plot exist in the messages they read
    status_fields = served["/robot_0/tracking_status"].schema.split("=" * 10)[0]
    for panel in config.values():
        for p in panel.get("paths", []):
            field = p["value"].split(".", 1)[1]
            assert f" {field}" in status_fields, field
    assert all(name in RING_SCHEMA["properties"] for name in ("robots", "holder"))
    assert TOPICS


def test_a_bag_names_its_robots_and_its_run_gives_the_terrain(tmp_path):
    assert bag_robots({"custom_data": {"slip.recorder.robots": "3"}}, []) == 3
    assert bag_robots({}, ["/clock", "/robot_0/gps", "/robot_4/gps"]) == 5
    assert bag_robots({}, ["/clock"]) == 0
    bag = tmp_path / "run" / "bag"
    bag.mkdir(parents=True)
    assert run_terrain(bag) is None
    (tmp_path / "run" / "params").mkdir()
    (tmp_path / "run" / "params" / "world.yaml").write_text(
        "/world:\n  ros__parameters:\n    terrain_rows: 2\n    terrain_cols: 1\n    terrain_friction: [0.1, 0.2]\n"
        "    terrain_patch_size: 2.0\n    terrain_origin: [0.0, 0.0]\n    terrain_field: ''\n    robots: 3\n")
    assert run_terrain(bag) == {"terrain_rows": 2, "terrain_cols": 1, "terrain_friction": [0.1, 0.2],
                                "terrain_patch_size": 2.0, "terrain_origin": [0.0, 0.0], "terrain_field": ""}


def test_a_position_aware_map_is_drawn_on_a_grid_over_the_terrain():
    from slip_estimator.position_map import PositionFeatureMap, SpatialBasis

    terrain = TerrainMap.seed_default()
    features = PositionFeatureMap(FeatureMap.full(2), SpatialBasis((-4.5, -4.5, 4.5, 4.5), 4, 4))
    theta = np.zeros((3, features.num_features))
    # the first feature is the first global (not position-modulated) wheel term, zl^2 of the full
    # quadratic with zl = (wl - 5.5) / 5.5: at the turn (4.4, 7.6) zl^2 = 0.04, the same everywhere
    theta[:, 0] = [0.03, -0.02, 0.01]
    model = PatchModel(0, theta, features, np.array([[0.0, 11.0], [0.0, 11.0]]), 500)
    msg = patch_models_to_msg({0: model}, features, robot=0, round_id=3, update=1, irls_iteration=7,
                              contributors=[0], skipped=[])
    msg.instantaneous_coefficients = [0.0]
    grid = slip_grid(msg, terrain, TURN, 0.5)
    assert grid is not None and grid.size == (0.5, 0.5) and grid.centres.shape == (18 * 18, 2)
    assert grid.centres[:, 0].min() == pytest.approx(-4.25) and grid.centres[:, 1].max() == pytest.approx(4.25)
    for k, value in enumerate((0.03, -0.02, 0.01)):
        assert grid.values[k] == pytest.approx(np.full(18 * 18, 0.04 * value), abs=1e-12)


def test_the_busy_topics_are_read_only_while_a_client_watches():
    from slip_view.channels import topics_to_read
    specs = all_channels(2)
    idle = topics_to_read(specs, set())
    assert {"/clock", "/world/terrain_markers", "/world/events", "/robot_1/slip_model", "/robot_0/actual_path",
            "/robot_0/ring_inbox", "/robot_1/consensus_status"} <= idle
    assert not idle & {"/robot_0/gps", "/robot_0/ground_truth", "/lockstep/tick", "/robot_1/slip_samples",
                       "/robot_0/tracking_status"}
    assert topics_to_read(specs, {"/robot_0/gps"}) == idle | {"/robot_0/gps"}
    drawn = topics_to_read(specs, {"/view/robots"}) - idle
    assert drawn == {f"/robot_{r}/{t}" for r in (0, 1) for t in ("ground_truth", "tracking_status")}
    everything = topics_to_read(specs, {s.topic for s in specs})
    assert everything == {s.topic for s in specs if s.source is not None}
