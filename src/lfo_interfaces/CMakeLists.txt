# The lfo interface package: rosidl generates C, C++ and Python code plus the Fast DDS / introspection type
# supports for the messages below. Built by scripts/build_interfaces.sh into the venv, or by colcon in a ROS
# install like any other interface package.
cmake_minimum_required(VERSION 3.8)
project(lfo_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ActionDistribution.msg"
  "msg/Belief.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
