cmake_minimum_required(VERSION 3.14)
project(wmr_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/CircleObstacle.msg"
  "msg/ObstacleArray.msg"
  "msg/Trajectory.msg"
  "msg/TriggerEvent.msg"
  "msg/CriticState.msg"
  "msg/PlannerStatus.msg"
  "srv/PlanTrajectory.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs nav_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
