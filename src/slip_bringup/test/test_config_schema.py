"""The fleet configuration is the nodes' own declarations: every key maps both ways, bad keys and
values are refused in one line, and the shipped fleet.yaml and docs/parameters.md are generated."""
import pytest
import yaml

from slip_bringup import orchestrator
from slip_bringup.config_schema import FLEET_KEYS, NODE_PARAMS, ROS_BUILTIN_PARAMS, _flatten, declared_by, main, schema
from slip_bringup.fleet_config import (
    default_config,
    load_config,
    make_plan,
    recorder_parameters,
    robot_parameters,
    viewer_parameters,
    world_parameters,
)
from slip_common.params import DERIVED, Param, ParameterValidationError, closest, coerce


def test_the_shipped_yaml_and_the_docs_are_generated_from_the_declarations():
    assert main(["--check"]) == 0, "run: python -m slip_bringup.config_schema --write"


def test_every_key_of_fleet_yaml_is_declared_and_every_declared_key_is_in_fleet_yaml():
    in_yaml = dict(_flatten(yaml.safe_load(default_config().read_text())))
    keys = schema()
    assert set(in_yaml) == set(keys)
    for key, value in in_yaml.items():
        assert value == keys[key].default, key
        # a key is a fleet key, or sets at least one node parameter
        assert declared_by(key) or key in {p.name for p in FLEET_KEYS}, key


def test_every_node_parameter_is_set_by_a_key_derived_by_the_plan_or_left_at_its_default():
    plan = make_plan(load_config())
    built = {"world": world_parameters(plan), "recorder": recorder_parameters(plan, "/tmp/bag"),
             **robot_parameters(plan, 1), "viewer": viewer_parameters(plan)}
    assert set(built) == set(NODE_PARAMS)
    keys = schema()
    for kind, specs in NODE_PARAMS.items():
        names = [p.name for p in specs]
        assert len(names) == len(set(names)), f"{kind} declares a parameter twice"
        by_fleet = {p.name for p in specs if p.config is not None}
        assert set(built[kind]) - set(ROS_BUILTIN_PARAMS) == by_fleet, kind
        for p in specs:
            if p.config not in (None, DERIVED):
                assert p.config in keys, (kind, p.name)
                assert built[kind][p.name] == p.default or kind in ("recorder", "viewer") and p.name == "robots", \
                    (kind, p.name)


def test_a_key_several_nodes_declare_has_one_default_and_one_type():
    by_key: dict[str, list[Param]] = {}
    for specs in NODE_PARAMS.values():
        for p in specs:
            if p.config not in (None, DERIVED):
                by_key.setdefault(p.config, []).append(p)
    shared = {k: v for k, v in by_key.items() if len(v) > 1}
    assert {"control_period", "realtime", "robots", "vehicle.track_spacing", "vehicle.sprocket_radius"} <= set(shared)
    for key, specs in shared.items():
        assert len({repr(p.default) for p in specs}) == 1, key
        assert len({type(p.default) for p in specs}) == 1, key


@pytest.mark.parametrize("key, closest_key", [
    ("controler.k_p", "controller.k_p"),
    ("estimator.irls_round", "estimator.irls_rounds"),
    ("consensus.partial_afte", "consensus.partial_after"),
    ("robot", "robots"),
])
def test_an_unknown_key_is_refused_naming_the_closest_one(key, closest_key):
    with pytest.raises(ValueError, match=rf"^fleet config: '{key}' is not a key \(did you mean '{closest_key}'\?\)$"):
        load_config(None, {key: 3})


def test_a_typo_in_the_file_is_refused_too(tmp_path):
    (tmp_path / "my.yaml").write_text("robots: 2\ncontroler:\n  k_p: 3\n")
    with pytest.raises(ValueError, match=r"'controler.k_p' is not a key \(did you mean 'controller.k_p'\?\)"):
        load_config(tmp_path / "my.yaml")


@pytest.mark.parametrize("override, message", [
    ({"robots": "five"}, "robots must be an integer, got 'five'"),
    ({"robots": 0}, "robots = 0 must be >= 1"),
    ({"laps": -1}, "laps = -1 must be a finite number > 0"),
    ({"controller.k_p": "stiff"}, "controller.k_p must be a number, got 'stiff'"),
    ({"noise.enabled": 1}, "noise.enabled must be true or false, got 1"),
    ({"strategy": "magic"}, "strategy = 'magic' must be one of none, exponential, irls"),
    ({"estimator.wheel_range": [3, 1]}, "needs max > min"),
    ({"trajectory.start_gap": [10, 5]}, "must be auto or \\[min, max\\]"),
    ({"terrain.friction": [[0.1, -0.2]]}, "positive friction"),
    ({"physics_dt": 0.05}, "physics_dt = 0.05 must be <= control_period = 0.02"),
])
def test_an_ill_typed_or_out_of_range_value_is_refused_in_one_line(override, message):
    with pytest.raises(ValueError, match=message) as info:
        load_config(None, override)
    assert "\n" not in str(info.value) and str(info.value).startswith("fleet config: ")


def test_keys_that_only_the_node_declared_before_are_settable_from_the_fleet():
    plan = make_plan(load_config(None, {"consensus.partial_after": 9, "consensus.round_period": 1.5,
                                        "consensus.tick_period": 0.02, "vehicle.track_spacing": 0.6}))
    params = robot_parameters(plan, 0)
    assert (params["consensus"]["partial_after"], params["consensus"]["round_period"],
            params["consensus"]["tick_period"]) == (9.0, 1.5, 0.02)
    # one vehicle key sets the geometry of every node that uses it
    assert {params[k]["track_spacing"] for k in ("simulator", "controller", "estimator")} == {0.6}


def test_a_file_without_some_keys_gets_their_declared_defaults(tmp_path):
    (tmp_path / "my.yaml").write_text("robots: 2\nconsensus:\n  hold_timeout: 1.5\n")
    cfg = load_config(tmp_path / "my.yaml")
    assert cfg["robots"] == 2 and cfg["consensus"]["hold_timeout"] == 1.5
    assert cfg["consensus"]["ack_timeout"] == 0.5 and cfg["estimator"]["irls_rounds"] == 8


def test_coerce_types_like_a_ros_parameter():
    assert coerce(Param("k", 1.0, "d"), 3) == 3.0 and isinstance(coerce(Param("k", 1.0, "d"), 3), float)
    assert coerce(Param("xs", [0.0], "d"), [1, 2.5]) == [1.0, 2.5]
    with pytest.raises(ParameterValidationError, match="must be a list of numbers"):
        coerce(Param("xs", [0.0], "d"), "1, 2")
    with pytest.raises(ParameterValidationError, match="must be an integer, got True"):
        coerce(Param("n", 1, "d"), True)
    assert closest("irls_round", ["irls_rounds", "degree"]) == "irls_rounds"
    assert closest("zzz", ["irls_rounds"]) is None


def test_fleet_py_refuses_a_bad_key_before_starting_anything(capsys):
    assert orchestrator.main(["--set", "controler.k_p=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["fleet.py: fleet config: 'controler.k_p' is not a key (did you mean 'controller.k_p'?)"]
    assert orchestrator.main(["--set", "robots=five"]) == 2
    assert capsys.readouterr().err.strip() == "fleet.py: fleet config: robots must be an integer, got 'five'"


@pytest.mark.parametrize("key,value", [("consensus.weights", "max_degree"),
                                       ("consensus.consensus_tolerance", 1e-12)])
def test_a_removed_key_is_refused_with_why(key, value):
    with pytest.raises(ParameterValidationError, match=f"'{key}' was removed: .*"):
        load_config(None, {key: value})
