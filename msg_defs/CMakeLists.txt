cmake_minimum_required(VERSION 3.8)
project(empose_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

# The .msg files are also read without ROS by empose_ros/msgs/typestore.py (single source of the types).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TrackerArray.msg"
  "msg/BodyEstimate.msg"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
