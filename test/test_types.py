"""Type check as a test: mypy (mypy.ini) over the pure packages, which need no rclpy: slip_domain,
slip_analysis and slip_offline; and over slip_view, whose node module only wraps its pure ones."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_mypy_is_clean():
    result = subprocess.run([sys.executable, "-m", "mypy", "--config-file", str(ROOT / "mypy.ini"),
                             "--cache-dir", "/dev/null"],
                            cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
