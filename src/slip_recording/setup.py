"""ament_python package slip_recording."""
from setuptools import find_packages, setup

package_name = "slip_recording"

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
    description=("Recording and playback of fleet runs: the recorder node, the rosbag2 (MCAP) writer, recovery of "
                 "a bag whose recorder died, the bag reader, play."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "recorder = slip_recording.recorder_node:main",
            "play = slip_recording.play:main",
        ],
    },
)
