"""Files a package ships (configs, data tables, message definitions), found where ROS installs them.

``share_path(package, ...)`` is the package's share directory from the ament index, which a plain
``colcon build`` and a ``--symlink-install`` both fill; from a source checkout that was never
built, the same path under ``src/<package>/``. Pure Python: ament_index_python, no rclpy.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["share_path"]

_SRC = Path(__file__).resolve().parents[2]     # src/ of a checkout: src/slip_common/slip_common/share.py


def share_path(package: str, *parts: str) -> Path:
    """``<share of package>/<parts>``; the checkout's ``src/<package>/<parts>`` when the package is
    not in the ament index or its share directory lacks the file."""
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = Path(get_package_share_directory(package), *parts)
        if installed.exists():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    return _SRC.joinpath(package, *parts)
