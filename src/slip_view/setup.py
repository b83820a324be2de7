"""ament_python package slip_view."""
from glob import glob

from setuptools import find_packages, setup

package_name = "slip_view"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/layouts", glob("layouts/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slip-fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=("The fleet seen live in the Foxglove app: a viewer node that serves the fleet's topics and the "
                 "learned slip map, the robots and the ring's state over Foxglove's WebSocket protocol."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "viewer = slip_view.viewer_node:main",
        ],
    },
)
