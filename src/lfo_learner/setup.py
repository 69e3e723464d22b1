"""Build script for the lfo_learner ament_python package (colcon and pip alike)."""

from setuptools import find_packages, setup

PACKAGE = "lfo_learner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={"lfo_learner.data": ["feature_specs/*.yaml", "feature_specs/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="lfo developers",
    maintainer_email="lfo@example.com",
    description="Learning from observation: MCAP traces, LfODBN/IOHMM by EM, baselines, and the lfo nodes.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            'recorder = lfo_learner.nodes.recorder:main',
            'player = lfo_learner.nodes.player:main',
            'learner = lfo_learner.nodes.learner:main',
            'lfo = lfo_learner.cli:main'
        ],
    },
)
