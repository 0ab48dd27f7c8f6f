"""One lookup for the package's shared files (config, checkpoints, bags).

Run from a source checkout (an editable install, the tests), the files beside the
package win, so edits are seen at once. Installed by colcon, they live in the ament
share directory (``share/density_planner_ros``); a pip install puts them in the same
place under the environment prefix. The first location that holds the file wins.
"""
from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

PACKAGE = "density_planner_ros"
_SOURCE_ROOT = Path(__file__).resolve().parent.parent


@lru_cache(maxsize=1)
def share_roots() -> tuple[Path, ...]:
    """Candidate share directories, most specific first."""
    roots: list[Path] = []
    if (_SOURCE_ROOT / "package.xml").is_file():
        roots.append(_SOURCE_ROOT)
    try:  # ament_index_python ships with the ROS wheels and with every ROS install
        # local: ament_index_python (only in a ROS install; the source tree works without it)
        from ament_index_python.packages import (PackageNotFoundError,
                                                 get_package_share_directory)
        try:
            roots.append(Path(get_package_share_directory(PACKAGE)))
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    roots.append(Path(sys.prefix) / "share" / PACKAGE)
    roots.append(_SOURCE_ROOT)
    return tuple(dict.fromkeys(roots))


def share_path(*parts: str) -> Path:
    """Absolute path of a shared file, e.g. ``share_path("config", "robots", "car.yaml")``."""
    for root in share_roots():
        candidate = root.joinpath(*parts)
        if candidate.exists():
            return candidate
    tried = ", ".join(str(r.joinpath(*parts)) for r in share_roots())
    raise FileNotFoundError(f"{'/'.join(parts)} not found (looked in {tried})")
