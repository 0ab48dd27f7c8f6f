"""``bag info``: what ``ros2 bag info`` prints (rosbag2's ``format_bag_meta_data`` layout,
local time; set ``TZ`` for another zone) or one JSON object, for an MCAP file of this
package or a rosbag2 bag directory (``metadata.yaml`` + ``.mcap`` files, split bags too),
read with :class:`~density_planner_ros.bag.reader.BagReader`."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import yaml

from density_planner_ros.cli.ros2.session import ToolError, run


def _is_service_event(name: str, type_name: str) -> bool:
    return name.endswith("/_service_event") and "/srv/" in type_name and \
        type_name.endswith("_Event")


def _bag_files(path: Path) -> tuple[list[Path], list[str], int, dict[str, Any]]:
    """The .mcap files of a bag (a file, or a rosbag2 directory), their names as
    ``ros2 bag info`` lists them, the bag size (rosbag2: the file, or every file of the
    directory) and the directory's ``metadata.yaml`` content ({} for a file)."""
    if path.is_file():
        return [path], [str(path)], path.stat().st_size, {}
    if not path.is_dir():
        raise ToolError(f"bag {path} does not exist")
    meta: dict[str, Any] = {}
    meta_file = path / "metadata.yaml"
    if meta_file.is_file():
        try:
            loaded = yaml.safe_load(meta_file.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise ToolError(f"{meta_file} is not valid YAML ({type(exc).__name__})") from exc
        if not isinstance(loaded, dict):
            raise ToolError(f"{meta_file} is not a rosbag2 metadata file")
        meta = loaded.get("rosbag2_bagfile_information", loaded)
        if not isinstance(meta, dict):
            raise ToolError(f"{meta_file} is not a rosbag2 metadata file")
        storage = meta.get("storage_identifier", "mcap")
        if storage != "mcap":
            raise ToolError(f"{path}: storage {storage!r} is not supported (only mcap)")
    names = [str(n) for n in meta.get("relative_file_paths") or []]
    if names:
        missing = [n for n in names if not (path / n).is_file()]
        if missing:
            raise ToolError(f"{path}: metadata.yaml lists {', '.join(missing)}, which "
                            f"{'is' if len(missing) == 1 else 'are'} not there")
    else:
        names = sorted(f.name for f in path.glob("*.mcap"))
        if not names:
            raise ToolError(f"{path} is neither an MCAP file nor a bag directory (no "
                            "metadata.yaml with files, no .mcap file)")
    size = sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    return [path / n for n in names], names, size, meta


def bag_info(path: str | Path) -> dict[str, Any]:
    """What ``ros2 bag info`` shows, from :class:`BagReader` (JSON-friendly)."""
    # local: mcap_ros2 (the CLI answers argument errors before it loads)
    from density_planner_ros.bag.reader import BagError, BagReader
    p = Path(path)
    files, names, size, meta = _bag_files(p)
    readers = []
    for f in files:
        try:
            r = BagReader(f)
        except BagError as exc:
            raise ToolError(f"{exc} (not a bag)") from exc
        except OSError as exc:
            raise ToolError(f"{f}: {exc.strerror or exc}") from exc
        if not r.complete:
            problem = (r.scan_result.describe() if r.scan_result is not None else "") or \
                "no valid summary"
            raise ToolError(f"{f} is cut short or damaged ({problem}); density-planner "
                            f"bag-repair {f} FIXED.mcap recovers its {r.message_count} "
                            "readable messages")
        if r.profile != "ros2" and any(t.message_encoding != "cdr" for t in r.topics.values()):
            raise ToolError(f"{f} is an MCAP file but not a ROS 2 bag (profile "
                            f"{r.profile!r}, message encodings "
                            f"{sorted({t.message_encoding for t in r.topics.values()})})")
        readers.append(r)
    topics: dict[str, dict[str, Any]] = {}
    for r in readers:
        for t in r.topics.values():
            entry = topics.setdefault(t.topic, {
                "name": t.topic, "type": t.msgtype, "count": 0,
                "serialization_format": t.message_encoding,
                "offered_qos_profiles": t.qos})
            entry["count"] += t.message_count
    starts = [r.start_time for r in readers if r.start_time is not None]
    ends = [r.end_time for r in readers if r.end_time is not None]
    start = min(starts) if starts else 0
    end = max(ends) if ends else start
    distro = str(meta.get("ros_distro") or "")
    if not distro:
        for r in readers:
            try:
                distro = str((r.rosbag2_metadata() or {}).get("ros_distro") or "")
            except (yaml.YAMLError, AttributeError):
                distro = ""
            if distro:
                break
    services = [{"name": t["name"][:-len("/_service_event")],
                 "type": t["type"][:-len("_Event")], "event_count": t["count"],
                 "serialization_format": t["serialization_format"]}
                for t in topics.values() if _is_service_event(t["name"], t["type"])]
    plain = [t for t in topics.values() if not _is_service_event(t["name"], t["type"])]
    return {"path": str(p), "files": names, "bag_size": size, "storage_id": "mcap",
            "ros_distro": distro or "unknown", "duration_ns": int(end - start),
            "start_ns": int(start), "end_ns": int(end),
            "messages": sum(t["count"] for t in plain), "topics": plain, "services": services}


def _size_text(n: int) -> str:
    size, units, i = float(n), ("B", "KiB", "MiB", "GiB", "TiB"), 0
    while size >= 1024 and i < 4:
        size /= 1024
        i += 1
    return f"{size:.0f} {units[i]}" if i == 0 else f"{size:.1f} {units[i]}"


def _seconds_text(ns: int) -> str:
    sec, frac = divmod(int(ns), 1_000_000_000)
    return f"{sec}.{frac:09d}"


def _time_text(ns: int) -> str:
    sec, frac = divmod(int(ns), 1_000_000_000)
    t = time.localtime(sec)
    day = f"{t.tm_mday:2d}"       # strftime's %e (space padded), portable
    return (time.strftime(f"%b {day} %Y %H:%M:%S", t) + f".{frac:09d} "
            f"({_seconds_text(ns)})")


def bag_info_text(info: dict[str, Any]) -> str:
    """rosbag2's ``format_bag_meta_data`` layout (Jazzy), as ``ros2 bag info`` prints it."""
    pad = " " * 19
    lines = ["", "Files:             " + (info["files"][0] if info["files"] else "")]
    lines += [pad + f for f in info["files"][1:]]
    lines += [f"Bag size:          {_size_text(info['bag_size'])}",
              f"Storage id:        {info['storage_id']}",
              f"ROS Distro:        {info['ros_distro']}",
              f"Duration:          {_seconds_text(info['duration_ns'])}s",
              f"Start:             {_time_text(info['start_ns'])}",
              f"End:               {_time_text(info['end_ns'])}",
              f"Messages:          {info['messages']}"]
    rows = [f"Topic: {t['name']} | Type: {t['type']} | Count: {t['count']} | "
            f"Serialization Format: {t['serialization_format']}" for t in info["topics"]]
    lines.append("Topic information: " + (rows[0] if rows else ""))
    lines += [pad + r for r in rows[1:]]
    lines.append(f"Service:           {len(info['services'])}")
    srows = [f"Service: {s['name']} | Type: {s['type']} | Event Count: {s['event_count']} | "
             f"Serialization Format: {s['serialization_format']}" for s in info["services"]]
    lines.append("Service information: " + (srows[0] if srows else ""))
    lines += [" " * 21 + r for r in srows[1:]]
    return "\n".join(lines)


def cmd_bag_info(args: argparse.Namespace) -> int:
    info = bag_info(args.bag_path)
    if args.topic_name:
        print("\n".join(t["name"] for t in info["topics"]))
    elif args.json:
        print(json.dumps(info))
    else:
        print(bag_info_text(info))
    return 0


def cmd_bag_info_main(args: argparse.Namespace) -> int:
    return run("bag info", cmd_bag_info, args)




def add_parser(verbs: Any) -> None:
    """``bag info`` with ros2 bag's arguments, under the ``bag`` command's verbs."""
    bi = verbs.add_parser("info", help="summary of an MCAP bag (file or rosbag2 directory) "
                          "like ros2 bag info")
    bi.add_argument("bag_path", help="a .mcap file or a rosbag2 bag directory")
    bi.add_argument("-t", "--topic-name", action="store_true", help="only the topic names")
    bi.add_argument("--json", action="store_true", help="print one JSON object")
    bi.set_defaults(func=cmd_bag_info_main)
