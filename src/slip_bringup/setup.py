"""ament_python package slip_bringup."""
from glob import glob

from setuptools import find_packages, setup

package_name = "slip_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slip-fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=("Bringup of the slip fleet: the fleet configuration, its schema and shipped presets, the "
                 "orchestrator (one process per node, one part per host), the monitor and the in-process fleet."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "fleet = slip_bringup.orchestrator:main",
        ],
    },
)
