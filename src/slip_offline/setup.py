"""ament_python package slip_offline."""
from setuptools import find_packages, setup

package_name = "slip_offline"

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
    description=("Offline tools without ROS: the one-process closed loop and the learners that equal the fleet, "
                 "oracle predictors, the exponential model's identification and the replay exporter."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "identify_exponential = slip_offline.identify_exponential:main",
            "export_replay = slip_offline.export_replay:main",
        ],
    },
)
