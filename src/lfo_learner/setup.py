"""Build script for the lfo_learner ament_python package (colcon and pip alike)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "lfo_learner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={"lfo_learner.data": ["feature_specs/*.yaml", "feature_specs/*.json", "feature_specs/*.md"],
                  "lfo_learner.viz_layout": ["*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", sorted(glob("launch/*.launch.xml"))),  # ros2 launch PACKAGE NAME.launch.xml
    ],
    # Python distributions only: the ROS packages (rclpy, the message packages, ...) are exec_depends in
    # package.xml, found by rosdep or coming from the ros-jazzy-* wheels of requirements.txt; naming them here
    # would break `pip check` and pkg_resources on a ROS install, where they have no distribution metadata.
    # scripts/setup.sh installs with --no-deps (requirements.txt pins the versions), so this is metadata for
    # pip users; tests/test_manifests.py checks it against the imports.
    install_requires=[
        "setuptools",
        "lfo_msgs_py",
        "lfo_sim",  # its simulator and expert executables (`lfo demo`), never imported
        "numpy",
        "PyYAML",
        "scikit-learn",
        "scipy",  # the NN baselines' Adam loop (sklearn's expit and xlogy, for its numbers bit for bit)
        "matplotlib",
        "numba",
        "llvmlite",  # numba's JIT, used directly by the EM kernels (a vectorisable log)
        "mcap",
        "zstandard",  # MCAP chunk compression (also a dependency of mcap)
        "lz4",
        "rosbags",
        "rich",
        "hmmlearn",  # `lfo bench em` compares against it
        "foxglove-sdk",  # lfo viz
        "dask[distributed]",  # lfo train --cluster
        "distributed",
    ],
    extras_require={"test": ["pytest"], "gru": ["torch==2.13.0"]},  # "test": what colcon test runs with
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
            'viz = lfo_learner.nodes.viz:main',
            'lfo = lfo_learner.cli:main'
        ],
    },
)
