"""The whole fleet in one process (slip_bringup.inprocess): graph, lockstep, a model update
that equals the centralised fit on the pooled samples and ends where its rule says, and
determinism for a seed (byte-identical serialised tracking status streams)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

from slip_bringup.fleet_config import load_config, make_plan  # noqa: E402
from slip_bringup.inprocess import InProcessFleet  # noqa: E402
from slip_estimator.fleet_irls import centralised_fleet_irls, rounds_run  # noqa: E402
from slip_msgs.msg import SlipModel, TrackingStatus  # noqa: E402

from ros_testing import capture_update_snapshots, record_messages  # noqa: E402

# A 2.0 x 1.2 m ellipse across the middle row of patches, 18 s per lap, 2 s ramp: the first
# update (end of lap 1) comes at t = 19 s. Its speed and curvature vary, so the wheel speeds
# cover a 2-D region; quadratic features keep the patch fits well conditioned on one short loop
# (a constant-speed circle gives one point in wheel space: no fit, by design).
CIRCLE = [(2.0 * math.cos(2 * math.pi * k / 8), 1.2 * math.sin(2 * math.pi * k / 8)) for k in range(8)]


def short_plan(laps: float = 1.3, seed: int = 5, rounds: int = 3, **overrides):
    cfg = load_config(None, {"robots": 2, "laps": laps, "seed": seed, "strategy": "irls",
                             "trajectory.via_points": [list(p) for p in CIRCLE],
                             "trajectory.lap_time": 18.0, "trajectory.ramp_time": 2.0, "estimator.degree": 2,
                             "trajectory.start_gap": [3.0, 4.0],
                             "estimator.irls_rounds": rounds, **overrides})
    return make_plan(cfg)


def run_whole(fleet) -> tuple[dict, dict, dict]:
    """Record every robot's models and statuses and the estimators' update snapshots while the
    fleet runs from READY to its end."""
    models = record_messages(fleet, SlipModel, "slip_model")
    status = record_messages(fleet, TrackingStatus, "tracking_status")
    updates = capture_update_snapshots(fleet)
    assert fleet.run_until(lambda: fleet.world.started, 60), "fleet never became READY"
    assert fleet.run_until(lambda: fleet.world.finished, 300), f"stuck at t = {fleet.sim_time}"
    return models, status, updates


def _canonical(msg) -> tuple:
    """Every field, floats as their exact hex (for readable failure messages)."""
    out = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            out.append(_canonical(v))
        elif isinstance(v, float):
            out.append(v.hex())
        else:
            out.append(repr(v))
    return tuple(out)


def test_graph_has_the_documented_topics_and_types(ros_context):
    plan = short_plan()
    with InProcessFleet(plan, ros_context) as fleet:
        expect = {"/clock": "rosgraph_msgs/msg/Clock", "/lockstep/ack": "slip_msgs/msg/StepAck",
                  "/world/terrain_markers": "visualization_msgs/msg/MarkerArray",
                  "/world/reference_path": "nav_msgs/msg/Path"}
        for r in plan.robots:
            expect.update({f"/robot_{r}/encoders": "sensor_msgs/msg/JointState",
                           f"/robot_{r}/gps": "nav_msgs/msg/Odometry",
                           f"/robot_{r}/imu": "sensor_msgs/msg/Imu",
                           f"/robot_{r}/ground_truth": "nav_msgs/msg/Odometry",
                           f"/robot_{r}/wheel_cmd": "sensor_msgs/msg/JointState",
                           f"/robot_{r}/tracking_status": "slip_msgs/msg/TrackingStatus",
                           f"/robot_{r}/slip_samples": "slip_msgs/msg/SlipSample",
                           f"/robot_{r}/local_information": "slip_msgs/msg/LocalInformation",
                           f"/robot_{r}/slip_model": "slip_msgs/msg/SlipModel",
                           f"/robot_{r}/ring_inbox": "std_msgs/msg/String",
                           f"/robot_{r}/consensus_status": "slip_msgs/msg/ConsensusStatus"})
        topics: dict = {}

        def listed() -> bool:
            topics.update(fleet.world.get_topic_names_and_types())
            return set(expect) <= set(topics)
        assert fleet.run_until(listed, 60), sorted(set(expect) - set(topics))
        for name, typ in expect.items():
            assert topics[name] == [typ], (name, topics.get(name))


@pytest.mark.slow
def test_short_run_model_update_equals_centralised_fit(ros_context):
    plan = short_plan(laps=1.15, rounds=8)
    with InProcessFleet(plan, ros_context) as fleet:
        models = record_messages(fleet, SlipModel, "slip_model")
        status = record_messages(fleet, TrackingStatus, "tracking_status")
        # each estimator's snapshot of the pooled samples when its update starts
        updates = capture_update_snapshots(fleet)
        assert fleet.run_until(lambda: fleet.world.started, 60), "fleet never became READY"
        t_before = fleet.sim_time
        assert fleet.run_until(lambda: fleet.sim_time > t_before + 0.5, 120), "lockstep clock does not advance"
        assert fleet.run_until(lambda: fleet.world.finished, 300), f"stuck at t = {fleet.sim_time}"

    rounds = plan.config["estimator"]["irls_rounds"]
    assert list(updates) == [1], list(updates)          # one update in this run
    snapshots = updates[1]
    assert set(snapshots) == {0, 1}
    # the centralised rounds on the pooled samples, and where the fleet's rule ends them
    reference = {}
    for patch in set(snapshots[0]) | set(snapshots[1]):
        parts = [snapshots[r][patch] for r in plan.robots if patch in snapshots[r]]
        reference[patch] = centralised_fleet_irls(np.vstack([a for a, _ in parts]),
                                                  np.vstack([b for _, b in parts]), rounds)
    ran = rounds_run(reference, plan.config["consensus"]["convergence_tolerance"])
    assert ran < rounds                                  # this fit converges before the last round
    for r in plan.robots:
        # one model per round up to the converged one, which says so, and none after it
        assert [m.irls_iteration for m in models[r]] == list(range(ran)), [m.irls_iteration for m in models[r]]
        assert [m.converged for m in models[r]] == [False] * (ran - 1) + [True]
    m0, m1 = models[0][-1], models[1][-1]
    assert list(m0.contributors) == [0, 1]
    # both robots hold bit-identical global models
    assert [list(p.coefficients) for p in m0.patches] == [list(p.coefficients) for p in m1.patches]
    # ... equal to the centralised fit of the same rounds on the pooled samples
    checked = 0
    for p in m0.patches:
        ref = reference[p.patch][ran - 1].theta
        got = np.asarray(p.coefficients).reshape(ref.shape)
        rel = np.max(np.abs(got - ref)) / np.max(np.abs(ref))
        assert rel < 1e-9, f"patch {p.patch}: relative difference {rel}"
        checked += 1
    assert checked >= 1
    # the controllers used it: compensation is non-zero after the update, zero before
    for r in plan.robots:
        used = [s for s in status[r] if s.model_round == m0.round]
        assert used, "controller never used the global model"
        assert any(abs(s.beta_l_compensation) > 1e-4 for s in used)
        before = [s for s in status[r] if s.model_round == 0]
        assert all(s.beta_l_compensation == 0.0 for s in before)


@pytest.mark.slow
def test_a_held_model_drives_the_rest_of_the_run(ros_context):
    """estimator.max_updates 1 over 1.7 laps: the instant of lap 1.5 comes and fits nothing on
    either robot, no model is published after update 1, and the controllers keep its model to
    the end, as the pure loop's schedule of the same plan (one update step) says."""
    from slip_offline.learning_loop import UpdateSchedule

    plan = short_plan(laps=1.7, **{"estimator.max_updates": 1})
    pure = UpdateSchedule.from_plan(plan)
    assert len(pure.steps(int(round(plan.duration / pure.control_dt)))) == 1
    second = pure.first_update_time + pure.update_period       # the instant held
    assert second < plan.duration - 1.0
    with InProcessFleet(plan, ros_context) as fleet:
        models, status, updates = run_whole(fleet)
        held = {r: fleet.nodes[(r, "estimator")].schedule.held for r in plan.robots}

    assert list(updates) == [1], list(updates)
    assert held == {r: 1 for r in plan.robots}, held
    for r in plan.robots:
        assert models[r] and {m.update for m in models[r]} == {1}, [m.update for m in models[r]]
        last = models[r][-1].round
        late = [s for s in status[r] if s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec > second]
        assert late and all(s.model_round == last for s in late), {s.model_round for s in late}


@pytest.mark.slow
def test_same_seed_gives_byte_identical_tracking_status_streams(ros_context):
    """The serialised messages themselves (raw CDR as they come off the wire), not just the fields."""
    from rclpy.serialization import deserialize_message

    def run():
        import rclpy
        from rclpy.context import Context
        ctx = Context()
        rclpy.init(context=ctx)
        try:
            with InProcessFleet(short_plan(laps=0.4, seed=11), ctx) as fleet:
                raw = {r: [] for r in fleet.plan.robots}
                for r in fleet.plan.robots:
                    fleet.world.create_subscription(TrackingStatus, f"/robot_{r}/tracking_status",
                                                    lambda data, r=r: raw[r].append(data), 1000, raw=True)
                assert fleet.run_until(lambda: fleet.world.finished, 300)
                # the last step's status (stamped at the final clock value) has arrived

                def stamp_ns(data) -> int:
                    st = deserialize_message(data, TrackingStatus).header.stamp
                    return st.sec * 1_000_000_000 + st.nanosec
                last = fleet.world.now_ns
                assert fleet.run_until(lambda: all(v and stamp_ns(v[-1]) >= last for v in raw.values()), 60)
                out = {}
                for r, v in raw.items():
                    stamps = [deserialize_message(d, TrackingStatus).header.stamp for d in v]
                    # keyed by stamp: this test's own subscriptions may match a few steps late
                    out[r] = {(st.sec, st.nanosec): bytes(d) for st, d in zip(stamps, v)}
                return out
        finally:
            ctx.try_shutdown()
    a, b = run(), run()
    for r in a:
        common = set(a[r]) & set(b[r])
        assert len(common) > 300 and len(common) > 0.9 * max(len(a[r]), len(b[r])), (len(a[r]), len(b[r]))
        differing = [k for k in sorted(common) if a[r][k] != b[r][k]]
        if differing:
            k = differing[0]
            fa, fb = (_canonical(deserialize_message(x[r][k], TrackingStatus)) for x in (a, b))
            diff_at = [i for i, (u, w) in enumerate(zip(a[r][k], b[r][k])) if u != w]
            raise AssertionError(f"robot {r}: {len(differing)} of {len(common)} status messages differ; "
                                 f"first at {k}, bytes {diff_at[:8]}: {fa} != {fb}")


def test_position_aware_update_equals_centralised_penalised_fit(ros_context):
    """Strategy irls_position on a smooth field. The estimators are told only the extent;
    the consensus adds the smoothness prior once at the solve, so both robots' global model equals
    the centralised penalised fit on the pooled samples (to 1e-9), and the controllers use it.
    The same sums, with the wheel-history terms, give the model of the instantaneous slip (equal
    to its centralised fit to 1e-9); the map is the one the map's own rounds give."""
    from slip_estimator.instantaneous import DEFAULT_HISTORY_TAUS, InstantaneousFeatureMap, centralised_nested_irls
    from slip_estimator.msg_conversions import msg_to_instantaneous_model
    from slip_estimator.params import ESTIMATOR_PARAMS, estimator_features
    from slip_estimator.position_map import centralised_position_irls

    rounds = 3
    cfg = load_config(None, {"robots": 2, "laps": 1.15, "seed": 5, "strategy": "irls_position",
                             "trajectory.via_points": [list(p) for p in CIRCLE],
                             "trajectory.lap_time": 18.0, "trajectory.ramp_time": 2.0, "estimator.degree": 2,
                             "trajectory.start_gap": [3.0, 4.0], "estimator.irls_rounds": rounds,
                             "estimator.spatial_nx": 3, "estimator.spatial_ny": 3,
                             "terrain.kind": "gaussian_bumps", "terrain.extent": [-4.5, -4.5, 4.5, 4.5],
                             "terrain.base": 0.1, "terrain.bumps": [[1.0, 0.0, 1.5, 0.04]],
                             "estimator.instantaneous_model": True})
    plan = make_plan(cfg)
    with InProcessFleet(plan, ros_context) as fleet:
        models, status, updates = run_whole(fleet)

    assert list(updates) == [1], list(updates)
    finals = {r: [m for m in models[r] if m.irls_iteration == rounds - 1] for r in plan.robots}
    assert all(len(f) == 1 for f in finals.values()), {r: len(f) for r, f in finals.items()}
    m0, m1 = finals[0][0], finals[1][0]
    assert m0.spatial_map and [p.patch for p in m0.patches] == [0]
    assert list(m0.patches[0].coefficients) == list(m1.patches[0].coefficients)   # bit-identical
    assert list(m0.instantaneous_coefficients) == list(m1.instantaneous_coefficients)
    # the history columns travel in the update's last round only (the map's rounds need none)
    assert all(not m.instantaneous_map for r in plan.robots for m in models[r] if m.irls_iteration < rounds - 1)
    # the features an estimator builds from these parameters: 3 x 3 hats over the field's extent,
    # then the six wheel-history terms (instantaneous_model)
    values = {p.name: p.default for p in ESTIMATOR_PARAMS}
    values.update({"degree": 2, "spatial_nx": 3, "spatial_ny": 3, "instantaneous_model": True})
    nested = estimator_features(values, (-4.5, -4.5, 4.5, 4.5))
    assert isinstance(nested, InstantaneousFeatureMap) and nested.num_history_terms == 2 * len(DEFAULT_HISTORY_TAUS)
    features, P = nested.map, nested.num_map_features
    assert features.num_features == len(features.global_terms) + 3 * 16
    X = np.vstack([updates[1][r][0][0] for r in plan.robots])
    Y = np.vstack([updates[1][r][0][1] for r in plan.robots])
    assert X.shape[1] == nested.num_features
    ref = centralised_nested_irls(X, Y, rounds, nested)[-1]
    alone = centralised_position_irls(X[:, :P], Y, rounds, features.penalty)[-1].theta
    inst = msg_to_instantaneous_model(m0)
    assert inst.features == nested
    # (the instantaneous model by its predictions: its history terms are nearly collinear)
    for got, want in ((np.asarray(m0.patches[0].coefficients).reshape(alone.shape), alone),
                      (np.asarray(m0.patches[0].coefficients).reshape(alone.shape), ref.theta),
                      (X @ inst.theta.T, X @ ref.instantaneous.T)):
        rel = np.max(np.abs(got - want)) / np.max(np.abs(want))
        assert rel < 1e-9, f"relative difference {rel}"
    assert np.any(np.abs(X[:, P:]) > 0.05), "the history terms never moved"
    for r in plan.robots:
        used = [s for s in status[r] if s.model_round == m0.round]
        assert used and any(abs(s.beta_l_compensation) > 1e-4 for s in used), "controller never used the map"
        assert all(s.strategy == "irls_position" for s in status[r])
