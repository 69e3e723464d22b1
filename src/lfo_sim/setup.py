"""Build script for the lfo_sim ament_python package (colcon and pip alike)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "lfo_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    # built-in maps and rooms
    package_data={"lfo_sim": ["maps/*.txt"], "lfo_sim.diffdrive": ["rooms/*.txt", "README.md"]},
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
    install_requires=["setuptools", "lfo_msgs_py", "numpy"],
    extras_require={"test": ["pytest"]},  # what colcon test runs the package's test/ with
    zip_safe=False,
    maintainer="lfo developers",
    maintainer_email="lfo@example.com",
    description="The vacuum-cleaner grid world and its five experts, the differential-drive robot world and its "
                "demonstrators, and the simulator and expert nodes.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            'simulator = lfo_sim.nodes.simulator:main',
            'expert = lfo_sim.nodes.expert:main'
        ],
        # closed-loop worlds the learner finds without importing the simulator (lfo experiment closed-loop)
        "lfo.worlds": ["grid = lfo_sim.closed_loop:GridEnv", "diffdrive = lfo_sim.closed_loop:DiffDriveEnv"],
    },
)
