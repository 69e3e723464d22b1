"""Build script for the lfo_sim ament_python package (colcon and pip alike)."""

from setuptools import find_packages, setup

PACKAGE = "lfo_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={'lfo_sim': ['maps/*.txt']},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="lfo developers",
    maintainer_email="lfo@example.com",
    description="The vacuum-cleaner grid world, its five experts, and the simulator and expert nodes.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            'simulator = lfo_sim.nodes.simulator:main',
            'expert = lfo_sim.nodes.expert:main'
        ],
    },
)
