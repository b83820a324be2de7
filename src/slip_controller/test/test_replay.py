"""The replay file of the tracking floor: written, read back, refused with a reason, looked up by stamp."""
import numpy as np
import pytest

from slip_controller.replay import REPLAY_ROWS, ReplayPredictor, load_replay, save_replay


def _tables(n_robots=2, steps=6):
    return [np.arange(len(REPLAY_ROWS) * steps, dtype=float).reshape(len(REPLAY_ROWS), steps) + 100 * r
            for r in range(n_robots)]


def test_round_trip_per_robot(tmp_path):
    path = tmp_path / "r.npz"
    tables = _tables()
    save_replay(path, tables, 0.02)
    for r, table in enumerate(tables):
        np.testing.assert_array_equal(load_replay(path, r, 0.02), table)


@pytest.mark.parametrize("robot, period, match", [(2, 0.02, "robots 0..1"), (-1, 0.02, "robots 0..1"),
                                                  (0, 0.01, "control period")])
def test_refused_with_the_reason(tmp_path, robot, period, match):
    path = tmp_path / "r.npz"
    save_replay(path, _tables(), 0.02)
    with pytest.raises(ValueError, match=match):
        load_replay(path, robot, period)


def test_missing_or_bad_files_and_tables(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_replay(tmp_path / "nothing.npz", 0, 0.02)
    (tmp_path / "junk.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="cannot read"):
        load_replay(tmp_path / "junk.npz", 0, 0.02)
    bad = _tables(1)[0]
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        save_replay(tmp_path / "n.npz", [bad], 0.02)
    with pytest.raises(ValueError, match="finite"):
        save_replay(tmp_path / "s.npz", [np.zeros((3, 5))], 0.02)


def test_lookup_by_stamp_rounds_to_the_step_and_holds_the_last():
    table = _tables(1, steps=4)[0]
    pred = ReplayPredictor(table, 0.02)
    for t_ns, k in [(0, 0), (20_000_000, 1), (39_999_999, 2), (9_000_000, 0), (11_000_000, 1), (10**12, 3),
                    (-5, 0)]:
        pred.at(t_ns)
        out = pred.predict(5.0, 5.0, 0.5, 0.1, 0.0, 0.0, wheel_l_rate=1.0)
        assert (out.beta_l, out.beta_r, out.alpha, out.alpha_dot) == tuple(table[:, k]), t_ns
