"""ament_python package slip_consensus."""
from setuptools import find_packages, setup

package_name = "slip_consensus"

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
    description=("Average consensus (seed eq. 17-18) over a ring: the token protocol and its JSON codec, signed "
                 "with the fleet key; the consensus node."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "consensus = slip_consensus.consensus_node:main",
        ],
    },
)
