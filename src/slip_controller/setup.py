"""ament_python package slip_controller."""
from glob import glob

from setuptools import find_packages, setup

package_name = "slip_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/data", glob("data/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slip-fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=("Periodic-spline reference trajectory (seed eq. 20-26) and Lyapunov tracking controller with slip"
                 " compensation (seed eq. 7-10, 19): none, exponential, IRLS."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "controller = slip_controller.controller_node:main",
        ],
    },
)
