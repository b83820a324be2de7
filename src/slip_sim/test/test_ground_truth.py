"""Steady-state slip surfaces (seed Fig. 3)."""
import math

import numpy as np
import pytest

from slip_sim.ground_truth import load_surface, main, save_surface, slip_surface
from slip_sim.vehicle import TrackedVehicle

R_S, B = 0.0856, 0.606


def test_surface_matches_single_vehicle_runs_and_orientation():
    wl_vals, wr_vals = [2.0, 8.0], [3.0, 6.0, 9.0]
    surf = slip_surface(0.12, wl_vals, wr_vals, settle_time=3.0)
    assert surf["beta_l"].shape == (2, 3)
    assert surf["wheel_l"][1, 0] == 8.0 and surf["wheel_r"][1, 0] == 3.0
    for i, wl in enumerate(wl_vals):
        for j, wr in enumerate(wr_vals):
            veh = TrackedVehicle(terrain=0.12)
            s = veh.step(wl, wr, 3.0)
            assert surf["beta_l"][i, j] == pytest.approx(R_S * wl - (s.u - s.omega * B / 2), abs=1e-9)
            assert surf["beta_r"][i, j] == pytest.approx(R_S * wr - (s.u + s.omega * B / 2), abs=1e-9)
            assert surf["alpha"][i, j] == pytest.approx(math.atan2(s.v, s.u), abs=1e-9)
    # (2, 9) is a left turn: inner left beta < 0, outer > 0, alpha < 0; (8, 3) the opposite
    assert surf["beta_l"][0, 2] < 0 < surf["beta_r"][0, 2] and surf["alpha"][0, 2] < 0
    assert surf["beta_r"][1, 0] < 0 < surf["beta_l"][1, 0] and surf["alpha"][1, 0] > 0
    assert np.all(surf["settle_change"] < 1e-3)


def test_save_load_and_cli(tmp_path):
    surf = slip_surface(0.1, [3.0, 5.0], [3.0, 5.0], settle_time=1.0)
    assert np.all(np.abs(np.diagonal(surf["alpha"])) < 1e-6)  # equal wheels: straight, no slip
    p = tmp_path / "s.npz"
    save_surface(p, surf)
    back = load_surface(p)
    for k in ("beta_l", "beta_r", "alpha", "wheel_l", "wheel_r"):
        np.testing.assert_array_equal(back[k], surf[k])
    assert back["mu"] == 0.1
    out = tmp_path / "cli.npz"
    assert main(["--mu", "0.2", "--out", str(out), "--n", "2", "--settle-time", "1.0"]) == 0
    cli = load_surface(out)
    assert cli["alpha"].shape == (2, 2) and cli["mu"] == 0.2
    assert main(["--mu", "-1", "--out", str(out), "--n", "2"]) == 2


def test_bad_arguments():
    with pytest.raises(ValueError, match="mu"):
        slip_surface(0.0, [1.0], [1.0])
    with pytest.raises(ValueError, match="settle_time"):
        slip_surface(0.1, [1.0], [1.0], settle_time=0.1)
    with pytest.raises(ValueError, match="missing"):
        save_surface("/tmp/never.npz", {"beta_l": 1})
