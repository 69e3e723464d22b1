"""Build script for the lfo_msgs_py ament_python package (colcon and pip alike)."""

from setuptools import find_packages, setup

PACKAGE = "lfo_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["fastdds_profiles.xml"]},  # lfo_msgs_py.dds
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    # Python distributions only: the ROS packages (rclpy, the message packages, ...) are exec_depends in
    # package.xml, found by rosdep or coming from the ros-jazzy-* wheels of requirements.txt; naming them here
    # would break `pip check` and pkg_resources on a ROS install, where they have no distribution metadata.
    # scripts/setup.sh installs with --no-deps (requirements.txt pins the versions), so this is metadata for
    # pip users; tests/test_manifests.py checks it against the imports.
    install_requires=["setuptools", "PyYAML"],
    extras_require={"test": ["pytest"]},  # what colcon test runs the package's test/ with
    zip_safe=False,
    maintainer="lfo developers",
    maintainer_email="lfo@example.com",
    description="The lfo ROS 2 contract: topic names, message types, QoS profiles and codecs.",
    license="Apache-2.0",
    python_requires=">=3.10",
)
