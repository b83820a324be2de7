"""ament_python package slip_domain."""
from setuptools import find_packages, setup

package_name = "slip_domain"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ['data/*.yaml']},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slip-fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=("The domain model the simulator and the robot side share: the MAXXII's geometry, terrain maps and"
                 " smooth friction fields, and slip from measurements (seed eq. 11-16). Pure Python."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
        ],
    },
)
