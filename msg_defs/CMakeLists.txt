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

if(DENSITY_PLANNER_MSGS_WHEEL_BUILD)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

  # The ROS wheels install an ament prefix (lib/, share/, include/) into the
  # root of the Python environment; find it from ament_package's location.
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import ament_package, os; print(os.path.abspath(os.path.join(os.path.dirname(ament_package.__file__), '..', '..', '..', '..')))"
    OUTPUT_VARIABLE _dpm_ros_prefix
    OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _dpm_result)
  if(NOT _dpm_result EQUAL 0 OR NOT EXISTS "${_dpm_ros_prefix}/share/ament_cmake_core")
    message(FATAL_ERROR
      "density_planner_msgs: cannot locate the ROS 2 wheel prefix from "
      "'${Python3_EXECUTABLE}' (got '${_dpm_ros_prefix}'). Install the build-time "
      "wheels into the target environment first and build with "
      "'pip install --no-build-isolation' (tools/build_msgs.sh does both).")
  endif()
  message(STATUS "density_planner_msgs: ROS 2 wheel prefix ${_dpm_ros_prefix}")
  list(PREPEND CMAKE_PREFIX_PATH "${_dpm_ros_prefix}")
  if(DEFINED ENV{AMENT_PREFIX_PATH} AND NOT "$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
    set(ENV{AMENT_PREFIX_PATH} "${_dpm_ros_prefix}:$ENV{AMENT_PREFIX_PATH}")
  else()
    set(ENV{AMENT_PREFIX_PATH} "${_dpm_ros_prefix}")
  endif()

  # Python modules go where pip puts purelib relative to the data root
  # (scikit-build-core installs the whole ament layout under wheel "/data",
  # i.e. the environment root, exactly like the ROS wheels themselves).
  if(NOT DEFINED PYTHON_INSTALL_DIR)
    execute_process(
      COMMAND "${Python3_EXECUTABLE}" -c
        "import os, sysconfig; print(os.path.relpath(sysconfig.get_path('purelib'), sysconfig.get_path('data')).replace(os.sep, '/'))"
      OUTPUT_VARIABLE _dpm_pyinstall
      OUTPUT_STRIP_TRAILING_WHITESPACE)
    set(PYTHON_INSTALL_DIR "${_dpm_pyinstall}" CACHE INTERNAL "Python install dir relative to the prefix")
  endif()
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
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs nav_msgs
)

if(DENSITY_PLANNER_MSGS_WHEEL_BUILD)
  # The wheels' exported <pkg>__rosidl_generator_py targets carry the include
  # directories of the machine that built them (e.g. /opt/python/cp311-...),
  # which CMake rejects.  rosidl_generate_interfaces() finds further packages
  # itself, so fix every imported target only now; only targets with a
  # non-existent include directory are touched.
  get_directory_property(_dpm_imported IMPORTED_TARGETS)
  foreach(_dpm_target IN LISTS _dpm_imported)
    if(_dpm_target MATCHES "__rosidl_generator_py$")
      get_target_property(_dpm_incs ${_dpm_target} INTERFACE_INCLUDE_DIRECTORIES)
      set(_dpm_stale FALSE)
      foreach(_dpm_inc IN LISTS _dpm_incs)
        if(_dpm_inc AND NOT EXISTS "${_dpm_inc}")
          set(_dpm_stale TRUE)
        endif()
      endforeach()
      if(_dpm_stale)
        set_target_properties(${_dpm_target} PROPERTIES
          INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
      endif()
    endif()
  endforeach()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
