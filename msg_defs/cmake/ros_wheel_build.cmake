# Building a ROS 2 interface package against the PyPI ROS 2 Jazzy wheels (pip +
# scikit-build-core, tools/build_msgs.sh), shared by msg_defs/ (density_planner_msgs)
# and vendor/tf2_msgs/. Both macros only change what a wheel environment gets wrong, so
# a package that calls them only in a wheel build is unaffected in a sourced ROS prefix.
#
#   ros_wheel_setup()            before find_package(ament_cmake ...)
#   ros_wheel_c_generators_only() after find_package(rosidl_default_generators ...)
#   ros_wheel_fix_py_targets()   after rosidl_generate_interfaces(...)
#
# Macros, not functions: they set CMAKE_PREFIX_PATH, PYTHON_INSTALL_DIR and Python3_*
# in the caller's scope.

macro(ros_wheel_setup)
  find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

  # The ROS wheels install an ament prefix (lib/, share/, include/) into the
  # root of the Python environment; find it from ament_package's location.
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import ament_package, os; print(os.path.abspath(os.path.join(os.path.dirname(ament_package.__file__), '..', '..', '..', '..')))"
    OUTPUT_VARIABLE _rwb_ros_prefix
    OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _rwb_result)
  if(NOT _rwb_result EQUAL 0 OR NOT EXISTS "${_rwb_ros_prefix}/share/ament_cmake_core")
    message(FATAL_ERROR
      "${PROJECT_NAME}: cannot locate the ROS 2 wheel prefix from "
      "'${Python3_EXECUTABLE}' (got '${_rwb_ros_prefix}'). Install the build-time "
      "wheels into the target environment first and build with "
      "'pip install --no-build-isolation' (tools/build_msgs.sh does both).")
  endif()
  message(STATUS "${PROJECT_NAME}: ROS 2 wheel prefix ${_rwb_ros_prefix}")
  list(PREPEND CMAKE_PREFIX_PATH "${_rwb_ros_prefix}")
  if(DEFINED ENV{AMENT_PREFIX_PATH} AND NOT "$ENV{AMENT_PREFIX_PATH}" STREQUAL "")
    set(ENV{AMENT_PREFIX_PATH} "${_rwb_ros_prefix}:$ENV{AMENT_PREFIX_PATH}")
  else()
    set(ENV{AMENT_PREFIX_PATH} "${_rwb_ros_prefix}")
  endif()

  # Python modules go where pip puts purelib relative to the data root
  # (scikit-build-core installs the whole ament layout under wheel "/data",
  # i.e. the environment root, exactly like the ROS wheels themselves).
  if(NOT DEFINED PYTHON_INSTALL_DIR)
    execute_process(
      COMMAND "${Python3_EXECUTABLE}" -c
        "import os, sysconfig; print(os.path.relpath(sysconfig.get_path('purelib'), sysconfig.get_path('data')).replace(os.sep, '/'))"
      OUTPUT_VARIABLE _rwb_pyinstall
      OUTPUT_STRIP_TRAILING_WHITESPACE)
    set(PYTHON_INSTALL_DIR "${_rwb_pyinstall}" CACHE INTERNAL "Python install dir relative to the prefix")
  endif()
endmacro()

macro(ros_wheel_c_generators_only)
  # The wheels hold rclpy but no rclcpp: nothing in a wheel environment can use the C++
  # message headers and type supports, and compiling them (generator_cpp, typesupport_cpp,
  # introspection_cpp, fastrtps_cpp) is most of an interface package's build time. Keep
  # every other generator, in its registered order: the type description (RIHS01 hashes),
  # C, the C type supports (introspection_c, fastrtps_c: rmw_fastrtps_cpp serializes
  # rclpy's messages with the latter) and Python.
  set(_rwb_cpp_generators rosidl_generator_cpp rosidl_typesupport_cpp
    rosidl_typesupport_introspection_cpp rosidl_typesupport_fastrtps_cpp)
  set(_rwb_kept)
  foreach(_rwb_ext IN LISTS AMENT_EXTENSIONS_rosidl_generate_idl_interfaces)
    string(REPLACE ":" ";" _rwb_ext_parts "${_rwb_ext}")
    list(GET _rwb_ext_parts 0 _rwb_ext_pkg)
    if(NOT _rwb_ext_pkg IN_LIST _rwb_cpp_generators)
      list(APPEND _rwb_kept "${_rwb_ext}")
    endif()
  endforeach()
  set(AMENT_EXTENSIONS_rosidl_generate_idl_interfaces ${_rwb_kept})
  message(STATUS "${PROJECT_NAME}: interface generators (no C++ in a wheel build): ${_rwb_kept}")
endmacro()

macro(ros_wheel_fix_py_targets)
  # The wheels' exported <pkg>__rosidl_generator_py targets carry the include
  # directories of the machine that built them (e.g. /opt/python/cp311-...),
  # which CMake rejects.  rosidl_generate_interfaces() finds further packages
  # itself, so fix every imported target only now; only targets with a
  # non-existent include directory are touched.
  get_directory_property(_rwb_imported IMPORTED_TARGETS)
  foreach(_rwb_target IN LISTS _rwb_imported)
    if(_rwb_target MATCHES "__rosidl_generator_py$")
      get_target_property(_rwb_incs ${_rwb_target} INTERFACE_INCLUDE_DIRECTORIES)
      set(_rwb_stale FALSE)
      foreach(_rwb_inc IN LISTS _rwb_incs)
        if(_rwb_inc AND NOT EXISTS "${_rwb_inc}")
          set(_rwb_stale TRUE)
        endif()
      endforeach()
      if(_rwb_stale)
        set_target_properties(${_rwb_target} PROPERTIES
          INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
      endif()
    endif()
  endforeach()
endmacro()
