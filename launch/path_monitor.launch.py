"""The path monitor beside a Nav2 stack (``ros2 launch``), as docs/nav2_monitor.md runs it.

    ros2 launch density_planner_ros path_monitor.launch.py [map:=office|FILE.yaml] \
        [path_topic:=plan] [robot:=car] [footprint:=0.15] [costmap_topic:=...] \
        [pose_topic:=amcl_pose] [namespace:=robot1] [use_sim_time:=false] [log_level:=info]

Starts ``path_monitor`` (a managed node) and a ``lifecycle_manager`` that configures and
activates it (``node_names: [path_monitor]``), from ``lib/density_planner_ros/`` with their
parameter files (``share/density_planner_ros/config/nodes/<node>.yaml``) and the arguments
below as parameter overrides. Stop it with Ctrl-C.

Arguments (all optional; an empty value keeps the node's YAML value):

    map            map_server YAML file or shipped map name (config/maps/): the monitor
                   loads it at configure, checks against it and publishes it on ``map``;
                   empty: the grid on costmap_topic (a Nav2 costmap or map_server's map)
    path_topic     nav_msgs/Path topic to check (Nav2's planner_server: plan)
    robot          robot name of config/robots/ or a robot file (a planar robot with a
                   trained network: docs/robots.md)
    footprint      robot radius against the grid [m] (footprint_radius; 0 for an
                   inflated Nav2 costmap, the robot's radius for a map)
    costmap_topic  nav_msgs/OccupancyGrid topic when no map is given
    pose_topic     localisation estimate (default: AMCL's amcl_pose); none: the robot's
                   default uncertainty around each path's first pose
    params_dir     directory holding path_monitor.yaml and lifecycle_manager.yaml; empty:
                   the installed config/nodes
    output         screen | log
    namespace      ROS namespace (a namespaced Nav2's, e.g. robot1); empty: the root
    use_sim_time   true | false: the nodes run on /clock (a simulated Nav2)
    log_level      debug | info | warn | error | fatal

Set ROS_DOMAIN_ID in the environment, as for the Nav2 stack the monitor joins.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "density_planner_ros"
MONITOR = "path_monitor"

#: (name, default, description): the launch file's arguments, see the module docstring.
ARGUMENTS = (
    ("map", "", "map_server YAML file or shipped map name (config/maps/), loaded at configure "
                "and published on map; empty: the grid on costmap_topic"),
    ("path_topic", "", "nav_msgs/Path topic to check (default: config/nodes/path_monitor.yaml, "
                       "Nav2's plan)"),
    ("robot", "", "robot name of config/robots/ or a robot file (default: the YAML's car)"),
    ("footprint", "", "robot radius against the grid [m] (footprint_radius; default: the "
                      "YAML's 0.0, right for an inflated Nav2 costmap)"),
    ("costmap_topic", "", "nav_msgs/OccupancyGrid topic when no map is given (default: "
                          "global_costmap/costmap)"),
    ("pose_topic", "", "localisation estimate, geometry_msgs/PoseWithCovarianceStamped "
                       "(default: the YAML's amcl_pose); none: the robot's default "
                       "uncertainty around each path's first pose"),
    ("params_dir", "", "directory of the node parameter files (default: the installed "
                       "share/density_planner_ros/config/nodes)"),
    ("output", "screen", "screen | log"),
    ("namespace", "", "ROS namespace of the Nav2 stack, e.g. robot1; empty: the root"),
    ("use_sim_time", "false", "true | false: the nodes run on /clock (a simulated Nav2)"),
    ("log_level", "info", "debug | info | warn | error | fatal: the nodes' log level"),
)


def _nodes(context, *args, **kwargs):
    # Imported here, at launch time, from the installed package.
    from density_planner_ros.core.model.config import ConfigError
    from density_planner_ros.graph.processes import LIFECYCLE_MANAGER, launch_node_arguments

    def arg(name):
        return LaunchConfiguration(name).perform(context).strip()

    overrides = {}
    for name, parameter in (("map", "map"), ("path_topic", "path_topic"), ("robot", "robot"),
                            ("costmap_topic", "costmap_topic")):
        if arg(name):
            overrides[parameter] = arg(name)
    if arg("footprint"):
        try:
            overrides["footprint_radius"] = float(arg("footprint"))
        except ValueError:
            raise ConfigError(f"footprint must be a radius in metres, got "
                              f"{arg('footprint')!r}") from None
    pose = arg("pose_topic")
    if pose:
        overrides["pose_topic"] = "" if pose.lower() == "none" else pose
    params_dir = arg("params_dir") or os.path.join(
        get_package_share_directory(PACKAGE), "config", "nodes")
    common, sim_time = launch_node_arguments(arg("namespace"), arg("output"),
                                             arg("use_sim_time"), arg("log_level"))
    per_node = {MONITOR: overrides, LIFECYCLE_MANAGER: {"node_names": [MONITOR]}}
    return [Node(package=PACKAGE, executable=name, name=name,
                 parameters=[os.path.join(params_dir, f"{name}.yaml"),
                             {**values, "use_sim_time": sim_time}], **common)
            for name, values in per_node.items()]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)])
