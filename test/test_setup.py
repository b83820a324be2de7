"""scripts/setup.sh is idempotent: a second run prints nothing and changes nothing in install/."""
from __future__ import annotations

import os
import pathlib
import subprocess
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _snapshot(top: pathlib.Path) -> dict[str, float]:
    return {str(p): p.lstat().st_mtime_ns for p in top.rglob("*")}


def test_second_setup_run_changes_nothing():
    env = {k: v for k, v in os.environ.items()}
    before_install = _snapshot(ROOT / "install")
    before_stamp = (ROOT / ".venv" / ".slip-env-stamp").read_text()
    start = time.monotonic()
    result = subprocess.run([str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True,
                            env=env, timeout=300)
    elapsed = time.monotonic() - start
    print(f"second setup.sh run: {elapsed:.2f} s")
    assert result.returncode == 0, result.stderr
    assert result.stdout == "" and result.stderr == "", "setup.sh must be quiet when nothing changed"
    assert _snapshot(ROOT / "install") == before_install
    assert (ROOT / ".venv" / ".slip-env-stamp").read_text() == before_stamp


def test_setup_fails_with_one_line_reason_on_old_python(tmp_path):
    fake = tmp_path / "python3"
    fake.write_text("#!/bin/sh\nif [ \"$1\" = -c ]; then case \"$2\" in *version_info*) exit 1;; "
                    "*) echo 3.8.10;; esac; fi\n")
    fake.chmod(0o755)
    result = subprocess.run([str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True,
                            env={**os.environ, "PYTHON": str(fake)}, timeout=60)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "too old" in lines[0] and "3.10" in lines[0]


def test_setup_fails_with_one_line_reason_without_cmake(tmp_path):
    # a PATH with python but no cmake
    bindir = tmp_path / "bin"
    bindir.mkdir()
    for tool in ("python3", "sha256sum", "cut", "cat", "dirname", "find", "sort", "xargs", "mkdir",
                 "sed", "rm", "timeout", "env", "bash", "tail", "g++"):
        for d in ("/usr/bin", "/bin", "/usr/local/bin"):
            if os.path.exists(os.path.join(d, tool)):
                (bindir / tool).symlink_to(os.path.join(d, tool))
                break
    real_python = subprocess.run(["bash", "-c", "command -v python3"], capture_output=True,
                                 text=True, env={"PATH": "/usr/local/bin:/usr/bin:/bin"}).stdout.strip()
    (bindir / "python3").unlink(missing_ok=True)
    (bindir / "python3").symlink_to(real_python)
    result = subprocess.run(["/bin/bash", str(ROOT / "scripts" / "setup.sh")], capture_output=True,
                            text=True, env={"PATH": str(bindir), "HOME": os.environ.get("HOME", "/")},
                            timeout=60)
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cmake" in lines[0], result.stderr


def _env_after_sourcing(extra: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items()
           if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")}
    result = subprocess.run(["bash", "-c", 'source scripts/env.sh && echo "$FASTRTPS_DEFAULT_PROFILES_FILE"'],
                            cwd=ROOT, capture_output=True, text=True, env={**env, **extra}, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_env_sets_the_fast_dds_discovery_profile_unless_the_user_has_one():
    import xml.etree.ElementTree as ET

    profile = _env_after_sourcing({})
    assert profile == str(ROOT / "config" / "fastdds.xml")
    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    participant = ET.parse(profile).getroot().find("p:participant", ns)
    assert participant.get("is_default_profile") == "true"
    period = participant.find("p:rtps/p:builtin/p:discovery_config/p:leaseAnnouncement", ns)
    assert (period.find("p:sec", ns).text, period.find("p:nanosec", ns).text) == ("0", "500000000")
    writer = ET.parse(profile).getroot().find("p:data_writer", ns)
    assert writer.get("is_default_profile") == "true"
    heartbeat = writer.find("p:times/p:heartbeatPeriod", ns)
    assert (heartbeat.find("p:sec", ns).text, heartbeat.find("p:nanosec", ns).text) == ("0", "100000000")
    assert _env_after_sourcing({"FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"}) == "/mine.xml"
    assert _env_after_sourcing({"FASTDDS_DEFAULT_PROFILES_FILE": "/mine.xml"}) == ""
    assert _env_after_sourcing({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}) == ""
