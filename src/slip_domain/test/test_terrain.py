"""Terrain map: patch lookup, serialisation, constructors, validation."""
import numpy as np
import pytest

from slip_domain.terrain import TerrainMap, load_default_path

# Table II typed again here (row 0 = south first), independent of the module's constant.
TABLE_II = [[0.1, 0.13349, 0.1], [0.09041, 0.1, 0.09041], [0.13349, 0.13349, 0.15680]]


def test_seed_default_geometry_and_table():
    t = TerrainMap.seed_default()
    assert (t.rows, t.cols, t.num_patches) == (3, 3, 9)
    assert (t.x_min, t.y_min, t.x_max, t.y_max) == (-4.5, -4.5, 4.5, 4.5)
    assert t.patch_size == 3.0
    np.testing.assert_array_equal(t.friction, TABLE_II)


def test_lookup_at_patch_centres():
    t = TerrainMap.seed_default()
    # centres by hand: x in {-3, 0, 3} west->east, y in {-3, 0, 3} south->north
    for row, yc in enumerate((-3.0, 0.0, 3.0)):
        for col, xc in enumerate((-3.0, 0.0, 3.0)):
            i = t.patch_at(xc, yc)
            assert i == row * 3 + col
            assert t.patch_friction(i) == TABLE_II[row][col]
            assert t.patch_center(i) == (xc, yc)
            assert t.patch_bounds(i) == (xc - 1.5, yc - 1.5, xc + 1.5, yc + 1.5)
    # a few named corners of the map
    assert t.friction_at(3.0, 3.0) == pytest.approx(0.1568)  # north-east
    assert t.friction_at(-3.0, 0.0) == pytest.approx(0.09041)  # west, middle band
    assert t.friction_at(0.0, -3.0) == pytest.approx(0.13349)  # south, middle column


def test_lookup_on_edges_goes_to_larger_index():
    t = TerrainMap.seed_default()
    assert t.patch_at(-1.5, -3.0) == 1  # interior vertical edge -> east patch
    assert t.patch_at(1.5, -3.0) == 2
    assert t.patch_at(-3.0, -1.5) == 3  # interior horizontal edge -> north patch
    assert t.patch_at(-1.5, -1.5) == 4  # interior corner -> north-east patch
    assert t.patch_at(-4.5, -4.5) == 0  # outer south-west corner belongs to the map
    assert t.patch_at(4.5, 4.5) == 8  # outer north-east edge: clamped, nearest patch
    eps = 1e-12
    assert t.patch_at(-1.5 - eps, -3.0) == 0


def test_lookup_outside_takes_nearest_patch():
    t = TerrainMap.seed_default()
    assert t.patch_at(100.0, -100.0) == 2  # beyond the south-east corner
    assert t.patch_at(-100.0, 0.0) == 3  # west of the middle band
    assert t.patch_at(0.0, 7.0) == 7  # north of the middle column
    assert t.patch_at(-5.0, -5.0) == 0


def test_vectorised_lookup_matches_scalar():
    t = TerrainMap.seed_default()
    rng = np.random.default_rng(3)
    xs, ys = rng.uniform(-6, 6, size=(2, 50, 4))
    idx = t.patch_index(xs, ys)
    mu = t.friction_at(xs, ys)
    assert idx.shape == (50, 4) and mu.shape == (50, 4)
    for i, x, y, m in zip(idx.ravel(), xs.ravel(), ys.ravel(), mu.ravel()):
        assert i == t.patch_at(x, y)
        assert m == t.patch_friction(i)


def test_yaml_round_trip_and_shipped_file(tmp_path):
    t = TerrainMap.random(7, rows=2, cols=4, patch_size=1.5)
    path = tmp_path / "map.yaml"
    t.to_yaml(path)
    back = TerrainMap.from_yaml(path)
    assert (back.x_min, back.y_min, back.patch_size) == (t.x_min, t.y_min, t.patch_size)
    np.testing.assert_array_equal(back.friction, t.friction)
    assert TerrainMap.from_dict(t.to_dict()).to_dict() == t.to_dict()
    shipped = TerrainMap.from_yaml(load_default_path())
    np.testing.assert_array_equal(shipped.friction, TABLE_II)
    assert shipped.to_dict() == TerrainMap.seed_default().to_dict()


def test_random_map_reproducible_and_in_range():
    a = TerrainMap.random(42)
    b = TerrainMap.random(42)
    c = TerrainMap.random(43)
    np.testing.assert_array_equal(a.friction, b.friction)
    assert not np.array_equal(a.friction, c.friction)
    assert np.all((a.friction >= 0.08) & (a.friction <= 0.16))
    assert (a.x_min, a.y_min, a.x_max, a.y_max) == (-4.5, -4.5, 4.5, 4.5)
    g = TerrainMap.random(np.random.default_rng(42))
    np.testing.assert_array_equal(g.friction, a.friction)


def test_uniform_and_distinct():
    u = TerrainMap.uniform(0.2, rows=2, cols=5, patch_size=2.0)
    assert u.is_uniform and u.distinct_frictions() == [0.2]
    assert (u.x_min, u.y_min) == (-5.0, -2.0)
    assert TerrainMap.seed_default().distinct_frictions() == [0.09041, 0.1, 0.13349, 0.1568]
    assert not TerrainMap.seed_default().is_uniform


@pytest.mark.parametrize("kwargs, match", [
    (dict(friction=[[0.1, -0.2]]), "> 0"),
    (dict(friction=[[0.1, float("nan")]]), "finite"),
    (dict(friction=[0.1, 0.2]), "2-D"),
    (dict(friction=[[0.1]], patch_size=0.0), "patch_size"),
    (dict(friction=[[0.1]], x_min=float("inf")), "x_min"),
])
def test_validation(kwargs, match):
    args = dict(x_min=0.0, y_min=0.0, patch_size=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TerrainMap(**args)


def test_bad_queries_raise():
    t = TerrainMap.seed_default()
    with pytest.raises(ValueError, match="out of range"):
        t.patch_friction(9)
    with pytest.raises(ValueError, match="finite"):
        t.patch_at(float("nan"), 0.0)
    with pytest.raises(ValueError, match="missing"):
        TerrainMap.from_dict({"x_min": 0.0})
    with pytest.raises(ValueError, match="mu_range"):
        TerrainMap.random(1, mu_range=(0.2, 0.1))


def test_patch_at_equals_patch_index_everywhere():
    t = TerrainMap.seed_default()
    rng = np.random.default_rng(2)
    xs = np.concatenate([rng.uniform(-7, 7, 2000), np.arange(-6.0, 6.01, 0.5)])     # edges too
    ys = np.concatenate([rng.uniform(-7, 7, 2000), np.arange(-6.0, 6.01, 0.5)[::-1]])
    assert [t.patch_at(x, y) for x, y in zip(xs, ys)] == list(t.patch_index(xs, ys))
    with pytest.raises(ValueError):
        t.patch_at(float("nan"), 0.0)
