"""Stamp rules and matching shared by the controller and the estimator."""
import pytest

from slip_common.rotations import quaternion_from_yaw, yaw_from_quaternion
from slip_common.stamps import MAX_STAMP_LEAD_NS, RejectCounts, StampMatcher, is_stale, out_of_range

S = 1_000_000_000


def test_stamp_rules():
    now = 100 * S
    assert out_of_range(-1, now) and not out_of_range(0, now)
    assert not out_of_range(now + MAX_STAMP_LEAD_NS, now) and out_of_range(now + MAX_STAMP_LEAD_NS + 1, now)
    assert is_stale(now - S - 1, now, S) and not is_stale(now - S, now, S)


def test_groups_complete_when_every_topic_has_the_stamp():
    m = StampMatcher(("enc", "gps", "imu"))
    assert m.add("gps", 20, "g20") is None and m.add("enc", 20, "e20") is None
    assert m.add("gps", 40, "g40") is None
    assert m.add("imu", 20, "i20") == {"enc": "e20", "gps": "g20", "imu": "i20"}
    assert len(m) == 1                           # g40 waits
    m.drop_older(60)
    assert len(m) == 0


def test_pending_messages_are_bounded_oldest_first():
    m = StampMatcher(("gps", "imu"), max_pending=3)
    for t in range(10):
        m.add("gps", t, t)
    assert list(m.pending["gps"]) == [7, 8, 9]
    assert m.add("imu", 6, "late") is None       # its partner was dropped
    assert m.add("imu", 8, "i8") == {"gps": 8, "imu": "i8"}
    with pytest.raises(ValueError):
        StampMatcher(("a", "a"))


def test_reject_counts_say_when_to_log():
    r = RejectCounts()
    assert r.count("stamp") and not r.count("stamp") and r.count("stale_stamp")
    assert r == {"stamp": 2, "stale_stamp": 1}


def test_yaw_round_trip():
    import math
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        assert yaw_from_quaternion(*quaternion_from_yaw(yaw)) == pytest.approx(yaw, abs=1e-15)
    assert yaw_from_quaternion(0.0, 0.0, 1.0, 0.0) == pytest.approx(math.pi)
