"""Build script for the lfo_msgs_py ament_python package (colcon and pip alike)."""

from setuptools import find_packages, setup

PACKAGE = "lfo_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="lfo developers",
    maintainer_email="lfo@example.com",
    description="The lfo ROS 2 contract: topic names, message types, QoS profiles and codecs.",
    license="Apache-2.0",
    python_requires=">=3.10",
)
