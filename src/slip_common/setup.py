"""ament_python package slip_common."""
from setuptools import find_packages, setup

package_name = "slip_common"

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
    description=("What every node of the slip fleet shares: parameter declarations (its own and the ones several "
                 "nodes share), the topic table, QoS profiles, the lockstep READY handshake, sensor stamp rules, "
                 "CDR field readers, the message type store (rosbags) and the lookup of shipped files."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
        ],
    },
)
