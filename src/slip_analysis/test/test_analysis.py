"""The analysis (scripts/analyze.py, slip_analysis.run_data / run_analysis) on a synthetic bag.

A small run is built by hand with rosbags' Writer (rosbag2, MCAP, version 9): 2 robots, 2 laps of
a 9 s loop, uniform friction. Every number the analysis must find is put in by construction:

- ground truth = reference + a per-lap position offset of known length and a heading offset of
  known size (alternating sign), so the per-lap mean errors are those constants;
- slip samples = an exact cubic per patch (full features), with rejected samples carrying garbage
  and samples after the last update following another cubic, so the centralised fit of the
  snapshot at an update is the first cubic only if the analysis picks the right samples;
- slip models = that cubic (distance 0), except one robot's last round, scaled by 1 + 1e-3
  (distance 1e-3).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import rosbags  # noqa: F401
import yaml

from slip_bringup.fleet_config import load_config, make_plan, robot_parameters  # noqa: E402
from slip_estimator.features import FeatureMap  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DT = 0.02
XY_ERR = {0: {1: 0.05, 2: 0.02}, 1: {1: 0.03, 2: 0.01}}      # robot -> lap -> |e_xy| (m)
TH_ERR = {0: {1: 0.04, 2: 0.015}, 1: {1: 0.02, 2: 0.005}}    # robot -> lap -> |e_theta| (rad)
UPDATES = (8.0, 16.0)                                       # update stamps (s)
ROUNDS = 3
PATCHES = (0, 4)
PERTURB = 1e-3


def _theta_true(patch: int, scale: float = 1.0) -> np.ndarray:
    p = FeatureMap.full(3).num_features
    base = np.linspace(-0.02, 0.03, 3 * p).reshape(3, p) * (1.0 + 0.5 * patch)
    return base * scale


# ---- synthetic run ------------------------------------------------------------------------------
def _stamp(ts, t: float):
    ns = int(round(t * 1e9))
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ts, t: float, frame: str = "map"):
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, t), frame_id=frame)


def _odometry(ts, t, x, y, yaw, u=0.0, v=0.0, om=0.0):
    T = ts.types
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                        orientation=T["geometry_msgs/msg/Quaternion"](
                                            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=u, y=v, z=0.0),
                                          angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=om))
    return T["nav_msgs/msg/Odometry"](
        header=_header(ts, t), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def _robot_streams(plan, robot: int, features: FeatureMap):
    """Arrays of one robot: ground truth with known errors, slip samples, models per update."""
    n = int(round(plan.duration / DT))
    t = np.arange(n) * DT
    ref = plan.trajectory.sample(t, float(plan.phases[robot]))
    lap = np.asarray(ref.lap)
    e_xy = np.array([XY_ERR[robot].get(int(k), 0.0) for k in lap])
    e_th = np.array([TH_ERR[robot].get(int(k), 0.0) for k in lap])
    phi = 0.7 * np.arange(n) + robot
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    truth = dict(t=t, x=ref.x + e_xy * np.cos(phi), y=ref.y + e_xy * np.sin(phi), theta=ref.theta + sign * e_th)
    # body twist: robot 0 moves along the path (side slip -sign * e_th: no course error), robot 1
    # moves along its body (course error = |e_theta|)
    alpha = -sign * e_th if robot == 0 else np.zeros(n)
    truth.update(u=0.4 * np.cos(alpha), v=0.4 * np.sin(alpha))
    wl = 5.0 + 3.0 * np.sin(0.05 * np.arange(n) + robot)
    wr = 6.0 + 3.0 * np.cos(0.037 * np.arange(n) + 2 * robot)
    patch = np.where((np.arange(n) // 150 + robot) % 2 == 0, PATCHES[0], PATCHES[1])
    X = features.transform(wl, wr)
    Y = np.empty((n, 3))
    for p in PATCHES:
        sel = patch == p
        Y[sel] = X[sel] @ _theta_true(p).T
        late = sel & (t > UPDATES[-1] + 1e-9)
        Y[late] = X[late] @ _theta_true(p, 1.7).T          # after the last update: another cubic
    accepted = (np.arange(n) % 7) != 3
    Y[~accepted] += 5.0                                     # rejected samples carry garbage
    samples = dict(t=t, wl=wl, wr=wr, Y=Y, patch=patch, accepted=accepted)
    return truth, samples


def _pooled_counts(streams, t_u: float) -> dict[int, int]:
    out = {}
    for p in PATCHES:
        out[p] = int(sum(np.count_nonzero(s["accepted"] & (s["patch"] == p) & (s["t"] <= t_u + 1e-9))
                         for _, s in streams.values()))
    return out


def build_run(run_dir: Path) -> dict:
    """Write fleet.yaml, params/ and bag/ of a synthetic 2-robot run; returns what was put in."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from slip_common.typestore import fleet_typestore as typestore

    ts = typestore()
    T = ts.types
    cfg = load_config(None, {"robots": 2, "laps": 2, "seed": 3, "strategy": "irls", "control_period": DT,
                             "trajectory.lap_time": 9.0, "trajectory.ramp_time": 1.0,
                             "trajectory.start_gap": [2.0, 3.0],
                             "terrain.friction": [[0.1] * 3] * 3, "estimator.irls_rounds": ROUNDS,
                             # the models written below are the exact fits (no ridge at the solve)
                             "consensus.patch_ridge": 0.0})
    plan = make_plan(cfg)
    run_dir.mkdir(parents=True)
    (run_dir / "fleet.yaml").write_text(yaml.safe_dump(plan.config, sort_keys=False))
    (run_dir / "params").mkdir()
    for r in plan.robots:
        for kind, params in robot_parameters(plan, r).items():
            (run_dir / "params" / f"robot_{r}_{kind}.yaml").write_text(
                yaml.safe_dump({f"/robot_{r}/{kind}": {"ros__parameters": params}}))
    features = FeatureMap.full(3)
    streams = {r: _robot_streams(plan, r, features) for r in plan.robots}
    counts = {u: _pooled_counts(streams, t_u) for u, t_u in enumerate(UPDATES, start=1)}

    writer = Writer(run_dir / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        conns = {}

        def write(topic: str, msgtype: str, t: float, msg) -> None:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], int(round(t * 1e9)), ts.serialize_cdr(msg, msgtype))

        for r, (truth, s) in streams.items():
            ns = f"/robot_{r}"
            round_id = 0
            for k in range(truth["t"].size):
                t = float(truth["t"][k])
                write(f"{ns}/ground_truth", "nav_msgs/msg/Odometry", t,
                      _odometry(ts, t, float(truth["x"][k]), float(truth["y"][k]), float(truth["theta"][k]),
                                float(truth["u"][k]), float(truth["v"][k])))
                write(f"{ns}/slip_samples", "slip_msgs/msg/SlipSample", t, T["slip_msgs/msg/SlipSample"](
                    header=_header(ts, t, "base_link"), wheel_l=float(s["wl"][k]), wheel_r=float(s["wr"][k]),
                    beta_l=float(s["Y"][k, 0]), beta_r=float(s["Y"][k, 1]), alpha=float(s["Y"][k, 2]),
                    patch=int(s["patch"][k]), accepted=bool(s["accepted"][k]),
                    reject_reason="" if s["accepted"][k] else "transient"))
                done = [u for u in UPDATES if u <= t + 1e-9]
                pred = np.zeros((1, 3))
                if done:
                    pred = features.transform([s["wl"][k]], [s["wr"][k]]) @ _theta_true(int(s["patch"][k])).T
                write(f"{ns}/tracking_status", "slip_msgs/msg/TrackingStatus", t, T["slip_msgs/msg/TrackingStatus"](
                    header=_header(ts, t), robot=r, lap=1, lap_fraction=0.0, strategy="irls",
                    x_desired=0.0, y_desired=0.0, theta_desired=0.0, v_desired=0.5, omega_desired=0.0,
                    error_x=0.0, error_y=0.0, error_xy=0.0, error_theta=0.0,
                    beta_l_compensation=float(pred[0, 0]), beta_r_compensation=float(pred[0, 1]),
                    alpha_compensation=float(pred[0, 2]), alpha_rate_compensation=0.0,
                    wheel_l_command=float(s["wl"][k]), wheel_r_command=float(s["wr"][k]),
                    model_round=len(done) * ROUNDS))
                for u, t_u in enumerate(UPDATES, start=1):
                    if abs(t - t_u) > 1e-9:
                        continue
                    for it in range(ROUNDS):
                        round_id += 1
                        patches = []
                        for p in PATCHES:
                            theta = _theta_true(p)
                            if r == 1 and u == 2 and it == ROUNDS - 1 and p == PATCHES[1]:
                                theta = theta * (1.0 + PERTURB)
                            patches.append(T["slip_msgs/msg/PatchModel"](
                                patch=p, valid=True, num_samples=counts[u][p], num_features=features.num_features,
                                coefficients=theta.ravel().copy(), input_min=np.array([2.0, 3.0]),
                                input_max=np.array([8.0, 9.0]), condition_number=1.0,
                                residual_scale=np.zeros(3)))
                        write(f"{ns}/slip_model", "slip_msgs/msg/SlipModel", t, T["slip_msgs/msg/SlipModel"](
                            header=_header(ts, t), robot=r, round=round_id, update=u, irls_iteration=it,
                            feature_set=features.kind, degree=features.degree,
                            input_offset=np.array(features.offset), input_scale=np.array(features.scale),
                            contributors=np.array([0, 1], dtype=np.uint32), skipped=np.array([], dtype=np.uint32),
                            patches=patches, spatial_map="", instantaneous_map="",
                            instantaneous_coefficients=np.zeros(0), converged=False, mac=""))
                        write(f"{ns}/consensus_status", "slip_msgs/msg/ConsensusStatus", t,
                              T["slip_msgs/msg/ConsensusStatus"](
                                  header=_header(ts, t), robot=r, round=round_id, irls_iteration=it,
                                  contributors=np.array([0, 1], dtype=np.uint32),
                                  skipped=np.array([], dtype=np.uint32), rounds_completed=round_id,
                                  messages_sent=2 * round_id, messages_received=2 * round_id,
                                  bytes_sent=1000 * round_id, bytes_received=900 * round_id,
                                  retransmissions=0, duplicates=0, rejected=0, rejected_kinds=[],
                                  rejected_counts=np.array([], dtype=np.uint64), round_wall_time=0.01))
    finally:
        writer.close()
    return {"plan": plan, "streams": streams, "counts": counts}


@pytest.fixture(scope="module")
def synthetic_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("analysis") / "run"
    built = build_run(run_dir)
    return run_dir, built


@pytest.fixture(scope="module")
def loaded(synthetic_run):
    from slip_analysis.run_data import load_run

    return load_run(synthetic_run[0])


# ---- tests -------------------------------------------------------------------------------------
def test_bag_is_read_back(loaded, synthetic_run):
    _, built = synthetic_run
    assert sorted(loaded.robots) == [0, 1]
    for r, (truth, s) in built["streams"].items():
        d = loaded.robots[r]
        np.testing.assert_allclose(d.truth["t"], truth["t"], atol=1e-9)
        np.testing.assert_allclose(d.truth["x"], truth["x"])
        # yaw comes back wrapped from the quaternion
        np.testing.assert_allclose(np.cos(d.truth["theta"] - truth["theta"]), 1.0, atol=1e-12)
        np.testing.assert_array_equal(d.samples["accepted"], s["accepted"])
        assert len(d.models) == len(UPDATES) * ROUNDS
        assert d.consensus["bytes_sent"][-1] == 1000 * len(UPDATES) * ROUNDS
    assert loaded.phases[1] == pytest.approx(float(built["plan"].phases[1]))


def test_bag_without_metadata_is_read_from_its_mcap_files(synthetic_run, tmp_path):
    """A recorder that died before writing metadata.yaml leaves only .mcap files: still readable."""
    import shutil

    from slip_analysis.run_data import read_bag

    run_dir, built = synthetic_run
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in (run_dir / "bag").glob("*.mcap"):
        shutil.copy(f, bare / f.name)
    robots, counts = read_bag(bare)
    truth, _ = built["streams"][1]
    np.testing.assert_allclose(robots[1].truth["y"], truth["y"])
    assert len(robots[0].models) == len(UPDATES) * ROUNDS
    assert counts["/robot_0/slip_samples"] == truth["t"].size


def test_fast_decoder_matches_full_deserialisation(synthetic_run):
    from operator import attrgetter

    from slip_analysis.run_data import _FIELDS, FlatDecoder, iter_raw

    run_dir, _ = synthetic_run
    checked = {}
    for topic, msgtype, raw, store in iter_raw(run_dir / "bag", lambda t: t.startswith("/robot_1/")):
        name = topic.rsplit("/", 1)[1]
        if name not in _FIELDS or checked.get(name, 0) >= 50:
            continue
        dec = FlatDecoder.compile(store, msgtype, _FIELDS[name])
        assert dec is not None, msgtype
        fast = dec.decode(raw)
        full = list(attrgetter(*_FIELDS[name])(store.deserialize_cdr(raw, msgtype)))
        assert fast == full, (name, fast, full)
        assert dec.decode(raw[:1] + b"\x00" + raw[2:]) is None      # big-endian flag: not ours to read
        checked[name] = checked.get(name, 0) + 1
    assert checked == {"ground_truth": 50, "slip_samples": 50, "tracking_status": 50}
    # a field behind a sequence cannot be reached by fixed reads: no decoder, full decoding instead
    from slip_common.typestore import fleet_typestore as typestore

    assert FlatDecoder.compile(typestore(), "slip_msgs/msg/ConsensusStatus", ["bytes_sent"]) is None
    assert FlatDecoder.compile(typestore(), "slip_msgs/msg/ConsensusStatus", ["round"]) is not None


def test_per_lap_error_equals_constructed_error(loaded):
    from slip_analysis import metrics as ra

    errors = ra.lap_errors(loaded)
    xy, th = errors.per_robot()
    for r in (0, 1):
        for lap in (1, 2):
            assert xy[r, lap - 1] == pytest.approx(XY_ERR[r][lap], abs=1e-9)
            assert th[r, lap - 1] == pytest.approx(TH_ERR[r][lap], abs=1e-9)
    rows = errors.rows()
    assert rows[0]["xy_error_m"] == pytest.approx((XY_ERR[0][1] + XY_ERR[1][1]) / 2, abs=1e-9)
    assert rows[1]["theta_error_rad"] == pytest.approx((TH_ERR[0][2] + TH_ERR[1][2]) / 2, abs=1e-9)
    course = errors.per_robot_course()                     # the course error from the body twist
    np.testing.assert_allclose(course[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(course[1], [TH_ERR[1][1], TH_ERR[1][2]], atol=1e-9)
    assert rows[1]["course_error_rad"] == pytest.approx(TH_ERR[1][2] / 2, abs=1e-9)


def test_r2_score_by_hand_and_perfect_model():
    from slip_analysis import metrics as ra

    assert ra.r2_score([1.0, 2.0, 3.0], [1.0, 2.0, 4.0]) == pytest.approx(0.5)   # 1 - 1 / 2
    assert ra.r2_score([1.0, 2.0, 3.0], [2.0, 2.0, 2.0]) == pytest.approx(0.0)
    # a surface that is exactly a cubic: the full-cubic fit of samples of it scores r^2 = 1
    features = FeatureMap.full(3)
    theta = _theta_true(1)
    gl, gr = np.linspace(2, 9, 6), np.linspace(3, 10, 7)
    WL, WR = np.meshgrid(gl, gr, indexing="ij")
    vals = (features.transform(WL.ravel(), WR.ravel()) @ theta.T).reshape(*WL.shape, 3)
    surface = {"wheel_l": WL, "wheel_r": WR, "beta_l": vals[..., 0], "beta_r": vals[..., 1], "alpha": vals[..., 2]}
    rng = np.random.default_rng(0)
    wl, wr = rng.uniform(2, 9, 400), rng.uniform(3, 10, 400)
    data = ra.RegressionData(wl, wr, features.transform(wl, wr) @ theta.T, 0.1, "exact cubic")
    spec = ra.default_fit_specs()[0]
    score = ra.score_fit(data, spec, surface, np.ones(WL.shape, bool))
    np.testing.assert_allclose(score.r2_grid, 1.0, atol=1e-9)
    np.testing.assert_allclose(score.r2_data, 1.0, atol=1e-6)   # bicubic interpolation of a cubic
    # a model that is off by a constant scores below 1 by the known amount
    off = score.grid_pred + np.array([0.0, 0.0, 0.01])
    assert ra.r2_score(score.grid_truth[:, 2], off[:, 2]) == pytest.approx(
        1 - 0.01 ** 2 / np.var(score.grid_truth[:, 2]), rel=1e-9)


def test_coverage_mask_counts_samples_per_cell():
    from slip_analysis import metrics as ra

    gl, gr = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0])
    wl = np.r_[np.full(5, 0.1), np.full(2, 1.9)]
    wr = np.r_[np.full(5, 0.9), np.full(2, 0.2)]
    mask = ra.covered_nodes(wl, wr, gl, gr, min_count=3)
    assert mask.tolist() == [[False, True], [False, False], [False, False]]


def test_consensus_distance_zero_for_centralised_model(loaded):
    from slip_analysis import metrics as ra

    rows = ra.consensus_rows(loaded)
    assert len(rows) == 2 * len(UPDATES) * ROUNDS
    for row in rows:
        assert row.validity_mismatch == [] and row.count_mismatch == []
        if row.robot == 1 and row.update == 2 and row.irls_iteration == ROUNDS - 1:
            assert row.distance == pytest.approx(PERTURB, rel=1e-6)
            assert row.patch_distance[PATCHES[0]] < 1e-9
        else:
            assert row.distance < 1e-9
    b = ra.bytes_summary(loaded)
    assert b[0]["bytes_sent"] == 1000 * len(UPDATES) * ROUNDS
    assert b[1]["bytes_received"] == 900 * len(UPDATES) * ROUNDS


def test_construction_discriminates_snapshots(loaded):
    """Guard of the test above: fitting every accepted sample (the later cubic too) or the rejected
    ones would not give the model, so distance 0 really checks the snapshot."""
    from slip_estimator.fleet_irls import centralised_fleet_irls

    features = FeatureMap.full(3)
    s = loaded.robots[0].samples
    for sel in (s["accepted"] & (s["patch"] == PATCHES[0]),                      # no time cut-off
                (s["t"] <= UPDATES[-1]) & (s["patch"] == PATCHES[0])):           # rejected ones too
        X = features.transform(s["wheel_l"][sel], s["wheel_r"][sel])
        Y = np.column_stack([s["beta_l"][sel], s["beta_r"][sel], s["alpha"][sel]])
        theta = centralised_fleet_irls(X, Y, ROUNDS)[-1].theta
        true = _theta_true(PATCHES[0])
        assert np.linalg.norm(theta - true) / np.linalg.norm(true) > 1e-2


@pytest.mark.slow
def test_analyze_script_writes_figures_and_report(synthetic_run, tmp_path):
    run_dir, _ = synthetic_run
    from slip_analysis import analyze
    out = tmp_path / "out"
    assert analyze.main([str(run_dir), "--out", str(out), "--gt-grid", "4", "--gt-settle", "1.0",
                         "--min-cell-samples", "5", "--dpi", "40", "--quiet"]) == 0
    for name in ("fig4_trajectories.png", "fig5_tracking_error.png", "fig6_slip_time_series.png",
                 "fig7_regression.png", "fig8_surfaces.png", "fig9_consensus.png", "report.md", "analysis.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 1000, name
    assert list(out.glob("ground_truth_mu0.1_4x4.npz"))
    report = (out / "report.md").read_text()
    assert "| 1 | 0.0400 | 0.0300 |" in report          # lap 1: xy (0.05 + 0.03) / 2, theta (0.04 + 0.02) / 2
    assert "Course error per lap" in report and "| 1 | 0.0100 |" in report   # lap 1: (0 + 0.02) / 2
    assert "accepted slip_samples" in report             # the uniform run's own samples fed the regression
    import json

    result = json.loads((out / "analysis.json").read_text())
    assert result["consensus"]["irls"]["max_distance"] == pytest.approx(PERTURB, rel=1e-6)


def test_instantaneous_r2_scores_the_model_in_use_at_each_step():
    """A run whose true slip IS the published model of the instantaneous slip in use at
    each step (laps 3-5; garbage elsewhere), with a large wheel-history part the map lacks: the
    model scores r^2 = 1 only if the analysis picks the model published before each step, the
    laps, the positions and the history terms as the estimator has them; the map scores less."""
    import json

    from slip_analysis.metrics import instantaneous_r2
    from slip_analysis.run_data import ModelMessage, ModelPatch, RobotData, RunData
    from slip_estimator.instantaneous import WheelHistory
    from slip_estimator.params import estimator_features

    cfg = load_config(None, {"robots": 2, "laps": 5, "seed": 3, "strategy": "irls_position", "control_period": DT,
                             "trajectory.lap_time": 9.0, "trajectory.ramp_time": 1.0,
                             "trajectory.start_gap": [2.0, 3.0], "estimator.instantaneous_model": True})
    plan = make_plan(cfg)
    est = robot_parameters(plan, 0)["estimator"]
    ext = [float(plan.terrain.x_min), float(plan.terrain.y_min), float(plan.terrain.x_max), float(plan.terrain.y_max)]
    fi = estimator_features(est, tuple(ext))
    P, Q = fi.num_map_features, fi.num_features
    rng = np.random.default_rng(11)
    stamps = (12.0, 21.0, 33.0)                     # updates: laps 3-5 start at 18 s (lap_time 9 s)
    models = []
    for u, t_u in enumerate(stamps, start=1):
        inst = rng.normal(0.0, 0.002, (3, Q))
        inst[:, P:] = rng.normal(0.0, 0.02, (3, Q - P))   # the transient: most of the variance
        models.append((t_u, u, inst))
    B, r = float(est["track_spacing"]), float(est["sprocket_radius"])
    robots = {}
    for robot in (0, 1):
        n = int(round(plan.duration / DT))
        t = np.arange(n) * DT
        wl = 5.0 + 2.0 * np.sin(0.9 * t + robot) + 0.8 * np.sign(np.sin(0.31 * t))
        wr = 6.0 + 2.0 * np.cos(0.7 * t)
        x, y = 3.0 * np.cos(0.2 * t + robot), 3.0 * np.sin(0.2 * t)
        theta = 0.3 * t
        H = WheelHistory(fi.taus).steps(t, wl, wr)
        which = np.searchsorted(np.array(stamps), t - 1e-9, side="right") - 1
        Y = np.full((3, n), 0.3)                       # before the first model, and outside laps 3-5
        for k, (_, _, inst) in enumerate(models):
            sel = which == k
            Y[:, sel] = (fi.transform(wl[sel], wr[sel], x[sel], y[sel], H[sel]) @ inst.T).T
        lap = np.asarray(plan.trajectory.lap_at(t))
        Y[:, (lap < 3) | (lap > 5)] += 0.2
        # the ground-truth motion whose slip at these wheel speeds is Y (seed eq. 12-16 inverted)
        vl, vr = r * wl - Y[0], r * wr - Y[1]
        u_b, om = 0.5 * (vl + vr), (vr - vl) / B
        truth = {"t": t, "x": x, "y": y, "theta": theta, "u": u_b, "v": u_b * np.tan(Y[2]), "omega": om}
        msgs = []
        for t_u, u, inst in models:
            mp = ModelPatch(0, True, inst[:, :P].copy(), 1000, np.array([0.0, 0.0]), np.array([11.0, 11.0]))
            for it in (0, 1):                          # an earlier round: must not be the one used
                msgs.append(ModelMessage(t_u, robot, 2 * u + it, u, it, "full", 3, (0.0, 0.0), (1.0, 1.0), (0, 1), (),
                                         {0: mp}, json.dumps(fi.map.to_dict()), json.dumps(fi.to_dict()),
                                         (inst if it == 1 else 2.0 * inst).ravel()))
        samples = {"t": t, "wheel_l": wl, "wheel_r": wr}
        robots[robot] = RobotData(robot, truth, samples, {}, {}, msgs)
    run = RunData(Path("."), plan.config, plan, plan.phases, {"robot_0_estimator": est}, robots, {}, {})
    score = instantaneous_r2(run)
    assert score is not None and score.laps == (3, 5)
    assert score.samples == 2 * int(np.count_nonzero((np.asarray(plan.trajectory.lap_at(np.arange(
        int(round(plan.duration / DT))) * DT)) >= 3)))
    np.testing.assert_allclose(score.r2_instantaneous, 1.0, atol=1e-9)
    assert np.all(score.r2_map < 0.5), score.r2_map
    assert score.series["truth"].shape == score.series["model"].shape == (3, score.samples // 2)
