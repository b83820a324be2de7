"""The identification command (slip_offline.identify_exponential): the fleet config's frictions and
loop, and the shipped tables it regenerates."""
import numpy as np
import pytest
import yaml

from slip_bringup.fleet_config import default_config, load_config, make_plan
from slip_controller.exponential import CONSTANT_TABLES, ExponentialConstants, default_constants_path, load_constants
from slip_offline.identify_exponential import exact_sweep, identify, loop_operating_point, main, steady_state_sweep

# The identification is an iterative least-squares fit of a simulated sweep: the same command gives
# constants that differ in the 9th digit across CPUs and BLAS builds (5e-9 relative seen). A real
# change of the protocol moves them by far more: 0.1 % more speed, 0.1 % larger radii or 0.1 % more
# friction each moved some constant by 1e-3 to 2e-3 relative (measured at mu = 0.1). 1e-6 sits
# 200x above the first and 1000x below the second.
IDENTIFICATION_RTOL = 1e-6


def assert_constants_close(got: ExponentialConstants, want: ExponentialConstants, rtol: float) -> None:
    g, w = got.to_dict(), want.to_dict()
    assert g.keys() == w.keys()
    for key in w:
        np.testing.assert_allclose(np.atleast_1d(g[key]), np.atleast_1d(w[key]), rtol=rtol, atol=0, err_msg=key)



def test_the_frictions_are_those_of_the_config_terrain(tmp_path, capsys):
    cfg = yaml.safe_load(default_config().read_text())
    cfg["terrain"]["friction"] = [[0.2, 0.25], [0.25, 0.2]]
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "ident.yaml"
    assert main(["--config", str(tmp_path / "my.yaml"), "--out", str(out),
                 "--segment-time", "2.0", "--average-last", "0.5"]) == 0
    assert "frictions 0.2, 0.25" in capsys.readouterr().out
    table = load_constants(out)
    assert sorted(table) == [0.2, 0.25]
    # more friction, less side slip at the same radius
    assert abs(table[0.25].C1) < abs(table[0.2].C1)


def test_loop_protocol_operating_point_and_shipped_table(tmp_path):
    tr = make_plan(load_config()).trajectory
    speed, radii = loop_operating_point(tr)
    t = tr.ramp_time + np.arange(0.0, tr.lap_time, 0.01)
    v = tr.sample(t, 0.0).v
    assert np.percentile(v, 25) < speed < np.percentile(v, 75)
    assert len(radii) == 11 and list(radii) == sorted(radii) and 0.5 < radii[0] < 1.5 and radii[-1] == 5.0
    # the shipped loop table is what its protocol gives (here at one friction, full segments)
    out = tmp_path / "loop.yaml"
    assert main(["--protocol", "loop", "--mu", "0.1", "--out", str(out)]) == 0
    assert_constants_close(load_constants(out)[0.1], load_constants("loop")[0.1], IDENTIFICATION_RTOL)
    # ... and by the same command: the protocol recorded in both files is the same
    ours, shipped = (yaml.safe_load(f.read_text())["identification"] for f in (out, default_constants_path("loop")))
    assert ours == shipped
    assert load_constants() == load_constants("loop") == load_constants(default_constants_path("loop"))
    assert load_constants("seed") == load_constants(default_constants_path("seed"))
    assert set(CONSTANT_TABLES) == {"loop", "seed"}
    with pytest.raises(ValueError, match="unknown shipped"):
        default_constants_path("fast")
    with pytest.raises(OSError):
        load_constants(tmp_path / "missing.yaml")


def test_the_exact_sweep_is_the_simulated_one():
    # a high friction on a wide, fast loop: alpha changes sign along the radii there
    radii = (1.6, 2.2, 3.0, 4.0, 5.0)
    for mu in (0.08, 0.5):
        sim, exact = steady_state_sweep(mu, 0.41, radii), exact_sweep(mu, 0.41, radii)
        assert np.array_equal(sim["radius"], exact["radius"])
        for key in ("beta_l", "beta_r", "alpha"):
            assert np.max(np.abs(sim[key] - exact[key])) < 1e-9
    table, _ = identify([0.5], exact=True, speed=0.41, radii=radii)
    assert table[0.5].C2 < 0.0      # a valid term (the free fit of alpha would grow with R)


def test_the_command_identifies_from_the_exact_steady_state(tmp_path, capsys):
    out = tmp_path / "exact.yaml"
    assert main(["--mu", "0.1", "0.5", "--protocol", "loop", "--exact", "--out", str(out)]) == 0
    table = load_constants(out)
    assert sorted(table) == [0.1, 0.5] and "--exact" in out.read_text()
    assert yaml.safe_load(out.read_text())["identification"]["steady_state"] == "exact"
