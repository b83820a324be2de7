"""ament_python package slip_sim."""
from setuptools import find_packages, setup

package_name = "slip_sim"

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
    description=("Tracked-vehicle terramechanics simulator (Wong, firm ground), sensor noise (seed Table I), "
                 "ground-truth slip surfaces and the world's lockstep clock: the world and simulator nodes."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "world = slip_sim.world_node:main",
            "simulator = slip_sim.simulator_node:main",
        ],
    },
)
