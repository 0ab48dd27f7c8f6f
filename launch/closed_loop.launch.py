"""The closed loop of ``density-planner demo`` for a ROS 2 install (``ros2 launch``).

    ros2 launch density_planner_ros closed_loop.launch.py [system:=car] [world:=car_default] \
        [estimator:=barycentric] [seed:=0] [execute_segments:=1] [rate:=1.0] \
        [namespace:=r1] [use_sim_time:=true] [log_level:=info] [record:=true|FILE.mcap]

Starts the four nodes of the demo (risk_estimator, reference_planner, replanner,
simulator) and the lifecycle_manager that configures and activates the managed
risk_estimator, from ``lib/density_planner_ros/`` with the same parameter files
(``share/density_planner_ros/config/nodes/<node>.yaml``) and the same per-node overrides
that ``density-planner demo`` computes from the world file
(:func:`density_planner_ros.demo.closed_loop.demo_overrides`), so both start the same graph.
Unlike the demo it does not stop at the goal and prints no summary: stop it with Ctrl-C.

Arguments (all optional; an empty value keeps the node's YAML value):

    system            car | hovercraft (demo --system)
    world             world file path or shipped name (demo --scenario);
                      empty: config/worlds/<system>_default.yaml
    estimator         risk estimator of risk_estimator (demo --estimator)
    seed              seed of the true robot's draws (demo --seed)
    execute_segments  segments per verified plan before re-planning, 0 = whole plan
                      (demo --execute-segments)
    rate              simulated seconds per wall second (demo --rate)
    params_dir        directory holding <node>.yaml for every node; empty: the installed
                      config/nodes
    output            screen | log
    namespace         ROS namespace of the robot (demo --namespace): every node in it,
                      /tf, /tf_static and /clock remapped into it; empty: the root
    use_sim_time      true | false: the nodes run on the simulator's /clock
    log_level         debug | info | warn | error | fatal: every node's log level
    record            false | true | FILE.mcap: also run mcap_recorder (in the namespace)
                      into FILE, or with true into recording_<date>_<time>.mcap

Set ROS_DOMAIN_ID (and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for a one-machine run) in
the environment, as for the demo's --domain-id.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "density_planner_ros"

#: (name, default, description): the launch file's arguments, see the module docstring.
ARGUMENTS = (
    ("system", "car", "car | hovercraft"),
    ("world", "", "world file path or shipped name (default: config/worlds/<system>_default.yaml)"),
    ("estimator", "", "risk estimator (default: config/nodes/risk_estimator.yaml)"),
    ("seed", "0", "seed of the true robot's draws"),
    ("execute_segments", "", "segments per verified plan before re-planning, 0 = whole plan "
                             "(default: config/nodes/simulator.yaml)"),
    ("rate", "", "simulated seconds per wall second (default: config/nodes/simulator.yaml)"),
    ("params_dir", "", "directory of the node parameter files (default: the installed "
                       "share/density_planner_ros/config/nodes)"),
    ("output", "screen", "screen | log"),
    ("namespace", "", "ROS namespace of the robot, e.g. r1 (topics /r1/scenario, ...); "
                      "empty: the root"),
    ("use_sim_time", "true", "true | false: every node runs on the simulator's /clock"),
    ("log_level", "info", "debug | info | warn | error | fatal: the nodes' log level"),
    ("record", "false", "false | true | FILE.mcap: record the robot's topics with "
                        "mcap_recorder (true: recording_<date>_<time>.mcap)"),
)


def _nodes(context, *args, **kwargs):
    # Imported here, at launch time, from the installed package: the overrides are the
    # demo's own, computed from the same world file.
    from density_planner_ros.graph.processes import (LIFECYCLE_MANAGER, MANAGED, NODES,
                                                     launch_node_arguments)
    from density_planner_ros.demo.closed_loop import demo_overrides
    from density_planner_ros.core.model.config import load_system_config
    from density_planner_ros.core.world.demo_worlds import default_world_path, load_world, world_path

    def arg(name):
        return LaunchConfiguration(name).perform(context).strip()

    system = arg("system")
    world_file = world_path(arg("world")) if arg("world") else default_world_path(system)
    world = load_world(world_file, load_system_config(system))
    overrides = demo_overrides(
        world, os.path.abspath(str(world_file)),
        estimator=arg("estimator") or None,
        seed=int(arg("seed") or 0),
        execute_segments=int(arg("execute_segments")) if arg("execute_segments") else None,
        rate=float(arg("rate")) if arg("rate") else None)
    overrides[LIFECYCLE_MANAGER] = {"node_names": list(MANAGED)}
    params_dir = arg("params_dir") or os.path.join(
        get_package_share_directory(PACKAGE), "config", "nodes")
    common, sim_time = launch_node_arguments(arg("namespace"), arg("output"),
                                             arg("use_sim_time"), arg("log_level"))
    nodes = [
        Node(package=PACKAGE, executable=name, name=name,
             parameters=[os.path.join(params_dir, f"{name}.yaml"),
                         {**overrides[name], "use_sim_time": sim_time}], **common)
        for name in NODES + (LIFECYCLE_MANAGER,)
    ]
    record = arg("record")
    if record.lower() not in ("", "false"):
        out = [] if record.lower() == "true" else ["-o", record]
        nodes.append(Node(package=PACKAGE, executable="mcap_recorder", name="mcap_recorder",
                          arguments=out,
                          parameters=[{"use_sim_time": sim_time}], **common))
    return nodes


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS]
        + [OpaqueFunction(function=_nodes)])
