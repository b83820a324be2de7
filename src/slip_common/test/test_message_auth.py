"""The fleet key (where nodes find it, how it is made) and signed messages: a signed message
verifies, any change of any field or another key does not, and without a key nothing is checked."""
from __future__ import annotations

import os
import stat

import pytest

from slip_common.fleet_key import KEY_ENV, load_key, main, make_key, make_key_file
from slip_common.message_auth import BAD_SIGNATURE, UNSIGNED, sign, verify
from slip_msgs.msg import LocalInformation, PatchModel, SlipModel


def _model() -> SlipModel:
    m = SlipModel(robot=2, round=7, update=3, irls_iteration=1, feature_set="full", degree=3)
    m.patches = [PatchModel(patch=0, coefficients=[0.1, -0.2, 0.3], valid=True)]
    m.header.stamp.sec = 12
    return m


def test_a_signed_message_verifies_and_any_change_does_not():
    key = make_key().encode()
    msg = sign(_model(), key)
    assert len(msg.mac) == 64 and verify(msg, key) is None
    for change in (lambda m: setattr(m, "round", 8), lambda m: setattr(m, "robot", 1),
                   lambda m: setattr(m.patches[0], "coefficients", [0.1, -0.2, 0.30000001]),
                   lambda m: setattr(m.header.stamp, "sec", 13)):
        forged = sign(_model(), key)
        change(forged)
        assert verify(forged, key) == BAD_SIGNATURE
    assert verify(msg, make_key().encode()) == BAD_SIGNATURE      # another fleet's key
    assert verify(_model(), key) == UNSIGNED
    assert verify(_model(), None) is None and sign(_model(), None).mac == ""


def test_the_signature_binds_the_message_type():
    key = b"k" * 16
    info = sign(LocalInformation(robot=2, fit_index=7), key)
    assert verify(info, key) is None
    assert len({info.mac, sign(SlipModel(robot=2, round=7), key).mac}) == 2


def test_keys_come_from_the_file_or_the_environment(tmp_path, capsys):
    path = tmp_path / "fleet.key"
    assert main([str(path)]) == 0 and "wrote a new fleet key" in capsys.readouterr().out
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    key = load_key(str(path), environ={})
    assert key is not None and len(key) == 64 and key.decode() not in capsys.readouterr().out
    assert main([str(path)]) == 2                                  # never overwritten
    assert load_key("", environ={KEY_ENV: " abc \n"}) == b"abc"
    assert load_key("", environ={}) is None
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(ValueError, match="empty") as err:
        load_key(str(tmp_path / "empty"))
    assert str(tmp_path / "empty") in str(err.value)
    with pytest.raises(OSError):
        load_key(str(tmp_path / "missing"))
    assert make_key_file(tmp_path / "second").read_text().strip() != path.read_text().strip()
