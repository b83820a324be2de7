"""ament_python package slip_analysis."""
from setuptools import find_packages, setup

package_name = "slip_analysis"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="slip-fleet maintainers",
    maintainer_email="maintainers@slipfleet.org",
    description=("Analysis of recorded fleet runs without ROS: run data from the bag, metrics, the seed's figures,"
                 " the report, and the comparison of strategies."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "analyze = slip_analysis.analyze:main",
            "compare = slip_analysis.compare:main",
        ],
    },
)
