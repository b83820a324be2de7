"""Exponential slip approximation (docs/model.md section 8) and its identification."""
import math

import numpy as np
import pytest

from slip_controller.exponential import (
    LOCOSIM_MU_0_1,
    ExponentialConstants,
    constants_for_friction,
    exponential_slip,
    fit_exponential,
    load_constants,
    save_constants,
    turning_radius,
)
from slip_domain.terrain import TerrainMap
from slip_offline.identify_exponential import fit_constants, steady_state_sweep

# Locosim's mu = 0.1 constants typed from docs/model.md section 8
LOCO = dict(C1=-1.1280, C2=-8.2517, inner_left=(-0.0476, -1.8231), outer_left=(0.3244, -9.3033),
            inner_right=(-0.0477, 1.8240), outer_right=(0.3232, 9.2790))


def test_fit_recovers_known_constants():
    R = np.arange(0.1, 0.61, 0.05)
    for a, b in ((-1.128, -8.25), (0.32, -9.3), (-0.0477, 1.82), (0.05, 0.3)):
        r = -R if b > 1 else R  # right-turn curves live at R < 0
        got = fit_exponential(r, a * np.exp(b * r))
        assert got == pytest.approx((a, b), rel=1e-8)


def test_fit_with_noise_and_mixed_signs():
    R = np.linspace(0.1, 0.6, 30)
    rng = np.random.default_rng(0)
    y = 0.3 * np.exp(-6.0 * R) + rng.normal(0, 1e-3, R.size)
    a, b = fit_exponential(R, y)
    assert a == pytest.approx(0.3, rel=0.05) and b == pytest.approx(-6.0, rel=0.05)
    y2 = 0.01 * np.exp(-2.0 * R)
    y2[-1] = -1e-4  # values of both signs: no log-linear start, still converges
    a2, b2 = fit_exponential(R, y2)
    assert a2 == pytest.approx(0.01, rel=0.1)
    with pytest.raises(ValueError, match="two distinct"):
        fit_exponential([0.2, 0.2], [1.0, 1.0])


def test_a_fit_asked_to_decay_stays_a_valid_term():
    # alpha of a wide, fast loop at high friction changes sign along R: the free fit grows
    # (the simulator's steady state at mu = 0.596, 0.41 m/s; 1e-3 rad)
    R = np.array([1.6012, 1.7943, 2.0107, 2.2532, 2.5249, 2.8295, 3.1707, 3.5531, 3.9816, 4.4619, 5.0])
    y = 1e-3 * np.array([-0.5603, -0.0556, 0.356, 0.6802, 0.9228, 1.0896, 1.1943, 1.2696, 1.3494,
                         1.4345, 1.5077])
    free = fit_exponential(R, y)
    assert free[1] > 0.0
    a, b = fit_exponential(R, y, decay=-1)
    assert b <= -1.0 / R.max() + 1e-12 and np.isfinite(a)
    ExponentialConstants(a, b, (0.1, -1.0), (0.1, -1.0), (0.1, 1.0), (0.1, 1.0))   # a valid C1, C2
    # no decaying exponential of that rate fits better (a is the least-squares a for it)
    e = np.exp(b * R)
    assert a == pytest.approx(float(e @ y / (e @ e)), rel=1e-6)
    # a fit that already decays is the free fit
    good = 0.3 * np.exp(-6.0 * R[:5] / 5.0)
    assert fit_exponential(R[:5], good, decay=-1) == pytest.approx(fit_exponential(R[:5], good), rel=1e-12)
    assert fit_exponential(-R, 0.3 * np.exp(1.2 * -R), decay=1)[1] == pytest.approx(1.2, rel=1e-8)
    with pytest.raises(ValueError, match="decay"):
        fit_exponential(R, y, decay=2)


def test_model_branches_by_hand():
    c = ExponentialConstants(**LOCO)
    v, w = 0.2, 1.0  # R = 0.2, left turn
    bl, br, al = exponential_slip(v, w, c)
    assert al == pytest.approx(-1.1280 * math.exp(-8.2517 * 0.2))
    assert bl == pytest.approx(-0.0476 * math.exp(-1.8231 * 0.2))
    assert br == pytest.approx(0.3244 * math.exp(-9.3033 * 0.2))
    bl, br, al = exponential_slip(0.2, -1.0, c)  # R = -0.2, right turn
    assert al == pytest.approx(1.1280 * math.exp(-8.2517 * 0.2))
    assert br == pytest.approx(-0.0477 * math.exp(1.8240 * -0.2))
    assert bl == pytest.approx(0.3232 * math.exp(9.2790 * -0.2))
    # straights (|omega| < 1e-5): R = 1e8 sign(v), every term vanishes
    for v in (0.5, -0.5):
        assert exponential_slip(v, 5e-6, c) == pytest.approx((0.0, 0.0, 0.0), abs=1e-300)
    assert float(turning_radius(-0.3, 0.0)) == -1e8 and float(turning_radius(0.3, -1e-6)) == 1e8
    # vectorised, with spins on the spot (R = 0) taking the branch of omega's sign
    bl, br, al = exponential_slip(np.array([0.0, 0.0, 0.3]), np.array([1.0, -1.0, 0.0]), c)
    assert al[0] == pytest.approx(-1.128) and al[1] == pytest.approx(1.128) and al[2] == 0.0
    assert LOCOSIM_MU_0_1 == c


def test_constants_validation_and_yaml_round_trip(tmp_path):
    bad = dict(LOCO, inner_left=(-0.05, 1.8))  # grows on straights
    with pytest.raises(ValueError, match="inner_left"):
        ExponentialConstants(**bad)
    with pytest.raises(ValueError, match="C2"):
        ExponentialConstants(**dict(LOCO, C2=1.0))
    table = {0.1: ExponentialConstants(**LOCO), 0.2: ExponentialConstants(**dict(LOCO, C1=-0.5))}
    p = tmp_path / "c.yaml"
    save_constants(p, table, {"note": "test"}, header="hello")
    back = load_constants(p)
    assert back == table
    assert constants_for_friction(back, 0.16).C1 == -0.5
    assert constants_for_friction(back, 0.149).C1 == -1.128
    with pytest.raises(ValueError, match="empty"):
        constants_for_friction({}, 0.1)
    (tmp_path / "bad.yaml").write_text("constants: {}\n")
    with pytest.raises(ValueError, match="empty"):
        load_constants(tmp_path / "bad.yaml")


def _same_sign_and_magnitude(c: ExponentialConstants):
    ours = c.to_dict()
    for key, ref in LOCO.items():
        for o, r in zip(np.atleast_1d(ours[key]), np.atleast_1d(ref)):
            assert np.sign(o) == np.sign(r), (key, o, r)
            assert 0.2 < abs(o) / abs(r) < 5.0, (key, o, r)  # same order of magnitude


def test_shipped_tables_cover_the_default_map_and_the_seed_one_looks_like_locosim():
    for name in ("seed", "loop"):
        table = load_constants(name)
        assert sorted(table) == TerrainMap.seed_default().distinct_frictions()
        # lower friction, larger side slip at the same radius
        a = [abs(float(exponential_slip(0.5, 0.5, table[mu])[2])) for mu in sorted(table)]
        assert a == sorted(a, reverse=True), name
    _same_sign_and_magnitude(load_constants("seed")[0.1])   # same protocol as Locosim's


def test_identification_on_the_simulator_at_mu_0_1(tmp_path):
    # shortened segments (3 s, last 1 s averaged) to keep the test quick
    sweep = steady_state_sweep(0.1, radii=np.arange(0.1, 0.61, 0.1), segment_time=3.0, average_last=1.0)
    left = sweep["radius"] > 0
    # left turns: inner (left) track beta < 0, outer > 0, body slides outward (alpha < 0)
    assert np.all(sweep["beta_l"][left] < 0) and np.all(sweep["beta_r"][left] > 0)
    assert np.all(sweep["alpha"][left] < 0) and np.all(sweep["alpha"][~left] > 0)
    consts, rms = fit_constants(sweep)
    _same_sign_and_magnitude(consts)
    assert rms["inner_left"] < 0.01 and rms["outer_left"] < 0.02
