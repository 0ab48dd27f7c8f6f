"""ROS 2 MCAP bags without the ROS runtime: schemas, QoS metadata, writer, reader, repair
(the recorder node's process helper is :mod:`density_planner_ros.graph.recorder_process`).

Files follow rosbag2's MCAP layout (profile ``ros2``, ``ros2msg`` schemas with every
nested dependency, ``cdr`` messages, ``offered_qos_profiles`` channel metadata), so
``ros2 bag``, rosbags, Foxglove and the ``mcap`` CLI read them, and bags recorded by
rosbag2 read here. Nothing in this package imports rclpy except the helpers that convert
to and from rclpy types (imported lazily where used).

* :mod:`.schema` -- ``message_definition("pkg/msg/Type")``: full schema text from ``.msg`` files
* :mod:`.qos` -- ``offered_qos_profiles`` YAML <-> profile dicts <-> ``rclpy`` QoS
* :mod:`.writer` -- :class:`BagWriter`: chunked, zstd/lz4, message indexes, statistics
* :mod:`.framing` -- one record's framing: parse it, where it ends, where valid records
  begin again after damage
* :mod:`.records` -- :func:`scan`: the records of a file through its chunk index, or
  record by record from the start (truncated or damaged files)
* :mod:`.reader` -- :class:`BagReader`: indexed or scanned, decoding from the file's own
  schema text with ``mcap_ros2``; :func:`export_rosbag2_dir`
* :mod:`.repair` -- :func:`repair`: rewrite a cut-short file into a complete one
"""
from density_planner_ros.bag.reader import BagReader, RawMessage, TopicInfo, export_rosbag2_dir
from density_planner_ros.bag.records import BagError, scan
from density_planner_ros.bag.repair import RepairReport, repair
from density_planner_ros.bag.schema import SchemaNotFound, message_definition, normalize_type
from density_planner_ros.bag.writer import BagWriter

__all__ = ["BagError", "BagReader", "BagWriter", "RawMessage", "RepairReport", "SchemaNotFound",
           "TopicInfo", "export_rosbag2_dir", "message_definition", "normalize_type", "repair",
           "scan"]
