"""How a fleet gets its key: made for the run on one host, the user's own from a file or the
environment, refused without one when split over hosts (unless insecure)."""
from __future__ import annotations

import pytest

from slip_bringup.fleet_config import load_config
from slip_bringup.orchestrator import main
from slip_bringup.runtime import describe_security, key_environment
from slip_common.fleet_key import KEY_ENV


def test_one_host_makes_a_key_for_each_run(monkeypatch):
    monkeypatch.delenv(KEY_ENV, raising=False)
    cfg = load_config(None)
    a, b = key_environment(cfg, split=False), key_environment(cfg, split=False)
    assert set(a) == {KEY_ENV} and len(a[KEY_ENV]) == 64 and a != b
    line = describe_security(cfg, a)
    assert "signed with a key made for this run" in line and a[KEY_ENV] not in line


def test_the_users_key_is_used_as_it_is(monkeypatch, tmp_path):
    monkeypatch.delenv(KEY_ENV, raising=False)
    key = tmp_path / "fleet.key"
    key.write_text("0123456789abcdef\n")
    cfg = load_config(None, {"key_file": str(key)})
    assert key_environment(cfg, split=True) == {}
    assert "0123456789abcdef" not in describe_security(cfg, {})
    monkeypatch.setenv(KEY_ENV, "from-the-environment")
    assert key_environment(load_config(None), split=True) == {}


def test_a_split_fleet_without_a_key_is_refused_unless_insecure(monkeypatch, capsys):
    monkeypatch.delenv(KEY_ENV, raising=False)
    with pytest.raises(ValueError, match="needs the same fleet key on every host.*--insecure"):
        key_environment(load_config(None), split=True)
    cfg = load_config(None, {"insecure": True})
    assert key_environment(cfg, split=True) == {}
    assert "INSECURE" in describe_security(cfg, {})
    # the command line: one line, exit status 2, before any process starts
    assert main(["--part", "world", "--robots", "2"]) == 2
    err = capsys.readouterr().err
    assert "python -m slip_common.fleet_key" in err and len(err.strip().splitlines()) == 1


def test_the_former_key_name_is_refused_with_the_new_one():
    with pytest.raises(ValueError, match="consensus.key_file' was renamed: use key_file"):
        load_config(None, {"consensus.key_file": "/tmp/fleet.key"})
