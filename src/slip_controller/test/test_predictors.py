"""Slip predictors: patch selection, zero default, alpha_dot along the feedforward rate."""
import numpy as np
import pytest

from slip_controller.predictors import LearnedPredictor, NoCompensation, OraclePredictor, SlipPrediction, SlipPredictor
from slip_domain.terrain import TerrainMap


def _quad_model(wl, wr):
    wl, wr = np.asarray(wl), np.asarray(wr)
    return (-0.004 * wl + 0.001 * wr, 0.003 * wr - 0.002 * wl,
            0.01 * wl - 0.02 * wr + 0.001 * wl * wr)


def test_no_compensation_is_zero():
    p = NoCompensation()
    assert isinstance(p, SlipPredictor)
    assert p.predict(3.0, 7.0, 0.4, 0.5, 1.0, 1.0, wheel_l_rate=1.0) == SlipPrediction(0.0, 0.0, 0.0, 0.0)


def test_learned_without_model_predicts_zero():
    terrain = TerrainMap.seed_default()
    p = LearnedPredictor(terrain, {})
    for i in range(terrain.num_patches):
        cx, cy = terrain.patch_center(i)
        out = p.predict(3.0, 7.0, 0.43, 0.57, cx, cy, wheel_l_rate=0.5, wheel_r_rate=-0.3)
        assert (out.beta_l, out.beta_r, out.alpha, out.alpha_dot) == (0.0, 0.0, 0.0, 0.0)


def test_learned_uses_the_patch_model_only_there():
    terrain = TerrainMap.seed_default()
    p = LearnedPredictor(terrain, {4: _quad_model})
    wl, wr = 3.0, 7.0
    cx, cy = terrain.patch_center(4)
    out = p.predict(wl, wr, 0.43, 0.57, cx, cy)
    assert out.beta_l == pytest.approx(-0.004 * wl + 0.001 * wr)
    assert out.beta_r == pytest.approx(0.003 * wr - 0.002 * wl)
    assert out.alpha == pytest.approx(0.01 * wl - 0.02 * wr + 0.001 * wl * wr)
    for other in (0, 3, 5, 8):
        ox, oy = terrain.patch_center(other)
        assert p.predict(wl, wr, 0.43, 0.57, ox, oy).alpha == 0.0
    # replace / remove after a refit
    p.set_model(0, lambda a, b: np.vstack([a * 0 + 0.01, b * 0 + 0.02, a * 0 + 0.03]))
    ox, oy = terrain.patch_center(0)
    assert p.predict(wl, wr, 0.43, 0.57, ox, oy).beta_r == pytest.approx(0.02)
    p.clear_model(4)
    assert p.predict(wl, wr, 0.43, 0.57, cx, cy).alpha == 0.0


def test_learned_alpha_dot_is_gradient_times_rate():
    terrain = TerrainMap.seed_default()

    class Fitted:  # object with predict() returning (3, N), like the IRLS models
        def predict(self, wl, wr):
            return np.vstack(_quad_model(wl, wr))

    p = LearnedPredictor(terrain, {2: Fitted()})
    wl, wr, dl, dr = 4.0, 6.5, 0.7, -1.2
    x, y = terrain.patch_center(2)
    out = p.predict(wl, wr, 0.45, 0.3, x, y, wheel_l_rate=dl, wheel_r_rate=dr)
    expected = (0.01 + 0.001 * wr) * dl + (-0.02 + 0.001 * wl) * dr
    assert out.alpha_dot == pytest.approx(expected, rel=1e-6)


def test_learned_clipping_and_bad_output():
    terrain = TerrainMap.uniform(0.1)
    p = LearnedPredictor(terrain, {0: lambda a, b: (a * 0 + 5.0, b * 0 - 5.0, a)},
                         input_clip=(0.0, 11.0), output_clip=1.0)
    x, y = terrain.patch_center(0)
    out = p.predict(20.0, 3.0, 1.0, -1.0, x, y)
    assert (out.beta_l, out.beta_r, out.alpha) == (1.0, -1.0, 1.0)
    bad = LearnedPredictor(terrain, {0: lambda a, b: (a, b)})
    with pytest.raises(ValueError):
        bad.predict(3.0, 7.0, 0.4, 0.5, x, y)
    with pytest.raises(ValueError):
        LearnedPredictor(terrain, {9: _quad_model})
    with pytest.raises(ValueError):
        p.predict(np.nan, 7.0, 0.4, 0.5, x, y)


def test_oracle_uses_the_friction_of_the_patch():
    terrain = TerrainMap.seed_default()
    seen = []

    def fn(wl, wr, mu):
        seen.append(mu)
        return (mu * wl, mu * wr, mu * (wr - wl))

    p = OraclePredictor(terrain, fn)
    for i in range(terrain.num_patches):
        x, y = terrain.patch_center(i)
        out = p.predict(3.0, 7.0, 0.43, 0.57, x, y, wheel_l_rate=1.0, wheel_r_rate=2.0)
        mu = terrain.friction[i // 3, i % 3]
        assert seen[-1] == mu
        assert out.alpha == pytest.approx(mu * 4.0)
        assert out.alpha_dot == pytest.approx(mu * (2.0 - 1.0))


def test_interpolated_exponential_constants():
    from slip_controller.exponential import interpolate_constants, load_constants

    table = load_constants("loop")
    keys = sorted(table)
    assert interpolate_constants(table, keys[1]) == table[keys[1]]
    assert interpolate_constants(table, 0.01) == table[keys[0]]
    assert interpolate_constants(table, 9.0) == table[keys[-1]]
    mid = 0.5 * (keys[0] + keys[1])
    c = interpolate_constants(table, mid)
    lo, hi = table[keys[0]], table[keys[1]]
    assert c.C1 == pytest.approx(0.5 * (lo.C1 + hi.C1))
    assert c.outer_right[1] == pytest.approx(0.5 * (lo.outer_right[1] + hi.outer_right[1]))


def test_exponential_takes_the_constants_at_the_friction_under_the_robot():
    from slip_controller import exponential
    from slip_controller.predictors import ExponentialPredictor
    from slip_domain.friction_field import GaussianBumpField

    table = exponential.load_constants("loop")
    keys = sorted(table)
    v, w = 0.45, 0.6
    # a patch between two of the table's frictions: interpolated, not the nearest entry
    between = 0.25 * keys[0] + 0.75 * keys[1]
    terrain = TerrainMap(x_min=0.0, y_min=0.0, patch_size=2.0, friction=np.array([[keys[0], between]]))
    pred = ExponentialPredictor(terrain, table)
    out = pred.predict(0.0, 0.0, v, w, 3.0, 1.0)
    nearest = np.asarray(exponential.exponential_slip(v, w, table[keys[1]]), dtype=float)
    got = np.array([out.beta_l, out.beta_r, out.alpha])
    assert not np.allclose(got, nearest)
    assert pred.constants_at(3.0, 1.0) == exponential.interpolate_constants(table, between)
    assert pred.constants_at(1.0, 1.0) == table[keys[0]]
    # a smooth field: the friction at the robot's position, every position its own
    field = GaussianBumpField(0.1, [[0.0, 0.0, 1.0, 0.04]])
    pred = ExponentialPredictor(field, table)
    for x in (0.0, 0.5, 1.0, 50.0):
        mu = float(field.friction_at(x, 0.0))
        assert pred.constants_at(x, 0.0) == exponential.interpolate_constants(table, mu)
    with pytest.raises(ValueError, match="friction_at"):
        ExponentialPredictor(object(), table)


def test_exponential_picks_the_patch_constants():
    from slip_controller import exponential
    from slip_controller.predictors import ExponentialPredictor

    terrain = TerrainMap.seed_default()
    table = exponential.load_constants()
    pred = ExponentialPredictor(terrain, table)
    v, w = 0.45, 0.6
    results = {}
    for i in range(terrain.num_patches):
        x, y = terrain.patch_center(i)
        mu = terrain.patch_friction(i)
        # independent of the predictor: the table entry for this patch's friction
        key = min(table, key=lambda m: abs(m - mu))
        expected = exponential.exponential_slip(v, w, table[key])
        out = pred.predict(0.0, 0.0, v, w, x, y)
        assert (out.beta_l, out.beta_r, out.alpha) == pytest.approx(tuple(float(e) for e in expected))
        results[mu] = out.alpha
    # different friction, different constants (the table is per friction value)
    if len({min(table, key=lambda m: abs(m - mu)) for mu in results}) > 1:
        assert len({round(a, 12) for a in results.values()}) > 1
    # alpha_dot: derivative of the model's alpha along (v_dot, omega_dot)
    x, y = terrain.patch_center(8)
    c = table[min(table, key=lambda m: abs(m - terrain.patch_friction(8)))]
    h = 1e-6
    num = (exponential.exponential_slip(v, w + h * 0.3, c)[2]
           - exponential.exponential_slip(v, w - h * 0.3, c)[2]) / (2 * h)
    out = pred.predict(0.0, 0.0, v, w, x, y, v_dot=0.0, omega_dot=0.3)
    assert out.alpha_dot == pytest.approx(float(num), rel=1e-4, abs=1e-9)


def test_learned_point_path_of_a_patch_model_is_the_array_path():
    """A PatchModel is evaluated in plain floats (PatchModel.predict_point): the same slip and
    alpha_dot as the numpy path, to rounding, inside and outside the fitted wheel-speed range."""
    from slip_estimator.features import FeatureMap
    from slip_estimator.slip_map import PatchModel

    terrain = TerrainMap.seed_default()
    rng = np.random.default_rng(5)
    models = {i: PatchModel(i, rng.normal(size=(3, 10)) * 0.05, FeatureMap.full(3), [[2.0, 8.0], [1.0, 9.0]], 50)
              for i in range(terrain.num_patches)}
    fast = LearnedPredictor(terrain, models)
    # a plain callable has no predict_point: the array path
    slow = LearnedPredictor(terrain, {i: (lambda a, b, m=m: m.predict(a, b)) for i, m in models.items()})
    for _ in range(300):
        wl, wr = rng.uniform(-1.0, 12.0, size=2)
        rl, rr = rng.normal(size=2)
        x, y = rng.uniform(-4.0, 4.0, size=2)
        point = (float(wl), float(wr), 0.4, 0.1, float(x), float(y))
        a = fast.predict(*point, wheel_l_rate=float(rl), wheel_r_rate=float(rr))
        b = slow.predict(*point, wheel_l_rate=float(rl), wheel_r_rate=float(rr))
        np.testing.assert_allclose([a.beta_l, a.beta_r, a.alpha], [b.beta_l, b.beta_r, b.alpha], rtol=1e-12, atol=1e-15)
        # (a central difference over 2 ms: rounding of the slips divided by 2e-3)
        np.testing.assert_allclose(a.alpha_dot, b.alpha_dot, rtol=1e-9, atol=1e-11)
    with pytest.raises(ValueError):
        models[0].predict_point(float("nan"), 3.0)
