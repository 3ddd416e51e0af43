# A stand-in for ROS 2's tf2_msgs (geometry2), built by scripts/setup.sh only where no tf2_msgs is
# installed (the Jazzy wheels have none): TFMessage alone, with the upstream definition, so that its
# type (name and hash) is the real one and /tf interoperates with tf2 on a full ROS install.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
