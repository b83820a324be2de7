"""ament_python package slip_estimator."""
from setuptools import find_packages, setup

package_name = "slip_estimator"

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
    description=("Robust IRLS slip estimation from wheel speeds in information form: per-patch and position-aware "
                 "slip maps, distributed IRLS rounds, the update schedule; the estimator node."),
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "estimator = slip_estimator.estimator_node:main",
        ],
    },
)
