"""ament_python package slip_fleet."""
from glob import glob

from setuptools import find_packages, setup

package_name = "slip_fleet"
DESCRIPTION = ("Bringup of the slip fleet: the fleet configuration and plan, the orchestrator, the in-process "
               "fleet, the monitor, the recorder and bag writer, bag reading and run analysis.")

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
    maintainer="Slip fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=DESCRIPTION,
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "recorder = slip_fleet.recorder_node:main",
        ],
    },
)
