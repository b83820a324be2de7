"""Random scenarios: seeded, drivable loops inside the map, complete fleet configs."""
from dataclasses import asdict

import numpy as np
import pytest

from slip_bringup.fleet_config import load_config, make_plan
from slip_controller.lyapunov import wheel_speeds
from slip_domain.terrain import TerrainMap
from slip_offline.scenarios import (
    FRICTION_RANGE,
    LAPS,
    MARGIN,
    MIN_TURN_RADIUS,
    WHEEL_SPEEDS,
    generate,
    generate_many,
    loop_problem,
)
from slip_sim.vehicle import VehicleParams

SCENARIOS = generate_many(12, study_seed=3)


def test_a_scenario_depends_on_its_index_and_study_seed_only():
    assert asdict(generate(7, 3)) == asdict(SCENARIOS[7])
    assert asdict(generate(7, 4)) != asdict(SCENARIOS[7])
    assert len({s.name for s in SCENARIOS}) == len(SCENARIOS)
    assert {s.kind for s in SCENARIOS} == {"patches", "gaussian_bumps"}
    with pytest.raises(ValueError):
        generate(-1)


def _map_bounds(s):
    te = s.terrain
    if te["kind"] == "patches":
        rows, cols = len(te["friction"]), len(te["friction"][0])
        x0, y0 = te["origin"]
        return x0, y0, x0 + cols * te["patch_size"], y0 + rows * te["patch_size"]
    return tuple(te["extent"])


@pytest.mark.parametrize("scenario", SCENARIOS, ids=lambda s: s.name)
def test_every_loop_is_drivable_inside_its_map(scenario):
    plan = make_plan(scenario.config())
    tr, terrain = plan.trajectory, plan.terrain
    ref = tr.sample(tr.ramp_time + np.arange(0.0, tr.lap_time, 0.01))
    x, y = np.asarray(ref.x), np.asarray(ref.y)
    bx0, by0, bx1, by1 = _map_bounds(scenario)
    # inside the map with the margin, and inside the square the robots are told
    assert x.min() >= bx0 + MARGIN - 1e-9 and x.max() <= bx1 - MARGIN + 1e-9
    assert y.min() >= by0 + MARGIN - 1e-9 and y.max() <= by1 - MARGIN + 1e-9
    ex0, ey0, ex1, ey1 = scenario.extent
    assert ex1 - ex0 == pytest.approx(ey1 - ey0, abs=1e-9)
    assert ex0 < x.min() and x.max() < ex1 and ey0 < y.min() and y.max() < ey1
    # turns and sprocket speeds of the seed's loop
    v, w = np.asarray(ref.v), np.asarray(ref.omega)
    assert np.min(np.abs(v) / np.maximum(np.abs(w), 1e-12)) >= MIN_TURN_RADIUS
    p = VehicleParams()
    wl, wr = wheel_speeds(v, w, p.track_spacing, p.sprocket_radius)
    assert WHEEL_SPEEDS[0] <= min(wl.min(), wr.min()) and max(wl.max(), wr.max()) <= WHEEL_SPEEDS[1]
    assert loop_problem(scenario.via_points, scenario.lap_time, (bx0, by0, bx1, by1), scenario.terrain) is None
    # the ground the robots drive on stays in the drawn friction range
    mu = terrain.friction_at(x, y)
    assert FRICTION_RANGE[0] <= mu.min() and mu.max() <= FRICTION_RANGE[1]
    if isinstance(terrain, TerrainMap):
        assert 2 <= terrain.rows <= 6 and 2 <= terrain.cols <= 6 and 1.5 <= terrain.patch_size <= 4.5
        assert np.unique(mu).size >= 2
    assert 3 <= scenario.robots <= 5 and scenario.laps == LAPS == plan.config["laps"]


def test_a_scenario_file_is_a_fleet_config_of_the_same_fleet(tmp_path):
    s = SCENARIOS[2]
    path = tmp_path / f"{s.name}.yaml"
    path.write_text(s.to_yaml())
    from_file = make_plan(load_config(path, {"strategy": "irls_position"}))
    direct = make_plan(s.config(strategy="irls_position"))
    assert from_file.config == direct.config
    assert np.array_equal(from_file.trajectory.via_points, np.array(s.via_points))
    assert np.array_equal(from_file.phases, direct.phases)
    assert from_file.config["estimator"]["map_extent"] == list(s.extent)


def test_loop_problem_names_what_is_wrong():
    region = (-5.0, -5.0, 5.0, 5.0)
    circle = [(3.0 * np.cos(a), 3.0 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
    assert loop_problem(circle, 35.0, region) is None
    assert loop_problem(circle, 35.0, (-2.0, -5.0, 5.0, 5.0)) == "leaves the map"
    assert "sprocket speeds" in loop_problem(circle, 12.0, region)      # 1.6 m/s
    small = [(0.35 * x / 3.0, 0.35 * y / 3.0) for x, y in circle]
    assert "tighter" in loop_problem(small, 8.0, region)
    eight = [(3.0 * np.sin(a), 1.5 * np.sin(2 * a)) for a in np.linspace(0, 2 * np.pi, 16, endpoint=False)]
    assert loop_problem(eight, 40.0, region) == "crosses itself"
    one_patch = {"kind": "patches", "origin": [-5.0, -5.0], "patch_size": 10.0, "friction": [[0.2]]}
    assert loop_problem(circle, 35.0, region, one_patch) == "stays on one friction"
