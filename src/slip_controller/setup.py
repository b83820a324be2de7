"""ament_python package slip_controller."""
from glob import glob

from setuptools import find_packages, setup

package_name = "slip_controller"
DESCRIPTION = ("Periodic-spline reference trajectory and Lyapunov tracking controller with slip compensation "
               "(none, exponential, IRLS).")

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["data/*.yaml", "data/*.npz"]},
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
            "controller = slip_controller.controller_node:main",
        ],
    },
)
