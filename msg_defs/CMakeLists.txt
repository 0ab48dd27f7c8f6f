cmake_minimum_required(VERSION 3.21)
project(density_planner_msgs)

# ---------------------------------------------------------------------------
# Build from the PyPI ROS 2 wheels (pip + scikit-build-core, see pyproject.toml).
#
# scikit-build-core defines SKBUILD.  The wheel-specific fixes below only run
# then (or when DENSITY_PLANNER_MSGS_WHEEL_BUILD=ON is passed by hand) and only
# change what a wheel environment gets wrong, so a normal colcon build in a
# sourced ROS prefix is unaffected.
# ---------------------------------------------------------------------------
option(DENSITY_PLANNER_MSGS_WHEEL_BUILD "Build against ROS 2 wheels in a Python environment" OFF)
if(DEFINED SKBUILD)
  set(DENSITY_PLANNER_MSGS_WHEEL_BUILD ON)
endif()

# The wheel-specific steps (cmake/ros_wheel_build.cmake) are shared with vendor/tf2_msgs.
include("${CMAKE_CURRENT_LIST_DIR}/cmake/ros_wheel_build.cmake")
if(DENSITY_PLANNER_MSGS_WHEEL_BUILD)
  ros_wheel_setup()
endif()

if(CMAKE_COMPILER_IS_GNUCXX OR CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  add_compile_options(-Wall -Wextra -Wpedantic)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
if(DENSITY_PLANNER_MSGS_WHEEL_BUILD)
  ros_wheel_c_generators_only()
endif()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Obstacle.msg"
  "msg/Scenario.msg"
  "msg/ReferenceTrajectory.msg"
  "msg/SegmentRisk.msg"
  "msg/RiskReport.msg"
  "msg/SimEvent.msg"
  "msg/ReplanStatus.msg"
  "srv/EstimateRisk.srv"
  "srv/PlanReference.srv"
  "srv/CheckPath.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs nav_msgs
)

if(DENSITY_PLANNER_MSGS_WHEEL_BUILD)
  ros_wheel_fix_py_targets()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
