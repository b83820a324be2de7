"""The Python packages import, and each console script they declare is installed and resolves."""
from __future__ import annotations

import importlib
import importlib.metadata as md
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ["slip_common", "slip_sim", "slip_estimator", "slip_controller", "slip_consensus", "slip_fleet"]


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_from_the_workspace(package):
    module = importlib.import_module(package)
    # the import must come from this checkout (through install/), not from somewhere else
    assert pathlib.Path(module.__file__).resolve().is_relative_to(ROOT / "src" / package)


@pytest.mark.parametrize("package", PACKAGES)
def test_console_scripts_installed(package):
    dist = md.distribution(package.replace("_", "-"))
    scripts = [ep for ep in dist.entry_points if ep.group == "console_scripts"]
    declared = {line.split("=")[0].strip().strip('"') for line in
                (ROOT / "src" / package / "setup.py").read_text().splitlines()
                if f"= {package}." in line}
    assert {ep.name for ep in scripts} == declared
    for ep in scripts:
        path = ROOT / "install" / package / "lib" / package / ep.name
        assert path.is_file() and os.access(path, os.X_OK), f"{path} is not installed"
        assert callable(ep.load()), f"{ep.value} does not resolve"


@pytest.mark.parametrize("package", PACKAGES + ["slip_msgs"])
def test_package_is_in_the_ament_index(package):
    from ament_index_python.packages import get_package_share_directory
    share = pathlib.Path(get_package_share_directory(package))
    assert (share / "package.xml").is_file()
    assert '<package format="3">' in (share / "package.xml").read_text()


@pytest.mark.parametrize("package", PACKAGES)
def test_the_imports_of_a_package_are_the_dependencies_its_package_xml_declares(package):
    import re
    manifest = (ROOT / "src" / package / "package.xml").read_text()
    declared = set(re.findall(r"<(?:exec_)?depend>(slip_[a-z]+)</", manifest))
    imported = set()
    for path in (ROOT / "src" / package / package).rglob("*.py"):
        imported |= set(re.findall(r"^\s*(?:from|import) (slip_[a-z]+)", path.read_text(), re.M))
    assert imported - {package} == declared
