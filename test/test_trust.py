"""Trust on the ring: tokens signed with HMAC-SHA256 under the fleet key, and a spoofing node on
/robot_i/ring_inbox that cannot change the global model.

The consensus nodes run as in the fleet (one per robot, the ring over their inboxes), fed by a
stand-in estimator per robot (LocalInformation of known samples), so the expected global model
is an independent least-squares fit of the pooled samples. The attack: unsigned tokens, tokens
under a wrong key, a tampered genuine token, the replay of a captured genuine token of an
earlier round, and signed tokens with numbers outside the physical bounds or unknown robot ids.
Every one must be rejected and counted by kind, and the models of every round must be
bit-identical to those of the same run without the spoofer.

Out of scope (and not tested): flooding. A node kept busy decoding junk answers late, so its
peers may skip it for a round (the model of that round then lacks it; the next round heals).
The spoofer here sends one batch a second."""
from __future__ import annotations

import hashlib
import hmac
import json
import re
import time

import numpy as np
import pytest
import rclpy  # noqa: F401  (fails loudly when the ROS environment is missing)
from rclpy.node import Node  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from slip_common.message_auth import sign  # noqa: E402
from slip_common.ros_util import ESTIMATE_QOS, RELIABLE_QOS, parameter_overrides  # noqa: E402
from slip_consensus.consensus_node import ConsensusNode  # noqa: E402
from slip_consensus.token_codec import RoundSums, Token, encode_token  # noqa: E402
from slip_estimator.features import FeatureMap  # noqa: E402
from slip_estimator.fleet_irls import PATCH_RIDGE, robot_contribution  # noqa: E402
from slip_estimator.information import NUM_OUTPUTS, LocalInformation, PatchInformation  # noqa: E402
from slip_estimator.msg_conversions import local_information_to_msg  # noqa: E402
from slip_msgs.msg import ConsensusStatus, SlipModel  # noqa: E402
from slip_msgs.msg import LocalInformation as LocalInformationMsg  # noqa: E402

from ros_testing import spin_until  # noqa: E402

FEATURES = FeatureMap.full(3, (0.0, 11.0))
P = FEATURES.num_features
KEY = b"fleet-key-for-the-trust-test-7d1f"
# protocol timing for tests (wall s): the fleet's ack timeout (shorter ones make a loaded CI
# machine look like a lossy network: late acks, skipped peers, unconfirmed rounds), quicker rounds
FAST = {"ack_timeout": 0.5, "max_retries": 3, "round_period": 1.0, "round_timeout": 5.0}


# ---- data: samples per robot and patch, and the independent expected fit ----------------------
def true_theta(patch: int) -> np.ndarray:
    return np.random.default_rng(100 + patch).normal(0.0, 0.05, (NUM_OUTPUTS, P))


def make_samples(robot: int, update: int, patches, n: int = 300, wheels=None):
    """{patch: (X, Y, input_range)}: wheel speeds uniform in [1, 10] rad/s (or fixed ``wheels``)."""
    out = {}
    for patch in patches:
        rng = np.random.default_rng([robot, update, patch])
        if wheels is None:
            wl, wr = rng.uniform(1.0, 10.0, n), rng.uniform(1.0, 10.0, n)
        else:
            wl, wr = np.full(n, wheels[0]), np.full(n, wheels[1])
        X = FEATURES.transform(wl, wr)
        Y = X @ true_theta(patch).T + rng.normal(0.0, 0.01, (n, NUM_OUTPUTS))
        out[patch] = (X, Y, np.array([[wl.min(), wl.max()], [wr.min(), wr.max()]]))
    return out


def pooled_fit(samples_by_robot: dict, patch: int) -> np.ndarray:
    """Least squares of the pooled samples with the per-patch solve's ridge, (X'X + r diag X'X)
    theta = X'Y (numpy, not the project's solver): (3, p)."""
    X = np.vstack([s[patch][0] for s in samples_by_robot.values() if patch in s])
    Y = np.vstack([s[patch][1] for s in samples_by_robot.values() if patch in s])
    F = X.T @ X
    return np.linalg.solve(F + PATCH_RIDGE * np.diag(np.diag(F)), X.T @ Y).T


def coefficients(msg: SlipModel) -> dict[int, np.ndarray]:
    return {int(p.patch): np.asarray(p.coefficients).reshape(NUM_OUTPUTS, -1) for p in msg.patches if p.valid}


# ---- the harness: consensus nodes + stand-in estimators ----------------------------------------
class ConsensusRing:
    """``n`` ConsensusNodes (robots 0..n-1, ring in id order) on ``executor``, a stand-in estimator
    publishing each robot's LocalInformation, and recorders of slip_model, consensus_status and
    every robot's ring_inbox (the genuine tokens, for replay)."""

    def __init__(self, context, executor, n: int = 3, **params) -> None:
        self.executor, self.n = executor, n
        self.nodes: dict[int, ConsensusNode] = {}
        for r in range(n):
            values = {"robot": r, "ring": list(range(n)), "fault_seed": 1 + r, **FAST, **params}
            self.nodes[r] = ConsensusNode(context=context, namespace=f"/robot_{r}",
                                          parameter_overrides=parameter_overrides(values))
            executor.add_node(self.nodes[r])
        self.key = self.nodes[0].key          # the stand-in estimators sign as the real ones do
        self.io = Node("ring_harness", context=context)
        executor.add_node(self.io)
        self.info_pub = {r: self.io.create_publisher(LocalInformationMsg, f"/robot_{r}/local_information",
                                                     ESTIMATE_QOS) for r in range(n)}
        self.inbox_pub = {r: self.io.create_publisher(String, f"/robot_{r}/ring_inbox", RELIABLE_QOS)
                          for r in range(n)}
        self.models: dict[int, list[SlipModel]] = {r: [] for r in range(n)}
        self.status: dict[int, list[ConsensusStatus]] = {r: [] for r in range(n)}
        self.inbox: dict[int, list[str]] = {r: [] for r in range(n)}
        for r in range(n):
            self.io.create_subscription(SlipModel, f"/robot_{r}/slip_model",
                                        lambda m, r=r: self.models[r].append(m), ESTIMATE_QOS)
            self.io.create_subscription(ConsensusStatus, f"/robot_{r}/consensus_status",
                                        lambda m, r=r: self.status[r].append(m), RELIABLE_QOS)
            self.io.create_subscription(String, f"/robot_{r}/ring_inbox",
                                        lambda m, r=r: self.inbox[r].append(m.data), RELIABLE_QOS)
        # every node hears every peer and its stand-in estimator before the first round
        assert spin_until(executor, lambda: all(
            self.io.count_subscribers(f"/robot_{r}/ring_inbox") >= 2 and      # its node + ours
            self.io.count_publishers(f"/robot_{r}/ring_inbox") >= n and       # its peers + ours
            self.io.count_subscribers(f"/robot_{r}/local_information") >= 1 for r in range(n)), 20)

    def feed(self, update: int, iteration: int, samples: dict[int, dict], theta=None) -> None:
        """Publish each robot's contribution (OLS information of its samples, like round 0)."""
        for r, per_patch in samples.items():
            patches = {k: robot_contribution(X, Y, input_range=rng) for k, (X, Y, rng) in per_patch.items()}
            msg = local_information_to_msg(LocalInformation(r, update, patches), FEATURES, iteration)
            self.info_pub[r].publish(sign(msg, self.key))

    def model_of(self, r: int, update: int, iteration: int):
        return next((m for m in self.models[r] if m.update == update and m.irls_iteration == iteration), None)

    def wait_models(self, update: int, iteration: int, timeout: float = 30.0,
                    robots=None, during=None) -> dict[int, SlipModel]:
        robots = list(range(self.n)) if robots is None else robots
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.model_of(r, update, iteration) is not None for r in robots):
                break
            if during is not None:
                during()
            self.executor.spin_once(timeout_sec=0.05)
        got = {r: self.model_of(r, update, iteration) for r in robots}
        missing = [r for r, m in got.items() if m is None]
        assert not missing, f"no model of update {update} iteration {iteration} on robots {missing}"
        return got

    def last_status(self, r: int) -> ConsensusStatus:
        return self.status[r][-1]

    def close(self) -> None:
        for node in [*self.nodes.values(), self.io]:
            self.executor.remove_node(node)
            node.destroy_node()


def status_kinds(st: ConsensusStatus) -> dict[str, int]:
    return dict(zip(st.rejected_kinds, (int(c) for c in st.rejected_counts)))


# ---- forging helpers (independent of the codec's encoder where it matters) ----------------------
_MAC_RE = re.compile(r'^\{"hmac":"([0-9a-f]{64})",')     # the first member of a signed token


def sign_text(body: str, key: bytes) -> str:
    """Add an HMAC-SHA256 member over ``body`` (what an insider holding the key would send)."""
    mac = hmac.new(key, body.encode(), hashlib.sha256).hexdigest()
    return body[:-1] + f',"hmac":"{mac}"}}'


def strip_mac(text: str) -> tuple[str, str]:
    found = _MAC_RE.search(text)
    assert found is not None, text[:200]
    return "{" + text[found.end():], found.group(1)


def forged_info(robot: int, scale: float = 5.0) -> LocalInformation:
    """A plausible but false estimate: samples of a slip surface ``scale`` times the true one."""
    patches = {}
    for patch, (X, Y, rng) in make_samples(robot, 99, (0, 4)).items():
        patches[patch] = robot_contribution(X, scale * Y, input_range=rng)
    return LocalInformation(robot, 1000, patches)


def out_of_bounds_info(robot: int) -> LocalInformation:
    """Symmetric, finite, but no X'WX: a negative diagonal and an absurd information vector."""
    F = np.stack([-np.eye(P)] * NUM_OUTPUTS) * 1e3
    a = np.full((NUM_OUTPUTS, P), 1e300)
    return LocalInformation(robot, 1000, {0: PatchInformation(F, a, 10)})


# ---- tests --------------------------------------------------------------------------------------
def test_without_a_key_the_node_says_it_runs_unsigned_and_the_key_is_never_logged(
        ros_context, capfd, monkeypatch, tmp_path):
    def make(**params):
        node = ConsensusNode(context=ros_context, namespace="/robot_0",
                             parameter_overrides=parameter_overrides({"robot": 0, "ring": [0, 1], **params}))
        node.destroy_node()
        return capfd.readouterr()

    monkeypatch.delenv("SLIP_FLEET_KEY", raising=False)
    out = make()
    assert "UNSIGNED" in out.err + out.out
    out = make(insecure=True)                    # said on purpose: the node says so, differently
    assert "INSECURE (insecure = true)" in out.err + out.out
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY + b"\n")
    out = make(key_file=str(key_file))
    assert "signed with the fleet key" in out.err + out.out and "UNSIGNED" not in out.err + out.out
    assert KEY.decode() not in out.err + out.out
    monkeypatch.setenv("SLIP_FLEET_KEY", "env-fleet-key-42")
    out = make()
    assert "signed with the fleet key" in out.err + out.out and "env-fleet-key-42" not in out.err + out.out


def _run_updates(ros_context, executor, key_file, spoof: bool):
    """Three updates on a 3-robot ring (the spoofer attacks robot 1 during update 2)."""
    ring = ConsensusRing(ros_context, executor, 3, key_file=str(key_file))
    data = {u: {r: make_samples(r, u, (0, 4)) for r in range(3)} for u in (1, 2, 3)}
    sent: dict[str, int] = {}
    injected: set[str] = set()

    def genuine_collects() -> list[str]:
        return [t for t in ring.inbox[1] if t not in injected and '"kind":"collect"' in t]

    try:
        ring.feed(1, 0, data[1])
        models = {1: ring.wait_models(1, 0)}
        if spoof:
            assert spin_until(executor, lambda: any('"sum":{' in t for t in genuine_collects()), 10), \
                "no collect reached robot 1"
            body, mac = strip_mac(genuine_collects()[0])
            # tokens are HMAC-SHA256 over their canonical JSON (checked independently of the codec)
            assert hmac.compare_digest(mac, hmac.new(KEY, body.encode(), hashlib.sha256).hexdigest())
            assert body == json.dumps(json.loads(body), sort_keys=True, separators=(",", ":"))

            def attack() -> None:
                rnd = ring.nodes[1].ring._latest.get(0, 0) + 1      # the next round robot 1 expects
                forged = Token("collect", rnd, 0, 1, 0, 1, (0, 1, 2), (), RoundSums.of(forged_info(0)))
                oob = Token("collect", rnd, 0, 1, 0, 1, (0, 1, 2), (), RoundSums.of(out_of_bounds_info(0)))
                stranger = Token("collect", rnd, 7, 1, 7, 1, (7, 1, 2), (), RoundSums.of(forged_info(7)))
                fresh = [t for t in genuine_collects() if '"sum":{' in t][-1]   # one with a sum
                fresh_body, _ = strip_mac(fresh)
                tampered = re.sub(r'"n":(\d+)', lambda m: f'"n":{int(m.group(1)) + 1}', fresh, count=1)
                assert tampered != fresh
                latest = ring.nodes[1].ring._latest.get(0, 0)
                older = [t for t in genuine_collects() if json.loads(t)["round"] < latest]
                batch = [
                    (encode_token(forged, None), "unsigned"),
                    (encode_token(forged, b"a-guessed-key"), "bad_signature"),
                    (tampered, "bad_signature"),
                    *([(older[0], "stale_round")] if older else []),       # replay of an old round
                    (encode_token(oob, KEY), "out_of_bounds"),            # even from a key holder
                    (encode_token(stranger, KEY), "unknown_robot"),
                    (sign_text(fresh_body.replace('"hop":', '"hop":NaN,"x":', 1), KEY), "non_finite"),
                ]
                for text, kind in batch:
                    if kind != "stale_round":      # a replay is a genuine text
                        injected.add(text)
                    ring.inbox_pub[1].publish(String(data=text))
                    sent[kind] = sent.get(kind, 0) + 1

            last = [0.0]

            # one batch a second while update 2's rounds run (a flood is another attack: a node
            # busy with junk answers late and its peers skip it, see the module docstring)
            def during() -> None:
                if time.monotonic() - last[0] > 1.0:
                    last[0] = time.monotonic()
                    attack()

            ring.feed(2, 0, data[2])
            attack()
            models[2] = ring.wait_models(2, 0, during=during)
            while sent["unsigned"] < 3 or sent.get("stale_round", 0) < 3:   # a few of each
                attack()
                spin_until(executor, lambda: False, 1.0)
        else:
            ring.feed(2, 0, data[2])
            models[2] = ring.wait_models(2, 0)
        ring.feed(3, 0, data[3])
        models[3] = ring.wait_models(3, 0)
        spin_until(executor, lambda: all(len(ring.status[r]) >= 3 for r in range(3)), 5.0)
        coeffs = {(u, r): coefficients(m) for u, per in models.items() for r, m in per.items()}
        contributors = {(u, r): list(m.contributors) for u, per in models.items() for r, m in per.items()}
        stats = {r: dict(ring.nodes[r].ring.stats) for r in range(3)}
        status = {r: status_kinds(ring.last_status(r)) for r in range(3)}
        genuine = [t for t in ring.inbox[1] if t not in injected]
    finally:
        ring.close()
    return coeffs, contributors, stats, status, sent, data, genuine


@pytest.mark.slow
def test_spoofing_node_cannot_change_the_global_model(ros_context, executor, tmp_path, capfd):
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY)
    clean, contrib_clean, _, _, _, data, genuine = _run_updates(ros_context, executor, key_file, False)
    attacked, contrib_attacked, stats, status, sent, _, _ = _run_updates(ros_context, executor, key_file, True)
    # every genuine token on the ring is signed
    assert genuine and all('"hmac":"' in t for t in genuine)
    # the spoofer's tokens were all rejected, by kind, and counted in consensus_status
    victim = stats[1]
    summary = (f"\nspoofer sent {sent}; robot 1 rejected "
               f"{ {k[9:]: v for k, v in victim.items() if k.startswith('rejected_') and v} }; "
               f"its consensus_status says {status[1]}")
    for kind, n in sent.items():
        if kind == "stale_round":
            assert victim["rejected_stale_round"] >= n
        else:
            assert victim[f"rejected_{kind}"] == n, (kind, victim[f"rejected_{kind}"], n)
        assert status[1].get(kind, 0) >= n, (kind, status[1])
    assert victim["internal_errors"] == 0
    # ... and the global model of every update is bit-identical to the run without the spoofer
    for key, c in clean.items():
        assert contrib_clean[key] == contrib_attacked[key] == [0, 1, 2], key
        assert sorted(c) == sorted(attacked[key]) == [0, 4]
        for patch in c:
            assert c[patch].tobytes() == attacked[key][patch].tobytes(), (key, patch)
    # ... which is the pooled least-squares fit of the robots' own samples
    for (update, _), c in clean.items():
        for patch, theta in c.items():
            ref = pooled_fit(data[update], patch)
            assert np.max(np.abs(theta - ref)) < 1e-8 * np.max(np.abs(ref)), (update, patch)
    captured = capfd.readouterr()
    assert KEY.decode() not in captured.out + captured.err
    with capfd.disabled():
        print(summary)
