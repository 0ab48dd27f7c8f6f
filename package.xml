<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>density_planner_ros</name>
  <version>0.1.0</version>
  <description>Online collision-risk checking of planned motion from a learned reachable-state
    density (Liouville), with perturbation replanning (Meng et al., "Case Studies for Computing
    Density of Reachable States for Safe Autonomous Motion Planning").</description>
  <maintainer email="maintainers@density-planner-ros.invalid">density_planner_ros maintainers</maintainer>
  <license>MIT</license>

  <!-- Every package the code imports (test/test_package_xml.py checks it): ROS packages by
       name, Python libraries by their rosdep keys (rosdistro rosdep/python.yaml). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>density_planner_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-distributed</exec_depend>  <!-- dask.distributed, for the evaluation on a cluster -->
  <!-- pip-only keys (no distribution package): rosdep installs them with pip; a package
       depending on them cannot be released into a ROS distribution (README, rosdep). -->
  <exec_depend>casadi-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>  <!-- also brings mcap -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
