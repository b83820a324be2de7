"""fleet.py --part (robots on separate hosts): spelling, validation against the robot count, what a part spawns."""
from __future__ import annotations

import pytest

from slip_bringup.parts import (
    expected_ready,
    format_missing,
    format_robot_list,
    parse_part,
    parse_robot_list,
    start_warning,
)

KINDS = ("simulator", "controller", "estimator", "consensus")


def test_no_part_is_the_whole_fleet():
    for spec in (None, "", "all"):
        part = parse_part(spec, 5)
        assert part.whole and not part.split and part.world and part.robots == (0, 1, 2, 3, 4)
        assert part.spawns() == [(-1, "world")] + [(r, k) for r in range(5) for k in KINDS]


def test_world_part_spawns_the_world_only():
    part = parse_part("world", 5)
    assert part.world and part.robots == () and part.split
    assert part.spawns() == [(-1, "world")]
    assert part.remote_robots() == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("spec, robots", [
    ("robots=0,1", (0, 1)), ("robots=2-4", (2, 3, 4)), ("robots=4,0,2-3", (0, 2, 3, 4)),
    (" robots = 3 ", (3,)), ("robots=0-4", (0, 1, 2, 3, 4)),
])
def test_robot_parts(spec, robots):
    part = parse_part(spec, 5)
    assert not part.world and part.robots == robots and part.split
    assert part.spawns() == [(r, k) for r in robots for k in KINDS]
    assert part.remote_robots() == [r for r in range(5) if r not in robots]
    assert part.spec == "robots=" + format_robot_list(robots)


@pytest.mark.parametrize("spec, message", [
    ("robots=5", "robot 5 does not exist (the fleet has 5 robots: 0-4)"),
    ("robots=3-7", "robot 5 does not exist"),
    ("robots=1,1", "robot 1 is named twice"),
    ("robots=0-1,1", "robot 1 is named twice"),
    ("robots=4-2", "range 4-2 is empty"),
    ("robots=", "'' is not a robot id"),
    ("robots=a", "'a' is not a robot id"),
    ("robots=-1", "'-1' is not a robot id"),
    ("robot=1", "--part must be 'world' or 'robots=LIST'"),
    ("worlds", "--part must be 'world' or 'robots=LIST'"),
    ("robots", "--part must be 'world' or 'robots=LIST'"),
])
def test_bad_parts_are_one_line_errors(spec, message):
    with pytest.raises(ValueError) as err:
        parse_part(spec, 5)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_robot_list_round_trip():
    for ids in ([0], [0, 1], [0, 2, 3, 4], [1, 3, 5], list(range(10))):
        text = format_robot_list(ids)
        assert parse_robot_list(text, 10) == tuple(ids)
    assert format_robot_list([4, 0, 2, 3]) == "0,2-4"


def test_expected_ready_and_missing_line():
    ready = expected_ready(3, recorded=True)
    assert len(ready) == 3 * 4 + 2 and (-1, "recorder") in ready and (-1, "monitor") in ready
    assert (-1, "recorder") not in expected_ready(3, recorded=False)
    missing = {(2, k) for k in KINDS} | {(1, "estimator"), (-1, "recorder")}
    assert format_missing(missing) == "recorder, robot_1/estimator, robot_2 (all 4 nodes)"
    assert format_missing(set(), world_seen=False) == "world"
    assert format_missing(set()) == "nothing"


def test_a_world_started_without_some_nodes_is_told_with_what_to_do():
    assert start_warning({"event": "started", "missing": []}) is None
    assert start_warning({"event": "started"}) is None
    text = start_warning({"event": "started", "missing": [[6, "consensus"], [7, "simulator"], [7, "controller"],
                                                          [7, "estimator"], [7, "consensus"]]})
    assert "robot_6/consensus, robot_7 (all 4 nodes)" in text and "discovery server" in text
