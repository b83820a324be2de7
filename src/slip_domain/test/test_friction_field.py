"""Smooth friction fields, the terrain config spelling, marker cells and the vehicle on a field."""
import math

import numpy as np
import pytest
import yaml

from slip_domain.friction_field import (
    BilinearGridField,
    GaussianBumpField,
    friction_image,
    marker_cells,
    patch_layout,
    terrain_from_config,
    terrain_to_config,
)
from slip_domain.terrain import TerrainMap
from slip_sim.vehicle import VehicleBatch


def test_gaussian_bumps_against_hand_formula():
    f = GaussianBumpField(0.1, [[1.0, -2.0, 0.5, 0.04], [-3.0, 0.0, 2.0, -0.03]])
    assert f.friction_at(1.0, -2.0) == pytest.approx(0.1 + 0.04 + -0.03 * math.exp(-(16 + 4) / 8.0))
    assert f.friction_at(60.0, 60.0) == pytest.approx(0.1, abs=1e-15)
    rng = np.random.default_rng(1)
    xs, ys = rng.uniform(-5, 5, size=(2, 7, 3))
    mu = f.friction_at(xs, ys)
    assert mu.shape == (7, 3)
    for x, y, m in zip(xs.ravel(), ys.ravel(), mu.ravel()):
        ref = 0.1 + 0.04 * math.exp(-((x - 1) ** 2 + (y + 2) ** 2) / 0.5) \
            - 0.03 * math.exp(-((x + 3) ** 2 + y ** 2) / 8.0)
        assert m == pytest.approx(ref, rel=1e-13)
    assert not f.is_uniform and GaussianBumpField(0.2, []).is_uniform
    assert (f.x_min, f.y_min, f.x_max, f.y_max) == (-4.5, -4.5, 4.5, 4.5)


def test_gaussian_bumps_validation():
    with pytest.raises(ValueError, match="<= 0"):
        GaussianBumpField(0.1, [[0, 0, 1, -0.06], [1, 1, 1, -0.05]])
    with pytest.raises(ValueError, match="sigma"):
        GaussianBumpField(0.1, [[0, 0, 0.0, 0.01]])
    with pytest.raises(ValueError, match="rows"):
        GaussianBumpField(0.1, [[0, 0, 1]])
    with pytest.raises(ValueError, match="base"):
        GaussianBumpField(-0.1, [])
    with pytest.raises(ValueError, match="extent"):
        GaussianBumpField(0.1, [], (1, 1, 0, 2))
    with pytest.raises(ValueError, match="finite"):
        GaussianBumpField(0.1, []).friction_at(np.nan, 0.0)


def test_bilinear_grid_nodes_midpoints_linear_fields_and_clamping():
    nodes = np.array([[0.1, 0.12, 0.2], [0.08, 0.1, 0.14]])   # row 0 south
    f = BilinearGridField(-1.0, 2.0, 0.5, nodes)
    assert (f.x_max, f.y_max) == (0.0, 2.5)
    for r in range(2):
        for c in range(3):
            assert f.friction_at(-1.0 + 0.5 * c, 2.0 + 0.5 * r) == pytest.approx(nodes[r, c], abs=1e-15)
    assert f.friction_at(-0.75, 2.25) == pytest.approx(np.mean(nodes[:, :2]))
    # outside: the nearest point of the grid
    assert f.friction_at(-9.0, 2.0) == pytest.approx(0.1)
    assert f.friction_at(9.0, 9.0) == pytest.approx(0.14)
    assert f.friction_at(-0.75, -9.0) == pytest.approx(0.11)
    # a field linear in x and y is reproduced exactly (bilinear interpolation is exact on it)
    xs, ys = np.meshgrid(np.arange(5) * 1.5 - 3.0, np.arange(4) * 1.5 - 3.0)
    lin = BilinearGridField(-3.0, -3.0, 1.5, 0.1 + 0.01 * xs - 0.005 * ys)
    px, py = np.random.default_rng(2).uniform([-3, -3], [3, 1.5], size=(40, 2)).T
    np.testing.assert_allclose(lin.friction_at(px, py), 0.1 + 0.01 * px - 0.005 * py, rtol=1e-13)
    with pytest.raises(ValueError, match="2 x 2"):
        BilinearGridField(0, 0, 1.0, [[0.1, 0.1]])
    with pytest.raises(ValueError, match="> 0"):
        BilinearGridField(0, 0, 1.0, [[0.1, 0.1], [0.1, 0.0]])


def test_config_patch_spelling_unchanged_and_new_kinds(tmp_path):
    fleet = yaml.safe_load(open(__file__.rsplit("/src/", 1)[0] + "/src/slip_bringup/config/fleet.yaml"))
    t = terrain_from_config(fleet["terrain"])
    assert isinstance(t, TerrainMap)
    ref = TerrainMap.seed_default()
    assert (t.x_min, t.y_min, t.patch_size) == (ref.x_min, ref.y_min, ref.patch_size)
    np.testing.assert_array_equal(t.friction, ref.friction)
    assert isinstance(terrain_from_config({**fleet["terrain"], "kind": "patches"}), TerrainMap)
    g = terrain_from_config({"kind": "gaussian_bumps", "extent": [-4.5, -4.5, 4.5, 4.5], "base": 0.1,
                             "bumps": [[0, 0, 1.0, 0.02]]})
    assert isinstance(g, GaussianBumpField) and g.friction_at(0, 0) == pytest.approx(0.12)
    b = terrain_from_config({"kind": "bilinear_grid", "origin": [0, 0], "spacing": 2.0,
                             "friction": [[0.1, 0.2], [0.1, 0.2]]})
    assert isinstance(b, BilinearGridField) and b.friction_at(1.0, 1.0) == pytest.approx(0.15)
    for terrain in (t, g, b):   # round trip
        again = terrain_from_config(terrain_to_config(terrain))
        pts = np.random.default_rng(0).uniform(-5, 5, size=(2, 30))
        np.testing.assert_array_equal(again.friction_at(*pts), terrain.friction_at(*pts))


@pytest.mark.parametrize("cfg, match", [
    ({"kind": "hills"}, "kind must be one of"),
    ({"kind": "gaussian_bumps", "base": 0.1, "bumps": []}, "missing keys: extent"),
    ({"kind": "gaussian_bumps", "extent": [0, 0, 1, 1], "base": 0.1, "bumps": [[1, 2]]}, "rows"),
    ({"kind": "bilinear_grid", "origin": [0, 0], "spacing": 1, "friction": [[0.1, 0.1], [0.1, 0.1]],
      "patch_size": 3}, "unknown keys: patch_size"),
    ({"origin": [0, 0], "friction": [[0.1]]}, "missing keys: patch_size"),
    ({"origin": [0], "patch_size": 1, "friction": [[0.1]]}, "origin must be"),
    ([1, 2], "must be a mapping"),
])
def test_config_errors_are_one_line_value_errors(cfg, match):
    with pytest.raises(ValueError, match=match) as info:
        terrain_from_config(cfg)
    assert "\n" not in str(info.value)


def test_marker_cells_patches_and_field():
    t = TerrainMap.seed_default()
    cells, lo, hi = marker_cells(t)
    assert len(cells) == 9 and (lo, hi) == (0.09041, 0.1568)
    assert [(c.x, c.y) for c in cells[:3]] == [(-3.0, -3.0), (0.0, -3.0), (3.0, -3.0)]
    assert cells[8].mu == 0.1568 and cells[8].label == "patch 8"
    f = GaussianBumpField(0.1, [[1.0, 1.0, 1.0, 0.05]], (-2.0, -1.0, 2.0, 3.0))
    cells, lo, hi = marker_cells(f, 0.5)
    assert len(cells) == 8 * 8
    assert sum(c.size_x * c.size_y for c in cells) == pytest.approx(16.0)
    for c in cells:
        assert c.mu == pytest.approx(float(f.friction_at(c.x, c.y)))
        assert -2.0 < c.x < 2.0 and -1.0 < c.y < 3.0
    assert lo == min(c.mu for c in cells) and hi == max(c.mu for c in cells)
    xs, ys, img = friction_image(f, 5)
    assert img.shape == (5, 5) and img[4, 0] == pytest.approx(float(f.friction_at(-2.0, 3.0)))


def test_patch_layout_of_a_field():
    f = BilinearGridField(-4.5, -4.5, 9.0, [[0.1, 0.2], [0.1, 0.2]])   # mu linear in x
    lay = patch_layout(f, 3, 3)
    assert (lay.rows, lay.cols, lay.patch_size, lay.x_min) == (3, 3, 3.0, -4.5)
    # mean of a linear field over a patch = its value at the patch centre
    np.testing.assert_allclose(lay.friction, np.tile([0.1 + 0.1 / 6, 0.15, 0.2 - 0.1 / 6], (3, 1)),
                               rtol=1e-12)
    seed = TerrainMap.seed_default()
    assert patch_layout(seed) is seed


def test_vehicle_on_fields():
    # a uniform field is the scalar friction exactly
    a = VehicleBatch(2, terrain=GaussianBumpField(0.12, []))
    b = VehicleBatch(2, terrain=0.12)
    for v in (a, b):
        v.step([3.0, 5.0], [7.0, 4.0], 1.0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.omega, b.omega)
    # per element: friction at each element's world position (rotation by hand)
    f = BilinearGridField(-5.0, -5.0, 10.0, [[0.05, 0.25], [0.05, 0.25]])   # 0.15 + 0.02 x
    v = VehicleBatch(1, terrain=f)
    v.set_state(x=0.3, y=-0.2, theta=0.7)
    mu = v.element_friction()
    X = 0.3 + math.cos(0.7) * v.contact.x_e - math.sin(0.7) * v.contact.y_e
    np.testing.assert_allclose(mu[0], 0.15 + 0.02 * X, rtol=1e-12)
    # a very wide bump is locally uniform: the turn's steady slip matches the uniform value
    wide = VehicleBatch(1, terrain=GaussianBumpField(0.1, [[0.0, 0.0, 500.0, 0.05]]))
    flat = VehicleBatch(1, terrain=0.15)
    for v in (wide, flat):
        v.step(3.0, 7.0, 4.0)
    assert wide.v[0] == pytest.approx(flat.v[0], rel=1e-3)
    assert wide.omega[0] == pytest.approx(flat.omega[0], rel=1e-4)
    # and differs clearly from the base friction's
    base = VehicleBatch(1, terrain=0.1)
    base.step(3.0, 7.0, 4.0)
    assert abs(base.v[0] - flat.v[0]) > 0.1 * abs(flat.v[0])


def test_shipped_smooth_field_config():
    cfg = yaml.safe_load(open(__file__.rsplit("/src/", 1)[0] + "/src/slip_bringup/config/smooth_field.yaml"))
    f = terrain_from_config(cfg["terrain"])
    assert isinstance(f, GaussianBumpField) and not f.is_uniform
    X, Y = np.meshgrid(np.linspace(-4.5, 4.5, 61), np.linspace(-4.5, 4.5, 61))
    mu = f.friction_at(X, Y)
    # the same range of friction as the seed's Table II (0.09-0.157), no edges
    assert 0.08 < mu.min() < 0.095 and 0.145 < mu.max() < 0.16
    assert np.max(np.abs(np.diff(mu, axis=1))) < 0.01   # 0.15 m apart: continuous
